"""Sample-to-insert ratio limiter with Reverb's `SampleToInsertRatio` semantics.

Units, as the distributed learner uses it: one **insert = one episode** mirrored from the
replay, one **sample = one gradient step** (one `SiloAgent.update(1)`, any batch size), so
`samples_per_insert` is the distributed counterpart of `TrainConfig.updates_per_episode` and
`min_size_to_sample` of `warmup_episodes`. The learner asks "may I do one gradient step
now?" with `can_sample(1)` / `wait_sample(1, timeout_s)` and then calls `record_sample(1)`;
the mirror's `on_episode` calls `record_insert(1)`. The class itself is unit-agnostic: any
consistent choice (e.g. insert = env step) works with a matching `samples_per_insert`.

Formula (exactly Reverb's `RateLimiter::CanSample` / `CanInsert`, with no deletes):

    diff = inserts * samples_per_insert - samples
    min_diff = samples_per_insert * min_size_to_sample - error_buffer
    max_diff = samples_per_insert * min_size_to_sample + error_buffer
    (or error_buffer = (min_diff, max_diff) given directly)

    can_sample(n)  <=>  inserts >= min_size_to_sample  and  diff - n >= min_diff
    can_insert(n)  <=>  inserts + n <= min_size_to_sample  or  diff + n * samples_per_insert <= max_diff

Hence, as long as every sample and insert is admitted by the limiter: sampling never starts
before `min_size_to_sample` inserts, diff never exceeds max_diff, and once sampling has begun
diff never drops below min_diff; i.e. after the warm-up,
|samples - samples_per_insert * (inserts - min_size_to_sample)| <= error_buffer.
`error_buffer` must be >= max(1, samples_per_insert) (Reverb's check): a smaller window can
block both sides for good.

`record_insert` / `record_sample` count unconditionally (the learner may have to record
inserts it could not refuse); `wait_*` only wait, they do not record. Thread-safe; blocked
callers sleep on a condition variable that every record and `cancel` wakes.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any


class RateLimiterTimeout(TimeoutError):
    """`wait_sample` / `wait_insert` gave up after `timeout_s`; `waited_s` is how long it waited."""

    def __init__(self, what: str, n: int, waited_s: float) -> None:
        super().__init__(f"rate limiter: {what} of {n} not allowed within {waited_s:.3f} s")
        self.waited_s = waited_s


class RateLimiterCancelled(RuntimeError):
    """The limiter was cancelled (shutdown) while a caller waited."""


@dataclass
class RateLimiterStats:
    """Wait statistics (for metrics). A call is `blocked` if it had to wait at all."""

    sample_calls: int = 0
    sample_blocked: int = 0
    sample_wait_s: float = 0.0
    sample_timeouts: int = 0
    insert_calls: int = 0
    insert_blocked: int = 0
    insert_wait_s: float = 0.0
    insert_timeouts: int = 0


class SampleToInsertRatio:
    """Keep samples ≈ `samples_per_insert` × inserts within `error_buffer` (see the module docstring).

    samples_per_insert > 0 (gradient steps per episode); min_size_to_sample >= 1 (episodes
    before the first gradient step); error_buffer: a number >= max(1, samples_per_insert), or
    a (min_diff, max_diff) pair with max_diff - min_diff >= 2 * max(1, samples_per_insert).
    """

    def __init__(
        self,
        samples_per_insert: float,
        min_size_to_sample: int,
        error_buffer: float | tuple[float, float],
    ) -> None:
        if not samples_per_insert > 0:
            raise ValueError(f"samples_per_insert must be > 0, not {samples_per_insert}")
        if min_size_to_sample < 1:
            raise ValueError(f"min_size_to_sample must be >= 1, not {min_size_to_sample}")
        if isinstance(error_buffer, (int, float)):
            offset = samples_per_insert * min_size_to_sample
            min_diff, max_diff = offset - error_buffer, offset + error_buffer
        else:
            min_diff, max_diff = (float(x) for x in error_buffer)
        if max_diff - min_diff < 2 * max(1.0, samples_per_insert):
            raise ValueError(
                f"error_buffer must be >= max(1, samples_per_insert) = {max(1.0, samples_per_insert)} "
                f"(got min_diff {min_diff}, max_diff {max_diff}); a smaller one can block samples and inserts"
            )
        if min_diff > samples_per_insert * min_size_to_sample:
            raise ValueError(
                f"min_diff {min_diff} > samples_per_insert * min_size_to_sample: sampling could never start"
            )
        self.samples_per_insert = float(samples_per_insert)
        self.min_size_to_sample = int(min_size_to_sample)
        self.min_diff, self.max_diff = float(min_diff), float(max_diff)
        self._inserts = 0
        self._samples = 0
        self._cancelled = False
        self._cv = threading.Condition()
        self._stats = RateLimiterStats()

    # -- queries (all under the lock) ------------------------------------------------------
    @property
    def inserts(self) -> int:
        with self._cv:
            return self._inserts

    @property
    def samples(self) -> int:
        with self._cv:
            return self._samples

    @property
    def diff(self) -> float:
        """inserts * samples_per_insert - samples."""
        with self._cv:
            return self._diff()

    def _diff(self) -> float:
        return self._inserts * self.samples_per_insert - self._samples

    def _can_sample(self, n: int) -> bool:
        return self._inserts >= self.min_size_to_sample and self._diff() - n >= self.min_diff

    def _can_insert(self, n: int) -> bool:
        if self._inserts + n <= self.min_size_to_sample:
            return True
        return (self._inserts + n) * self.samples_per_insert - self._samples <= self.max_diff

    def can_sample(self, n: int = 1) -> bool:
        """Whether `n` samples (gradient steps) may happen now."""
        _check_n(n)
        with self._cv:
            return self._can_sample(n)

    def can_insert(self, n: int = 1) -> bool:
        """Whether `n` inserts (episodes) may happen now."""
        _check_n(n)
        with self._cv:
            return self._can_insert(n)

    def sample_allowance(self) -> int:
        """The largest n with `can_sample(n)` (0 if none): gradient steps allowed right now."""
        with self._cv:
            if self._inserts < self.min_size_to_sample:
                return 0
            k = max(0, math.floor(self._diff() - self.min_diff + 1e-9))
            while k > 0 and not self._can_sample(k):  # guard against float rounding
                k -= 1
            return k

    def insert_allowance(self) -> int:
        """The largest n with `can_insert(n)` (0 if none), e.g. a `max_episodes` for `mirror.sync`."""
        with self._cv:
            by_size = self.min_size_to_sample - self._inserts
            by_diff = math.floor((self.max_diff + self._samples) / self.samples_per_insert + 1e-9) - self._inserts
            k = max(0, by_size, by_diff)
            while k > 0 and not self._can_insert(k):
                k -= 1
            return k

    # -- records ---------------------------------------------------------------------------
    def record_insert(self, n: int = 1) -> None:
        """Count `n` inserts (whether or not they were allowed) and wake waiters."""
        _check_n(n)
        with self._cv:
            self._inserts += n
            self._cv.notify_all()

    def record_sample(self, n: int = 1) -> None:
        """Count `n` samples (whether or not they were allowed) and wake waiters."""
        _check_n(n)
        with self._cv:
            self._samples += n
            self._cv.notify_all()

    # -- waits -----------------------------------------------------------------------------
    def _wait(self, what: str, n: int, timeout_s: float | None) -> float:
        _check_n(n)
        ok = self._can_sample if what == "sample" else self._can_insert
        start = time.monotonic()
        deadline = None if timeout_s is None else start + max(0.0, timeout_s)
        blocked = False
        with self._cv:
            try:
                while not self._cancelled and not ok(n):
                    blocked = True
                    remaining = None if deadline is None else deadline - time.monotonic()
                    if remaining is not None and remaining <= 0:
                        setattr(self._stats, f"{what}_timeouts", getattr(self._stats, f"{what}_timeouts") + 1)
                        raise RateLimiterTimeout(what, n, time.monotonic() - start)
                    self._cv.wait(remaining)
                if self._cancelled:
                    raise RateLimiterCancelled("rate limiter cancelled")
                return time.monotonic() - start if blocked else 0.0
            finally:
                waited = time.monotonic() - start if blocked else 0.0
                s = self._stats
                setattr(s, f"{what}_calls", getattr(s, f"{what}_calls") + 1)
                setattr(s, f"{what}_blocked", getattr(s, f"{what}_blocked") + int(blocked))
                setattr(s, f"{what}_wait_s", getattr(s, f"{what}_wait_s") + waited)

    def wait_sample(self, n: int = 1, timeout_s: float | None = None) -> float:
        """Block until `can_sample(n)`; returns the seconds waited (0.0 if allowed at once).

        `timeout_s` None waits without limit, 0 checks once. Raises `RateLimiterTimeout` when
        not allowed within `timeout_s` seconds, `RateLimiterCancelled` after `cancel()`.
        Does not record the samples: call `record_sample(n)` once they are done.
        """
        return self._wait("sample", n, timeout_s)

    def wait_insert(self, n: int = 1, timeout_s: float | None = None) -> float:
        """Block until `can_insert(n)`; like `wait_sample`. Does not record the inserts."""
        return self._wait("insert", n, timeout_s)

    def cancel(self) -> None:
        """Wake every waiter with `RateLimiterCancelled`, now and for later waits (shutdown)."""
        with self._cv:
            self._cancelled = True
            self._cv.notify_all()

    # -- metrics and checkpoint ------------------------------------------------------------
    def stats(self) -> dict[str, float]:
        """Counts and wait times (seconds) of the `wait_*` calls, plus inserts, samples, diff."""
        with self._cv:
            return {**asdict(self._stats), "inserts": self._inserts, "samples": self._samples, "diff": self._diff()}

    def state(self) -> dict[str, Any]:
        """JSON-able state for a checkpoint: the counts and the configuration they belong to."""
        with self._cv:
            return {
                "inserts": self._inserts,
                "samples": self._samples,
                "samples_per_insert": self.samples_per_insert,
                "min_size_to_sample": self.min_size_to_sample,
                "min_diff": self.min_diff,
                "max_diff": self.max_diff,
            }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore the counts from `state()` (the configuration may differ: new limits apply)."""
        with self._cv:
            self._inserts, self._samples = int(state["inserts"]), int(state["samples"])
            self._cv.notify_all()


def _check_n(n: int) -> None:
    if n < 1:
        raise ValueError(f"n must be >= 1, not {n}")
