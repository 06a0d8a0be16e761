"""The learner's weights going out: versions of the inference weights with the exploration schedule.

Published at start, every `every` gradient steps (default `updates_per_episode`) and when
random-action exploration ends; each version carries the `control.*` tensors
(`silo.distributed.runtime.control_tensors`: meta epsilon, random actions, episodes), so the
actors follow the learner's schedule.
"""

from __future__ import annotations

from silo.agent import SiloAgent
from silo.distributed.runtime import control_tensors
from silo.distributed.weights_service import WeightPublisher


class PolicyPublisher:
    """Publishes `agent`'s inference weights through a `WeightPublisher` (served by gRPC)."""

    def __init__(self, config_json: str, initial_version: int, every: int) -> None:
        self.weights = WeightPublisher(config_json=config_json, initial_version=initial_version)
        self.every = every
        self.publishes = 0
        self._since = 0
        self._exploring: bool | None = None

    @property
    def version(self) -> int:
        return self.weights.version

    def publish(self, agent: SiloAgent) -> None:
        """A new version of `agent`'s inference weights and exploration schedule."""
        weights = agent.inference_weights()
        weights.update(control_tensors(agent.epsilon(), agent.exploring(), agent.episodes))
        self.weights.publish(weights, learner_step=agent.updates)
        self._since = 0
        self._exploring = agent.exploring()
        self.publishes += 1

    def after_updates(self, agent: SiloAgent, steps: int) -> None:
        """Count `steps` gradient steps; publish when `every` have accumulated or exploration changed."""
        self._since += steps
        if self._since >= self.every or agent.exploring() != self._exploring:
            self.publish(agent)

    def close(self) -> None:
        self.weights.close()
