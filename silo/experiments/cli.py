"""`silo experiments table1|ablations`: run every cell of a sweep from scratch, resumably.

    silo experiments table1 [--seeds 0,1,2] [--budget TASK=STEPS]... [--only GLOB] [--parallel N]
                            [--runs runs] [--results results/runs] [--machine TEXT] [--dry-run]
    silo experiments ablations [--count-seeds 0] ...

Run from the repository root: the cells' demo files are `data/...` relative to it. The steps:
the plan (`sweep_plan.plan`: recorded cells are skipped, checkpointed ones resumed) and its time
estimate; the demo files made when missing and checked disjoint (`demo_files`); then the runs
(`sweep.run_jobs`), each recorded to `results/runs/<task>/<name>/` when it ends. `--dry-run` stops
after printing the plan, the estimate and the commands. Bad options print `error: ...` and exit 2;
a failed run makes the exit status 1, a signal 130.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from silo.experiments import demo_files
from silo.experiments.estimate import Rates
from silo.experiments.plans import DEMO_COUNT_POOL, SWEEPS, TABLE1_BUDGETS, Sweep, ablations, demo_count_of, table1
from silo.experiments.recording import describe_host
from silo.experiments.sweep import run_jobs
from silo.experiments.sweep_plan import TRAIN_COMMAND, Plan, estimate_lines, plan

__all__ = ["add_experiments_subparser", "build_sweep", "cmd_experiments", "parse_budgets", "parse_seeds"]


def add_experiments_subparser(subparsers: Any) -> argparse.ArgumentParser:
    """Add `experiments SWEEP [options]` to the `silo` command's subparsers."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "experiments", help="run the Table 1 or ablation sweep (skips recorded cells, resumes checkpointed ones)"
    )
    p.add_argument("sweep", help=f"which sweep: {', '.join(SWEEPS)}")
    p.add_argument("--seeds", default=None, help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--count-seeds", default=None, help="ablations: seeds of the demo-count cells (default: --seeds)")
    budgets = ", ".join(f"{t}={s}" for t, s in TABLE1_BUDGETS.items())
    p.add_argument(
        "--budget", action="append", default=[], help=f"TASK=STEPS, repeatable: a task's env steps (default {budgets})"
    )
    p.add_argument("--only", default=None, help="run only the cells whose <task>/<name> matches this glob")
    p.add_argument("--parallel", type=int, default=1, help="runs at a time (default 1)")
    p.add_argument("--runs", default="runs", help="folder of the run folders (default runs)")
    p.add_argument("--results", default="results/runs", help="folder of the recorded runs (default results/runs)")
    p.add_argument("--machine", default=None, help="info.json's machine (default: this host's CPU count and model)")
    p.add_argument("--dry-run", action="store_true", help="print the plan, the estimate and the commands only")
    p.set_defaults(func=cmd_experiments)
    return p


def parse_seeds(text: str, flag: str = "--seeds") -> tuple[int, ...]:
    """`0,1,2` -> (0, 1, 2); ValueError for anything else (empty, negative, repeated, not integers)."""
    try:
        seeds = tuple(int(part) for part in text.split(","))
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected comma-separated integers like 0,1,2") from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"{flag} {text!r}: seeds must be distinct and >= 0")
    return seeds


def parse_budgets(items: Sequence[str]) -> dict[str, int]:
    """[`pick-and-place=30000`, ...] -> {task: env steps}; ValueError for an unknown task or a bad count."""
    budgets: dict[str, int] = {}
    for item in items:
        task, sep, steps = item.partition("=")
        if not sep or task not in TABLE1_BUDGETS:
            raise ValueError(f"--budget {item!r}: expected TASK=STEPS with TASK one of {', '.join(TABLE1_BUDGETS)}")
        try:
            value = int(steps.replace("_", ""))
        except ValueError:
            raise ValueError(f"--budget {item!r}: STEPS must be a whole number of env steps") from None
        if value < 1:
            raise ValueError(f"--budget {item!r}: STEPS must be >= 1")
        budgets[task] = value
    return budgets


def build_sweep(args: argparse.Namespace) -> Sweep:
    """The sweep the options name; ValueError for an unknown sweep or a bad option."""
    if args.sweep not in SWEEPS:
        raise ValueError(f"unknown sweep {args.sweep!r} (expected one of {', '.join(SWEEPS)})")
    seeds = parse_seeds(args.seeds) if args.seeds is not None else None
    budgets = parse_budgets(args.budget)
    if args.sweep == "table1":
        if args.count_seeds is not None:
            raise ValueError("--count-seeds is an option of the ablations sweep")
        return table1(budgets=budgets) if seeds is None else table1(seeds, budgets)
    count_seeds = parse_seeds(args.count_seeds, "--count-seeds") if args.count_seeds is not None else None
    if seeds is None:
        return ablations(count_seeds=count_seeds, budgets=budgets)
    return ablations(seeds, count_seeds, budgets)


def _demo_step(p: Plan, dry_run: bool) -> None:
    """Make the jobs' missing demo files (print the commands with `dry_run`), then check them;
    ValueError (the sweep does not start) for a failed generation or a repeated demonstration."""
    pairs = demo_files.demo_pairs([job.cell for job in p.jobs])
    paths = list(dict.fromkeys(path for pair in pairs for path in pair))
    if dry_run:
        for cmd in demo_files.generate_commands(paths):
            print("demos: silo demos " + " ".join(cmd[len(demo_files.DEMOS_COMMAND) :]))
        for path in demo_files.missing(paths):
            if demo_count_of(path) is not None and path != DEMO_COUNT_POOL:
                print(f"demos: {path} = the first {demo_count_of(path)} of {DEMO_COUNT_POOL}")
        if demo_files.missing(paths):
            return
    else:
        demo_files.make_missing(paths)
    found = demo_files.problems(pairs)
    if found:
        raise ValueError(f"demo files: {found[0]}" + (f" (and {len(found) - 1} more)" if len(found) > 1 else ""))
    if pairs:
        print(f"demo files: {len(pairs)} train/test pair(s) disjoint (no shared generator seed or frames digest)")


def cmd_experiments(args: argparse.Namespace) -> int:
    """Plan, estimate, demo files, runs (see the module docstring); returns the exit code."""
    sweep = build_sweep(args)
    if args.parallel < 1:
        raise ValueError(f"--parallel must be >= 1, got {args.parallel}")
    runs, results = Path(args.runs), Path(args.results)
    p = plan(sweep, runs, results, args.only)
    rates = Rates.measured(results)
    for line in estimate_lines(p, rates, args.parallel):
        print(line, flush=True)
    _demo_step(p, args.dry_run)
    if args.dry_run:
        for job in p.jobs:
            print("run: silo train " + " ".join(job.command()[len(TRAIN_COMMAND) :]))
        return 0
    outcome = run_jobs(p.jobs, rates, args.machine or describe_host(), args.parallel)
    print(
        f"{sweep.name}: {len(outcome.done)} recorded, {len(outcome.failed)} failed, {len(outcome.stopped)} stopped"
        + (f" (failed: {', '.join(outcome.failed)})" if outcome.failed else ""),
        flush=True,
    )
    return outcome.exit_code
