"""The learner's checkpoints: when, what, and the replay rebuilt from Redis on a resume.

A learner checkpoint is the agent without its replays (`silo.distributed.learner_checkpoint`)
plus `checkpoint_extra`: the mirror position, the rate limiter's counts and the weights version.
On a resume the replays are refilled with the stored episodes up to that mirror position
(`rebuild_replay`), and each resume appends one line to `<out>/resume.jsonl`.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from silo.agent import SiloAgent
from silo.distributed.learner_checkpoint import load_learner_checkpoint, save_learner_checkpoint
from silo.distributed.replay_redis import RedisReplayMirror

log = logging.getLogger(__name__)


class CheckpointSchedule:
    """Every `every` env steps or every `every_s` seconds of wall clock, whichever comes first:
    `due` once the env steps pass the next multiple or `every_s` has passed since the last save
    (0: steps only), `saved` moves both on. The wall-clock cadence bounds what a learner crash
    costs (the gradient steps since the last checkpoint) on a run whose env steps come slowly.
    `clock`: monotonic seconds (tests pass a fake)."""

    def __init__(
        self, every: int, env_steps: int, every_s: float = 0.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.every = every
        self.every_s = every_s
        self.clock = clock
        self.next = self._after(env_steps)
        self.saved_at = clock()

    def _after(self, env_steps: int) -> int:
        return (env_steps // self.every + 1) * self.every

    def due(self, env_steps: int) -> bool:
        return env_steps >= self.next or (self.every_s > 0 and self.clock() - self.saved_at >= self.every_s)

    def saved(self, env_steps: int) -> None:
        self.next = self._after(env_steps)
        self.saved_at = self.clock()


def load(agent: SiloAgent, path: Path) -> dict[str, Any] | None:
    """Restore `agent` from the learner checkpoint in `path`; its extra state, or None without one."""
    if (path / "state.json").is_file():
        return load_learner_checkpoint(agent, path)
    return None


def checkpoint_extra(
    agent: SiloAgent, mirror: RedisReplayMirror, limiter_state: dict[str, Any] | None, version: int
) -> dict[str, Any]:
    """What a learner checkpoint holds besides the agent: where the mirror is, the limiter's
    counts, the weights version, the replay sizes (to check a rebuild against) and the time."""
    return {
        "mirror": mirror.state(),
        "limiter": limiter_state,
        "weights_version": version,
        "replay_episodes": len(agent.low_replay),
        "replay_steps": agent.low_replay.num_steps,
        "meta_transitions": len(agent.meta_replay),
        "saved_at": time.time(),
    }


def save(agent: SiloAgent, path: Path, extra: dict[str, Any]) -> None:
    save_learner_checkpoint(agent, path, extra)


def replay_target(state: dict[str, Any]) -> int:
    """The checkpoint's mirror position (`n` of the last episode it had consumed; 0: none)."""
    return int((state.get("mirror") or {}).get("last_n", 0))


def rebuild_replay(
    agent: SiloAgent, mirror: RedisReplayMirror, state: dict[str, Any], stored: int, rebuilt: Callable[[], int]
) -> dict[str, Any]:
    """Refill the replays with the stored episodes up to the checkpoint's mirror position (the
    mirror's `on_episode` must skip their counting, which the checkpoint holds); returns the
    `resume.jsonl` line (sizes at the checkpoint vs rebuilt). `rebuilt()`: the episodes the
    mirror's callback has skipped so far."""
    mirror_state = state.get("mirror") or {}
    target = replay_target(state)
    t = time.monotonic()
    if target > 0:
        mirror.sync(max_episodes=1)
        while mirror.last_n < target:
            before = mirror.last_n
            mirror.sync(max_episodes=target - mirror.last_n)
            if mirror.last_n == before:
                break
    return {
        "time": time.time(),
        "checkpoint_replay_episodes": state.get("replay_episodes"),
        "rebuilt_replay_episodes": len(agent.low_replay),
        "checkpoint_replay_steps": state.get("replay_steps"),
        "rebuilt_replay_steps": agent.low_replay.num_steps,
        "checkpoint_meta_transitions": state.get("meta_transitions"),
        "rebuilt_meta_transitions": len(agent.meta_replay),
        "checkpoint_last_id": mirror_state.get("last_id"),
        "rebuilt_last_id": mirror.last_id,
        "rebuilt_new_episodes": mirror.synced - rebuilt(),
        "redis_stored": stored,
        "env_steps": agent.env_steps,
        "updates": agent.updates,
        "seconds": round(time.monotonic() - t, 3),
    }


def record_resume(out: Path, info: dict[str, Any]) -> None:
    """Append the resume's line to `<out>/resume.jsonl`."""
    with (out / "resume.jsonl").open("a") as f:
        f.write(json.dumps(info) + "\n")
