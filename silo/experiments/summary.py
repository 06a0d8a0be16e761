"""What the recorded runs of a sweep's groups say: final figures over seeds, curves, time to a level.

A recorded run folder (`results/runs/<task>/<name>/`) holds `final_eval.json` (the evaluation on
every held-out demonstration at the end), `metrics.csv` (one row per evaluation: the periodic
ones on the first `eval_num` held-out demos, then the final one, `source` = "final" where the
column exists) and `info.json` (`env_steps`, `warm_started_from`). `summarize` turns a `Group`'s
cells into the runs recorded for them (`records.find_run`) and their mean and min-max; cells
with no recorded run are counted, not guessed. Reading a bad file raises `RunFileError` naming it.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from silo.experiments.plans import Group
from silo.experiments.records import find_run


class RunFileError(ValueError):
    """A recorded run's file is missing, unreadable or lacks a field; the message names it."""


@dataclass(frozen=True)
class EvalRow:
    """One held-out evaluation of a run: env steps (counted from the run's own start, or for a
    warm start from the start of the run its weights came from), success rate, coverage."""

    env_steps: float
    success: float
    coverage: float
    final: bool
    """Whether it is the final evaluation (every held-out demo) rather than a periodic one."""


@dataclass(frozen=True)
class RunRecord:
    """A recorded run's final evaluation and evaluation rows."""

    folder: Path
    seed: int
    success: float
    coverage: float
    env_steps: int
    """Env steps of the run, plus those of the run it was warm-started from."""
    rows: tuple[EvalRow, ...]
    eval_every: int
    """Env steps between its periodic evaluations (config.json)."""


@dataclass(frozen=True)
class Spread:
    """Mean, min and max of one figure over the recorded seeds."""

    mean: float
    low: float
    high: float


@dataclass(frozen=True)
class GroupSummary:
    """The recorded runs of a group's cells; `planned` counts the cells (seeds) it has."""

    runs: tuple[RunRecord, ...]
    planned: int

    @property
    def recorded(self) -> int:
        return len(self.runs)

    @property
    def success(self) -> Spread | None:
        return spread([r.success for r in self.runs])

    @property
    def coverage(self) -> Spread | None:
        return spread([r.coverage for r in self.runs])


def spread(values: Sequence[float]) -> Spread | None:
    """Mean and min-max of `values`; None for none."""
    if not values:
        return None
    return Spread(sum(values) / len(values), min(values), max(values))


def _json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RunFileError(f"{path}: cannot read ({exc})") from exc
    if not isinstance(data, dict):
        raise RunFileError(f"{path}: not a JSON object")
    return data


def _number(path: Path, data: dict[str, Any], key: str) -> float:
    try:
        value = float(data[key])
    except (KeyError, TypeError, ValueError) as exc:
        raise RunFileError(f"{path}: no numeric {key!r}") from exc
    if not math.isfinite(value):
        raise RunFileError(f"{path}: {key!r} is {value}")
    return value


def read_rows(folder: Path, offset: float = 0.0) -> list[EvalRow]:
    """The evaluation rows of `folder/metrics.csv`, env steps shifted by `offset`."""
    path = folder / "metrics.csv"
    try:
        with path.open(newline="") as f:
            raw = list(csv.DictReader(f))
    except OSError as exc:
        raise RunFileError(f"{path}: cannot read ({exc})") from exc
    rows = []
    for i, r in enumerate(raw, start=2):
        where = Path(f"{path}:{i}")
        rows.append(
            EvalRow(
                _number(where, r, "env_steps") + offset,
                _number(where, r, "success_rate"),
                _number(where, r, "coverage"),
                r.get("source") == "final",
            )
        )
    return rows


def curve_rows(folder: Path) -> list[EvalRow]:
    """The run's evaluation rows; a warm start's follow those of the run it started from (a
    sibling folder, `info.json`'s `warm_started_from`), its env steps counted on from that run's."""
    info = _json(folder / "info.json")
    source = info.get("warm_started_from")
    if not source:
        return read_rows(folder)
    start = folder.parent / str(source)
    return [*curve_rows(start), *read_rows(folder, float(total_env_steps(start)))]


def total_env_steps(folder: Path) -> int:
    """`info.json`'s env steps, plus those of the run it was warm-started from (recursively)."""
    info = _json(folder / "info.json")
    steps = int(_number(folder / "info.json", info, "env_steps"))
    source = info.get("warm_started_from")
    return steps + (total_env_steps(folder.parent / str(source)) if source else 0)


def read_run(folder: Path) -> RunRecord:
    """A recorded run folder's final figures and evaluation rows (`RunFileError` for a bad file)."""
    final = _json(folder / "final_eval.json")
    config = _json(folder / "config.json")
    return RunRecord(
        folder=folder,
        seed=int(_number(folder / "config.json", config, "seed")),
        success=_number(folder / "final_eval.json", final, "success_rate"),
        coverage=_number(folder / "final_eval.json", final, "coverage"),
        env_steps=total_env_steps(folder),
        rows=tuple(curve_rows(folder)),
        eval_every=int(config.get("eval_every", 10_000)),
    )


def summarize(results: Path, group: Group) -> GroupSummary:
    """The recorded runs (under `results`, i.e. `results/runs`) of `group`'s cells, in cell order."""
    runs = []
    for cell in group.cells:
        folder = find_run(results, cell)
        if folder is not None:
            runs.append(read_run(folder))
    return GroupSummary(tuple(runs), len(group.cells))


def steps_to(rows: Sequence[EvalRow], level: float) -> float | None:
    """Env steps of the first periodic evaluation with success >= `level` (the final evaluation
    where the run has no periodic one there); None if none reached it."""
    periodic = [r for r in rows if not r.final]
    for r in periodic or rows:
        if r.success >= level:
            return r.env_steps
    return None


@dataclass(frozen=True)
class MeanCurve:
    """Success over seeds against env steps: at each step, the mean, min and max over the runs
    whose evaluations span it (`n` of them), each run read between its evaluations linearly."""

    steps: tuple[float, ...]
    mean: tuple[float, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    n: tuple[int, ...]


def mean_curve(runs: Sequence[RunRecord], grid: float = 1000.0) -> MeanCurve:
    """`MeanCurve` of `runs` at every env step (rounded to `grid`: evaluations land a few steps
    past their period) any of them evaluated at; a run's last row at a step counts (its final
    evaluation, on every held-out demo, repeats its last periodic step)."""
    series = []
    for run in runs:
        by_step = {round(r.env_steps / grid) * grid: r.success for r in run.rows}
        xs = np.array(sorted(by_step))
        series.append((xs, np.array([by_step[x] for x in xs])))
    steps = sorted({float(x) for xs, _ in series for x in xs})
    mean, low, high, n = [], [], [], []
    for step in steps:
        values = [float(np.interp(step, xs, ys)) for xs, ys in series if xs[0] <= step <= xs[-1]]
        mean.append(sum(values) / len(values))
        low.append(min(values))
        high.append(max(values))
        n.append(len(values))
    return MeanCurve(tuple(steps), tuple(mean), tuple(low), tuple(high), tuple(n))
