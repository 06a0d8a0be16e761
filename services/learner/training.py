"""The learner's training step: rate-limited episodes in, rate-limited gradient steps out.

With samples_per_insert = `updates_per_episode`, min_size = `warmup_episodes` and the default
error buffer max(1, updates_per_episode), after E >= warmup episodes the learner has done exactly
`updates_per_episode * (E - warmup + 1)` gradient steps, as the local runner.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from services.learner.feed import ReplayFeed
from silo.agent import SiloAgent
from silo.distributed.rate_limiter import SampleToInsertRatio
from silo.metrics import PrometheusWriter


class Trainer:
    """Takes the episodes the limiter admits from `feed` and does the gradient steps it allows.

    Stops taking episodes at the one that crosses `steps` env steps (as the local runner stops
    there); `max_len` is the env's episode length. `sample_idle_s` counts the seconds of rounds
    with no gradient step, `insert_held` the rounds an episode was waiting in Redis but the
    limiter held it back. `stats` are the last update's diagnostics.
    """

    def __init__(
        self,
        agent: SiloAgent,
        limiter: SampleToInsertRatio | None,
        feed: ReplayFeed,
        prom: PrometheusWriter,
        steps: int,
        max_len: int,
        update_chunk: int,
    ) -> None:
        self.agent, self.limiter, self.feed, self.prom = agent, limiter, feed, prom
        self.steps, self.max_len, self.update_chunk = steps, max_len, update_chunk
        self.stats: dict[str, float] = {}
        self.sample_idle_s = 0.0
        self.insert_held = 0

    def take_episodes(self, on_new: Callable[[], None]) -> None:
        """Mirror as many new episodes as the limiter admits; `on_new()` when some came."""
        lim, mirror = self.limiter, self.feed.mirror
        if self.agent.env_steps >= self.steps:
            return
        allow = lim.insert_allowance() if lim is not None else mirror.batch_size
        allow = min(allow, mirror.batch_size, max(1, (self.steps - self.agent.env_steps) // self.max_len))
        if allow > 0:
            idle = lim is None or lim.sample_allowance() == 0
            before = mirror.last_n
            took = self.feed.sync(allow, block_ms=50 if idle else 0)
            if took is not None:
                self.prom.observe("learner/sync_seconds", took)
                if mirror.last_n != before:
                    on_new()
        elif mirror.last_n < self.feed.stored_hint():
            self.insert_held += 1

    def train(self) -> int:
        """The gradient steps the limiter allows (at most `update_chunk`); returns how many."""
        lim = self.limiter
        k = min(lim.sample_allowance(), self.update_chunk) if lim is not None else 0
        if k > 0:
            assert lim is not None
            # One call for the chunk: the same numbers as k calls of update(1), and with
            # learner_processes = 2 one round trip to the meta worker instead of k.
            t = time.perf_counter()
            self.stats = self.agent.update(k)
            per_step = (time.perf_counter() - t) / k
            for _ in range(k):
                self.prom.observe("learner/update_seconds", per_step)
            lim.record_sample(k)
        return k

    def round(self, on_new: Callable[[], None]) -> int:
        """One round: take episodes, train; the gradient steps done."""
        t = time.monotonic()
        self.take_episodes(on_new)
        k = self.train()
        if k == 0:
            self.sample_idle_s += time.monotonic() - t
        return k

    def done(self, k: int) -> bool:
        """Whether training is over: `steps` env steps reached and the steps they allow done (`k` = 0)."""
        return self.agent.env_steps >= self.steps and k == 0
