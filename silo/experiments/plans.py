"""The sweeps behind docs/results.md: every run of Table 1 and of the paper's ablations (Sec. 4.4).

A `Cell` is one `silo train` run from scratch: task, meta policy, seed, env-step budget and the
config fields it sets beside the defaults. A `Sweep` is a named tuple of cells, grouped into
the rows or settings a table or figure shows. `silo experiments table1|ablations` runs a sweep
(`silo.experiments.sweep`); `scripts/make_results.py` draws its tables and figures from the
same cells, so the two cannot disagree on what a cell is.

Cells that are the same run (the 20-demo setting of the demo-count ablation is Table 1's learned
Obstacle push cell, the window ablation's default-reach arm is Table 1's learned Pick-and-place
cell) are one `Cell`: equal cells share a run folder.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

TABLE1_TASKS = ("obstacle-push", "pick-and-place", "furniture-assembly", "obstacle-push-real")
METAS = ("sequential", "random-skip", "learned")
SEEDS = (0, 1, 2)

TABLE1_BUDGETS: dict[str, int] = {
    "obstacle-push": 1_000_000,
    "pick-and-place": 30_000,
    "furniture-assembly": 500_000,
    "obstacle-push-real": 400_000,
}
"""Env steps of every Table 1 run of a task, whatever its meta policy: where the learned meta
policy's curve has flattened in the recorded runs (docs/results.md, "Learning curves")."""

TASK_FIELDS: dict[str, dict[str, Any]] = {
    "obstacle-push": {"meta_window": 7},
    "obstacle-push-real": {"meta_window": 10},
}
"""Config fields a task's cells set for every meta policy (docs/results.md, "Meta window"):
Obstacle push picks among 7 frames, the real twin among 10 (the paper: 5)."""

DEMO_COUNTS = (10, 20, 40, 60, 80, 100)
"""Training-demonstration counts of the demo-count ablation (the paper's Sec. 4.4)."""
DEMO_COUNT_POOL = "data/obstacle-push-train-100.h5"
"""The 100-demo training pool (generator seed 0: its first 20 are the default train split); the
count-N cell trains on its first N (`demo_count_file`)."""


def demo_count_file(count: int) -> str:
    """The training file of the demo-count cell with `count` demonstrations."""
    return "data/obstacle-push-train.h5" if count == 20 else f"data/obstacle-push-train-{count}.h5"


@dataclass(frozen=True)
class Cell:
    """One from-scratch `silo train` run: `fields` are config fields beyond task/meta/seed/steps."""

    task: str
    meta: str
    seed: int
    steps: int
    fields: tuple[tuple[str, Any], ...] = ()

    @property
    def name(self) -> str:
        """Its run folder's name under `results/runs/<task>/` (and `runs/<task>/`), e.g.
        `learned-w10-s0-30k`: meta, the fields that differ from the task's, seed, budget."""
        extra = dict(self.fields)
        for key, value in TASK_FIELDS.get(self.task, {}).items():
            if extra.get(key) == value:
                del extra[key]
        tags = [f"w{extra.pop('meta_window')}"] if "meta_window" in extra else []
        if "train_demos" in extra:
            train_demos = str(extra.pop("train_demos"))
            tags.append(f"demos{20 if train_demos == demo_count_file(20) else demo_count_of(train_demos)}")
        tags += [f"{k.replace('_', '')}{v}" for k, v in sorted(extra.items())]
        return "-".join([self.meta, *tags, f"s{self.seed}", _steps_tag(self.steps)])

    def config(self) -> dict[str, Any]:
        """The config fields `silo train` is given for this cell (the rest are defaults)."""
        return {"task": self.task, "meta": self.meta, "seed": self.seed, "steps": self.steps, **dict(self.fields)}


@dataclass(frozen=True)
class Group:
    """A row of a table or a line of a figure: the cells of one setting, one per seed."""

    key: str
    label: str
    cells: tuple[Cell, ...]


@dataclass(frozen=True)
class Sweep:
    """A named set of groups; `cells` lists each distinct cell once, in run order."""

    name: str
    groups: tuple[Group, ...]

    @property
    def cells(self) -> tuple[Cell, ...]:
        seen: dict[Cell, None] = {}
        for group in self.groups:
            for cell in group.cells:
                seen.setdefault(cell)
        return tuple(seen)

    def group(self, key: str) -> Group:
        for group in self.groups:
            if group.key == key:
                return group
        raise KeyError(f"{self.name} has no group {key!r} (has {', '.join(g.key for g in self.groups)})")


def _steps_tag(steps: int) -> str:
    return f"{steps // 1_000_000}m" if steps % 1_000_000 == 0 else f"{steps // 1000}k"


def demo_count_of(path: str) -> int | None:
    """N when `path` is a file of the demo-count pool's form (`data/obstacle-push-train-N.h5`, the
    pool itself included), else None."""
    stem = Path(path).name.removesuffix(".h5")
    head, _, tail = stem.rpartition("-")
    if Path(path).parent == Path("data") and head == "obstacle-push-train" and tail.isdigit():
        return int(tail)
    return None


def _cells(task: str, meta: str, seeds: tuple[int, ...], steps: int, **fields: Any) -> tuple[Cell, ...]:
    merged = {**TASK_FIELDS.get(task, {}), **fields}
    return tuple(Cell(task, meta, seed, steps, tuple(sorted(merged.items()))) for seed in seeds)


def table1(seeds: tuple[int, ...] = SEEDS, budgets: dict[str, int] | None = None) -> Sweep:
    """Table 1: 4 tasks x (sequential, random-skip, learned) x `seeds`, one budget per task."""
    steps = {**TABLE1_BUDGETS, **(budgets or {})}
    groups = tuple(
        Group(f"{task}/{meta}", f"{task} {meta}", _cells(task, meta, seeds, steps[task]))
        for task in TABLE1_TASKS
        for meta in METAS
    )
    return Sweep("table1", groups)


def ablations(
    seeds: tuple[int, ...] = SEEDS, count_seeds: tuple[int, ...] | None = None, budgets: dict[str, int] | None = None
) -> Sweep:
    """The paper's two ablations (Sec. 4.4, Fig. 5).

    - window: Pick-and-place with window 5 (Table 1's learned cells) against the reduced-reach
      variant with window 10 (the paper's pair), and the reduced reach with window 5 (the window
      that cannot step over its 5-8 infeasible frames), at Pick-and-place's Table 1 budget;
    - demo count: Obstacle push's learned meta policy trained on the first 10-100 demonstrations
      of the 100-demo pool, at Obstacle push's Table 1 budget, `count_seeds` (default `seeds`).
    """
    steps = {**TABLE1_BUDGETS, **(budgets or {})}
    pick = steps["pick-and-place"]
    window = (
        Group("window/w5", "window 5, reach 0.10 m", _cells("pick-and-place", "learned", seeds, pick)),
        Group(
            "window/short-w10",
            "window 10, reach 0.06 m",
            _cells("pick-and-place-short-reach", "learned", seeds, pick, meta_window=10),
        ),
        Group(
            "window/short-w5",
            "window 5, reach 0.06 m",
            _cells("pick-and-place-short-reach", "learned", seeds, pick, meta_window=5),
        ),
    )
    counts = tuple(
        Group(
            f"demos/{n}",
            f"{n} training demos",
            _cells(
                "obstacle-push",
                "learned",
                seeds if count_seeds is None else count_seeds,
                steps["obstacle-push"],
                **({} if n == 20 else {"train_demos": demo_count_file(n)}),
            ),
        )
        for n in DEMO_COUNTS
    )
    return Sweep("ablations", window + counts)


SWEEPS = {"table1": table1, "ablations": ablations}
"""Sweep name -> the function building it."""
