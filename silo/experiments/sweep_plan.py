"""What a sweep still has to run: each cell recorded (skipped), resumable or to start.

A cell is recorded when `find_run(results, cell)` finds its run; otherwise it is a `Job` whose run
folder is `runs/<task>/<cell.name>`, resumed when that folder holds a checkpoint
(`checkpoint/config.json`) and started from scratch otherwise. `Job.command` is the `silo train`
command line; `estimate_lines` says how long the jobs take at the speeds of the recorded runs
(`silo.experiments.estimate`).
"""

from __future__ import annotations

import fnmatch
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from silo.experiments.estimate import Rates, duration, sweep_hours
from silo.experiments.plans import Cell, Sweep
from silo.experiments.records import find_run

TRAIN_COMMAND = (sys.executable, "-m", "silo", "train")
"""How a cell runs: `silo train` (the local runner, `silo.train`) in a child process."""


def config_flags(cell: Cell) -> list[str]:
    """`Cell.config()` as `silo train` flags (`--meta-window 7`, ...), in the config's order."""
    flags: list[str] = []
    for key, value in cell.config().items():
        flags += ["--" + key.replace("_", "-"), str(value)]
    return flags


@dataclass(frozen=True)
class Job:
    """One cell to run: its run folder `out`, its summary folder `dest`, and the env steps its
    checkpoint holds (`done_steps`; None to start from scratch)."""

    cell: Cell
    out: Path
    dest: Path
    done_steps: int | None = None

    @property
    def label(self) -> str:
        return f"{self.cell.task}/{self.cell.name}"

    @property
    def resume(self) -> bool:
        return self.done_steps is not None

    def command(self, train_command: Sequence[str] = TRAIN_COMMAND) -> list[str]:
        """The `silo train` command of this job: `--resume --steps N` on a checkpoint, else the cell's config."""
        if self.resume:
            return [
                *train_command,
                "--resume",
                "--out",
                str(self.out),
                "--steps",
                str(self.cell.steps),
                "--no-progress",
            ]
        return [*train_command, *config_flags(self.cell), "--out", str(self.out), "--no-progress"]

    def recreate(self) -> str:
        """The from-scratch command that re-creates this cell's run (info.json's `recreate`)."""
        return " ".join(["silo train", *config_flags(self.cell), "--out", str(self.out)])

    def remaining_steps(self) -> int:
        return max(self.cell.steps - (self.done_steps or 0), 0)


def checkpoint_steps(out: Path) -> int | None:
    """The env steps of `out`'s checkpoint, or None when it has none (no `checkpoint/config.json`)."""
    ckpt = out / "checkpoint"
    if not (ckpt / "config.json").is_file():
        return None
    try:
        return int(json.loads((ckpt / "state.json").read_text())["env_steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


@dataclass(frozen=True)
class Plan:
    """The selected cells of a sweep, split into recorded ones and jobs (in run order)."""

    sweep: Sweep
    cells: tuple[Cell, ...]
    recorded: dict[Cell, Path]
    jobs: tuple[Job, ...]

    @property
    def resumed(self) -> int:
        return sum(job.resume for job in self.jobs)


def select(cells: Sequence[Cell], only: str | None) -> tuple[Cell, ...]:
    """The cells whose `<task>/<name>` matches the glob `only` (all when None); ValueError when none does."""
    if only is None:
        return tuple(cells)
    chosen = tuple(c for c in cells if fnmatch.fnmatchcase(f"{c.task}/{c.name}", only))
    if not chosen:
        raise ValueError(f"--only {only!r} matches no cell (cells are named like {cells[0].task}/{cells[0].name})")
    return chosen


def plan(sweep: Sweep, runs: Path, results: Path, only: str | None = None) -> Plan:
    """Which of `sweep`'s cells (those matching `only`) are recorded under `results` and which run under `runs`."""
    cells = select(sweep.cells, only)
    recorded: dict[Cell, Path] = {}
    jobs: list[Job] = []
    for cell in cells:
        found = find_run(results, cell)
        if found is not None:
            recorded[cell] = found
            continue
        out = runs / cell.task / cell.name
        jobs.append(Job(cell, out, results / cell.task / cell.name, checkpoint_steps(out)))
    return Plan(sweep, cells, recorded, tuple(jobs))


def job_seconds(job: Job, rates: Rates) -> float:
    return job.remaining_steps() / rates.of(job.cell.task, job.cell.meta).steps_per_s


def estimate_lines(p: Plan, rates: Rates, parallel: int) -> list[str]:
    """The plan and how long it takes: counts, one line per (task, meta) of the jobs, the total."""
    lines = [
        f"{p.sweep.name}: {len(p.cells)} cells: {len(p.recorded)} recorded, {p.resumed} to resume, "
        f"{len(p.jobs) - p.resumed} to run"
    ]
    groups: dict[tuple[str, str], list[Job]] = {}
    for job in p.jobs:
        groups.setdefault((job.cell.task, job.cell.meta), []).append(job)
    for (task, meta), jobs in groups.items():
        rate = rates.of(task, meta)
        steps = sum(j.remaining_steps() for j in jobs)
        lines.append(
            f"  {task} {meta}: {len(jobs)} run(s), {steps} env steps at {rate.steps_per_s:.1f} env steps/s "
            f"({rate.source}): {duration(steps / rate.steps_per_s)}"
        )
    hours = sweep_hours((job_seconds(j, rates) for j in p.jobs), parallel)
    lines.append(
        f"estimate: {hours:.1f} h at --parallel {parallel} (speeds of the recorded runs, on their hosts; "
        "runs beside each other on too few cores go slower)"
    )
    return lines
