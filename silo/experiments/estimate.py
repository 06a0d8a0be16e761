"""How long a sweep's runs take: env steps per second measured by the recorded runs.

A recorded local run's metrics.csv has, per evaluation row, `env_steps`, `wall_s` (seconds since
its process started, evaluations included) and `steps_per_s` (env steps since that process
started over `wall_s`); the last row is its final evaluation. A run's speed is that last row's
`steps_per_s` (a resumed run's: the speed of its last process). Distributed runs (a run.json
beside metrics.csv) run at another speed and are left out.

`Rates.of(task, meta)` is the median over the recorded runs of (task, meta); failing those, of
the task's runs with any meta policy; failing those, of every recorded local run; failing that,
`FALLBACK_STEPS_PER_S`. Each answer says which it is. The runs' hosts and how many ran beside
each differ, so an estimate is a rough figure, not a promise.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from silo.experiments.recording import metrics_rows

FALLBACK_STEPS_PER_S = 20.0
"""The speed assumed with no recorded local run at all (a 2-core CPU host, one run per core)."""


@dataclass(frozen=True)
class Rate:
    """A speed in env steps per second and where it comes from (`source`, in words)."""

    steps_per_s: float
    source: str


def run_speed(folder: Path) -> tuple[str, str, float] | None:
    """(task, meta, env steps/s) of a recorded local run, or None when it has no usable figure."""
    if (folder / "run.json").is_file():
        return None
    rows = metrics_rows(folder / "metrics.csv")
    try:
        config = json.loads((folder / "config.json").read_text())
        speed = float(rows[-1]["steps_per_s"]) if rows else 0.0
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if speed <= 0:
        return None
    return str(config.get("task", folder.parent.name)), str(config.get("meta", "learned")), speed


@dataclass
class Rates:
    """The speeds of recorded runs, by (task, meta)."""

    speeds: dict[tuple[str, str], list[float]] = field(default_factory=dict)

    @classmethod
    def measured(cls, results: Path) -> Rates:
        """The speeds of every recorded local run under `results` (`results/runs`)."""
        rates = cls()
        for csv_path in sorted(results.glob("*/*/metrics.csv")):
            found = run_speed(csv_path.parent)
            if found is not None:
                rates.speeds.setdefault((found[0], found[1]), []).append(found[2])
        return rates

    def of(self, task: str, meta: str) -> Rate:
        """The speed a run of (task, meta) is expected to have (see the module docstring)."""
        tiers: tuple[tuple[Iterable[float], str], ...] = (
            (self.speeds.get((task, meta), []), f"{task} {meta}"),
            ([s for (t, _), v in self.speeds.items() if t == task for s in v], f"{task} (any meta)"),
            ([s for v in self.speeds.values() for s in v], "local (any task)"),
        )
        for values, label in tiers:
            found = list(values)
            if found:
                return Rate(statistics.median(found), f"median of {len(found)} recorded {label} run(s)")
        return Rate(FALLBACK_STEPS_PER_S, "no recorded run: assumed")


def duration(seconds: float) -> str:
    """`seconds` in words: `45 s`, `12 min`, `3.4 h`."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def sweep_hours(run_seconds: Iterable[float], parallel: int) -> float:
    """Hours to run jobs of these lengths in this order, `parallel` at a time, each started when
    one ends (each run's speed taken as unchanged by the others running beside it)."""
    lanes = [0.0] * max(parallel, 1)
    for seconds in run_seconds:
        lanes[lanes.index(min(lanes))] += seconds
    return max(lanes) / 3600
