"""The roles of the SILO system and the loop that connects them.

Every runner, local or distributed, is these four roles wired together::

    weights = source.latest()                     # WeightSource: versioned inference weights
    while training:
        record = actor.run_episode()              # Actor: one Algorithm 1 rollout
        writer.insert(record)                     # ReplayWriter: store episode + meta transitions
        if limiter allows: learner.step()         # Learner: updates_per_episode gradient steps
        source.publish(learner.inference_weights())

Locally (`silo.train`) they are plain objects in one process; distributed, the actor is a Ray
actor, the replay is Redis (`silo.distributed.replay_redis`), and the weight source is the learner's gRPC
service. The rollout (`silo.rollout.rollout`), the update (`silo.agent.SiloAgent.update`) and
the config (`silo.config.TrainConfig`) are the same in both.
"""

from __future__ import annotations

from typing import Protocol

import torch

from silo.wire import EpisodeRecord


class WeightSource(Protocol):
    def latest(self) -> tuple[int, dict[str, torch.Tensor]]:
        """(version, inference weights): the newest published weights."""
        ...


class Actor(Protocol):
    def run_episode(self) -> EpisodeRecord:
        """Roll out one hierarchical episode with the current weights."""
        ...


class ReplayWriter(Protocol):
    def insert(self, record: EpisodeRecord) -> int:
        """Store one episode atomically (all of it, or nothing); 0 if (actor, seq) was stored already."""
        ...


class Learner(Protocol):
    def step(self) -> dict[str, float]:
        """One round of gradient steps; returns diagnostics."""
        ...

    def inference_weights(self) -> dict[str, torch.Tensor]:
        """What actors need to act: the low-level actor and the meta Q-network."""
        ...
