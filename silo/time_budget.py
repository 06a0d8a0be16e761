"""A run's wall-clock budget: when to stop training so the result is written by the deadline.

`silo train --time-budget 2h` (local and `--distributed`) means: the final evaluation on every
held-out demonstration is written within two hours of the command's start. Training therefore
stops at the first episode (local) or update round (distributed learner) where the time left is
less than what the final evaluation and the last checkpoint are expected to take:

    stop when  now + reserve_s  >=  deadline,   reserve_s = SAFETY * eval_s_per_demo * demos + margin_s

`eval_s_per_demo` is measured, never guessed: the mean of the latest periodic evaluation, or
before one has run, of the latest timed greedy episodes (`note_eval`). The budget counts from
each invocation's start: a resumed run gets its own budget.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable

UNBOUNDED_STEPS = 1_000_000_000
"""`steps` of a run given a time budget and no env-step budget: the deadline ends it."""
SAFETY = 1.25
"""Headroom on the measured evaluation cost (the trained policy's episodes vary in length)."""
MARGIN_S = 15.0
"""Seconds kept for the last checkpoint and the result files."""

_UNITS_S = {"": 1.0, "s": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0}
_DURATION = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*(s|m|min|h|)\s*$")


def parse_duration(text: str) -> float:
    """Seconds of a duration such as `2h`, `20m`, `90s`, `1.5h` or `1200` (seconds).

    ValueError (one line naming the text) for anything else, a negative or a non-finite value.
    """
    match = _DURATION.match(str(text).lower())
    if match is None:
        raise ValueError(f"bad duration {text!r}: use e.g. 2h, 20m, 90s or seconds (1200)")
    return float(match.group(1)) * _UNITS_S[match.group(2)]


def format_duration(seconds: float) -> str:
    """`2h`, `20m`, `90s`: the shortest exact spelling of whole seconds, else `1234.5s`."""
    for unit, size in (("h", 3600.0), ("m", 60.0)):
        if seconds >= size and seconds % size == 0:
            return f"{int(seconds // size)}{unit}"
    return f"{seconds:g}s"


class Deadline:
    """When training must stop for the final evaluation of `final_demos` demos to end by `at`.

    `at` is a time on `clock` (seconds): `time.monotonic` in one process; `time.time` when the
    deadline is set by one process (the distributed driver) and kept by another (the learner).
    """

    def __init__(self, at: float, final_demos: int, clock: Callable[[], float] = time.monotonic) -> None:
        if final_demos <= 0:
            raise ValueError(f"final_demos must be > 0 (got {final_demos})")
        self.at = at
        self.final_demos = final_demos
        self.clock = clock
        self.eval_s_per_demo: float | None = None

    @classmethod
    def from_budget(cls, budget_s: float, final_demos: int, clock: Callable[[], float] = time.monotonic) -> Deadline:
        """A deadline `budget_s` seconds from now on `clock`."""
        return cls(clock() + budget_s, final_demos, clock)

    def note_eval(self, seconds: float, demos: int) -> None:
        """Record a timed greedy evaluation of `demos` demos (replaces the previous figure)."""
        if demos > 0 and seconds >= 0.0:
            self.eval_s_per_demo = seconds / demos

    def reserve_s(self) -> float:
        """Seconds kept for the final evaluation and the last checkpoint."""
        per_demo = self.eval_s_per_demo if self.eval_s_per_demo is not None else 0.0
        return SAFETY * per_demo * self.final_demos + MARGIN_S

    def left_s(self) -> float:
        """Seconds until the deadline (negative after it)."""
        return self.at - self.clock()

    def reached(self) -> bool:
        """True once training must stop: what is left no longer covers `reserve_s`."""
        return self.left_s() <= self.reserve_s()
