"""Which recorded run (`results/runs/<task>/<name>/`) is a sweep cell's.

A cell's run is the folder named `Cell.name` when it holds a final evaluation; failing that, any
recorded run of the task trained from scratch with the cell's config (the same fields, defaults
for the rest, the fields that do not change training aside) to the cell's budget. So runs
recorded before the sweep existed count as its cells and are not run again.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from silo.config import TrainConfig
from silo.experiments.plans import Cell
from silo.tasks import task_spec

NOT_TRAINING = frozenset(
    {
        "time_budget_s",
        "eval_every",
        "eval_num",
        "checkpoint_every",
        "checkpoint_every_s",
        "torch_threads",
        "learner_threads",
        "learner_processes",
    }
)
"""Config fields that change how a run is watched or scheduled, not what it learns."""


def cell_config(cell: Cell) -> dict[str, Any]:
    """The full config (every `TrainConfig` field) a run of `cell` has, as saved in config.json."""
    demos = task_spec(cell.task).demo_task
    given = {"train_demos": f"data/{demos}-train.h5", "eval_demos": f"data/{demos}-test.h5", **cell.config()}
    return dataclasses.asdict(TrainConfig(**given))


def matches(cell: Cell, config: dict[str, Any]) -> bool:
    """Whether a saved run config (config.json; fields it lacks are defaults) is `cell`'s."""
    wanted = cell_config(cell)
    defaults = dataclasses.asdict(TrainConfig(task=cell.task))
    return all(config.get(key, defaults[key]) == value for key, value in wanted.items() if key not in NOT_TRAINING)


def _is_cells_run(folder: Path, cell: Cell) -> bool:
    try:
        config = json.loads((folder / "config.json").read_text())
        info = json.loads((folder / "info.json").read_text()) if (folder / "info.json").is_file() else {}
    except (OSError, ValueError):
        return False
    if info.get("warm_started_from") or config.get("init_weights"):
        return False
    return matches(cell, config) and int(info.get("env_steps", cell.steps)) >= cell.steps


def find_run(results: Path, cell: Cell) -> Path | None:
    """The recorded run of `cell` under `results` (`results/runs`), or None if it has none."""
    own = results / cell.task / cell.name
    if (own / "final_eval.json").is_file():
        return own
    for final in sorted((results / cell.task).glob("*/final_eval.json")):
        if _is_cells_run(final.parent, cell):
            return final.parent
    return None
