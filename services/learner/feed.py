"""Episodes into the learner: the Redis stream mirrored into the agent's replays.

`RedisReplayMirror.sync` adds new episodes to the agent's in-memory replays; for each,
`ReplayFeed` calls `SiloAgent.note_episode` (normalisers, counters, epsilon), counts an insert
in the rate limiter, and keeps the recent episodes' outcomes and policy lag for the reports.
Episodes already counted in the checkpoint (a resume's rebuild) only refill the replays.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import redis

from services.learner import checkpointing
from services.learner.reporting import Throughput
from silo.agent import SiloAgent
from silo.distributed.rate_limiter import SampleToInsertRatio
from silo.distributed.replay_redis import RedisReplayMirror, ReplayKeys
from silo.distributed.runtime import episode_outcome
from silo.wire import EpisodeRecord

log = logging.getLogger(__name__)


class ReplayFeed:
    """The mirror of the run's Redis replay into `agent` (see the module docstring).

    `version()` is the newest published weights version (for the policy lag); `stop` cuts a
    retry wait short; `redis_errors` counts the failed reads.
    """

    def __init__(
        self,
        agent: SiloAgent,
        limiter: SampleToInsertRatio | None,
        client: redis.Redis,
        key_prefix: str,
        clock: Throughput,
        version: Callable[[], int],
        stop: threading.Event,
    ) -> None:
        self.agent, self.limiter, self.client, self.clock = agent, limiter, client, clock
        self.version, self.stop = version, stop
        self.keys = ReplayKeys(key_prefix)
        self.recent: deque[tuple[int, int, bool]] = deque(maxlen=50)
        """(sub-goals chosen, reached, success) of the last 50 new episodes."""
        self.policy_lag: deque[int] = deque(maxlen=50)
        """Weights versions between each of the last 50 episodes' policy and the newest."""
        self.redis_errors = 0
        self.rebuilt = 0
        self._replayed_upto = 0
        self.mirror = RedisReplayMirror(
            key_prefix=key_prefix,
            low_replay=agent.low_replay,
            meta_replay=agent.meta_replay,
            on_episode=self._on_episode,
            client=client,
        )

    def stored(self) -> int:
        """Episodes in the Redis stream."""
        return int(self.client.xlen(self.keys.stream))

    def rebuild(self, state: dict[str, Any], stored: int) -> dict[str, Any]:
        """Refill the replays up to the checkpoint `state`'s mirror position; the resume.jsonl line."""
        self._replayed_upto = checkpointing.replay_target(state)
        return checkpointing.rebuild_replay(self.agent, self.mirror, state, stored, lambda: self.rebuilt)

    def catch_up(self, consumed_n: int) -> int:
        """Count the episodes up to `consumed_n` (the previous learner's mirror position, from the
        control plane) as new, whatever the limiter allows: a restarted learner's env-step and
        episode counters are then back where its previous life reported them, never behind, and
        the limiter owes the gradient steps on them (done next). Returns the episodes counted."""
        before = self.mirror.synced
        while self.mirror.last_n < consumed_n:
            last = self.mirror.last_n
            self.mirror.sync(max_episodes=consumed_n - last)
            if self.mirror.last_n == last:
                break  # nothing more stored (the position came from another replay)
        return self.mirror.synced - before

    def _on_episode(self, rec: EpisodeRecord) -> None:
        if self.mirror.last_n <= self._replayed_upto:  # already counted in the checkpoint
            self.rebuilt += 1
            return
        self.agent.note_episode(rec.low, rec.meta, rec.env_steps)
        self.clock.note_episode(time.monotonic(), self.agent.env_steps - rec.env_steps, self.agent.updates)
        if self.limiter is not None:
            self.limiter.record_insert(1)
        self.recent.append(episode_outcome(rec.meta))
        self.policy_lag.append(max(0, self.version() - rec.policy_version))

    def sync(self, allow: int, block_ms: int) -> float | None:
        """Mirror up to `allow` new episodes, waiting up to `block_ms` for the first; the seconds it
        took, or None when Redis failed (counted, logged, and a 0.5 s pause unless stopping)."""
        t = time.perf_counter()
        try:
            self.mirror.sync(block_ms=block_ms, max_episodes=allow)
        except redis.RedisError as exc:
            self.redis_errors += 1
            log.warning("replay sync failed (%s); retrying", exc)
            self.stop.wait(0.5)
            return None
        return time.perf_counter() - t

    def stored_hint(self) -> int:
        """Cheap upper bound of the stored episodes' last `n` (the Redis stats), 0 on error."""
        try:
            return int(self.client.hget(self.keys.stats, "episodes") or 0)
        except redis.RedisError:
            return 0

    def lag(self) -> float:
        """Stored episodes not mirrored yet (NaN when Redis fails, counted)."""
        try:
            return float(self.mirror.lag())
        except redis.RedisError:
            self.redis_errors += 1
            return float("nan")
