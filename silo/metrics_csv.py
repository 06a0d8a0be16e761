"""`metrics.csv`: one row per evaluation, the same columns for the local and the distributed runner.

Columns (`CSV_FIELDS`): the counters at the evaluation (`env_steps`, `episodes`, `updates`), this
process's wall seconds and env steps per second, the evaluation's figures, the training episodes'
recent sub-goal and task success (`train_figures`), and the last update's diagnostics
(`STAT_KEYS`). The distributed learner adds the weights version evaluated and the row's source
("evaluator" or "final").
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

STAT_KEYS = (
    "low/q_loss",
    "low/actor_loss",
    "low/alpha",
    "low/q_mean",
    "low/entropy",
    "meta/q_loss",
    "meta/q_mean",
    "meta/epsilon",
)
"""The update diagnostics a row keeps (what `SiloAgent.update` returns)."""

EVAL_FIGURES = ("success_rate", "coverage", "subgoal_reach_rate", "mean_skip")
"""The evaluation's figures a row keeps (also the `eval/...` scalars)."""

TRAIN_FIGURES = ("train_subgoal_success", "train_success")

COUNTERS = ("env_steps", "episodes", "updates", "wall_s", "steps_per_s")

CSV_FIELDS = (*COUNTERS, *EVAL_FIGURES, *TRAIN_FIGURES, "weights_version", "source", *STAT_KEYS)
"""The distributed learner's columns."""

LOCAL_CSV_FIELDS = (*COUNTERS, *EVAL_FIGURES, *TRAIN_FIGURES, "eval_demos", "eval_s", *STAT_KEYS)
"""The local runner's columns: the evaluation runs in the training process, so each row also
has the demos it used and `eval_s`, the wall seconds spent evaluating so far (this one included):
`wall_s - eval_s` is the training's own wall-clock."""


def train_figures(recent: Iterable[tuple[int, int, bool]]) -> dict[str, float]:
    """Mean sub-goal success (reached / chosen) and task success of recent training episodes,
    each given as (sub-goals chosen, sub-goals reached, success); 0.0 for none."""
    episodes = list(recent)
    if not episodes:
        return {"train_subgoal_success": 0.0, "train_success": 0.0}
    return {
        "train_subgoal_success": float(np.mean([r[1] / max(r[0], 1) for r in episodes])),
        "train_success": float(np.mean([r[2] for r in episodes])),
    }


def eval_row(
    counters: Mapping[str, Any],
    result: Mapping[str, Any],
    train: Mapping[str, float],
    stats: Mapping[str, float],
    **extra: Any,
) -> dict[str, Any]:
    """One row: `counters` (the `COUNTERS`), the `EVAL_FIGURES` of `result`, `train`
    (`train_figures`, as the caller rounds them), `extra` columns, then the `STAT_KEYS` of
    `stats` rounded to 5 digits (a row before the first update has none)."""
    return {
        **{k: counters[k] for k in COUNTERS},
        **{k: result[k] for k in EVAL_FIGURES},
        **{k: train[k] for k in TRAIN_FIGURES},
        **extra,
        **{k: round(v, 5) for k, v in stats.items() if k in STAT_KEYS},
    }


def append_row(path: Path, row: Mapping[str, Any], fields: Sequence[str] | None = None) -> None:
    """Append `row` to the CSV file `path`, with the header first when the file is new.

    `fields`: the columns of a new file (missing values blank, others dropped); None: the row's
    own keys. A file that exists keeps its header's columns (a resumed run's older file included).
    """
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as f:
            fields = next(csv.reader(f), None) or fields
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(fields or row), restval="", extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)
