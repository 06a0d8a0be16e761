"""The training config on a command line: one definition for every entry point.

`silo train` (local and `--distributed`), `python -m services.train` and `python -m services.learner`
all take the `TrainConfig` fields as flags (`--lr`, `--meta-window`, ...; the field docstrings are
the help) and apply the same resume rule: a resumed run keeps its checkpoint's config except
`RESUME_FIELDS`, which its command line may change. The final evaluation is printed the same way
by all of them (`print_result`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from silo.config import RESUME_FIELDS, TrainConfig, field_help, for_resume, given_fields
from silo.tasks import task_spec
from silo.time_budget import UNBOUNDED_STEPS, parse_duration

DURATION_FLAGS = {"time_budget_s": "--time-budget"}
"""Fields in seconds whose flag takes a duration (`2h`, `20m`, `90s`, `1200`) under a shorter name."""

RESULT_KEYS = ("success_rate", "coverage", "subgoal_reach_rate", "num_demos")
"""What an entry point prints (one JSON line) of the final evaluation."""


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """One `--field-name` flag per `TrainConfig` field; a flag left out parses as None, so
    `given_fields` tells the flags set from the defaults."""
    helps = field_help()
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        default = getattr(defaults, f.name)
        flag = "--" + f.name.replace("_", "-")
        help_text = f"{helps.get(f.name, '')} (default: {default})"
        if f.name in DURATION_FLAGS:
            parser.add_argument(DURATION_FLAGS[f.name], flag, dest=f.name, type=_duration, default=None, help=help_text)
            continue
        parser.add_argument(flag, type=type(default), default=None, help=help_text)


def _duration(text: str) -> float:
    try:
        return parse_duration(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """A new run's config: the flags set, the defaults for the rest, and the task's demo files
    (`data/<task>-train.h5`, `data/<task>-test.h5`; `TaskSpec.demo_task`'s) unless given; `--time-budget` without
    `--steps` leaves the steps unbounded (`UNBOUNDED_STEPS`). ValueError for a bad value."""
    values = given_fields(args)
    demos = task_spec(values.get("task", TrainConfig.task)).demo_task
    values.setdefault("train_demos", f"data/{demos}-train.h5")
    values.setdefault("eval_demos", f"data/{demos}-test.h5")
    if values.get("time_budget_s") and "steps" not in values:
        values["steps"] = UNBOUNDED_STEPS
    return TrainConfig(**values)


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The config of `--out`'s run: with `--resume` its checkpoint's (`CheckpointError` names a
    missing or bad one) with the flags of `RESUME_FIELDS` on top, else `config_from_args`."""
    if args.resume:
        from silo.checkpoint import read_config

        return for_resume(read_config(Path(args.out) / "checkpoint"), given_fields(args))
    return config_from_args(args)


def resume_fields(cfg: TrainConfig) -> dict[str, Any]:
    """The `RESUME_FIELDS` of `cfg` (what a resumed run takes from its current config)."""
    return {k: getattr(cfg, k) for k in RESUME_FIELDS}


def run_folder_config(out: Path, given: Mapping[str, Any]) -> TrainConfig | None:
    """The config a process started on the run folder `out` runs with; None when `out` holds none.

    `<out>/config.json` is the run's current config (written by whoever started it; on a resume it
    carries that resume's `RESUME_FIELDS`). With a checkpoint, the checkpoint's config with the
    resume fields of `config.json` and then of `given` on top (`for_resume`); without one,
    `config.json` with `given` on top.
    """
    from silo.checkpoint import read_config

    current = out / "config.json"
    ckpt = out / "checkpoint"
    if (ckpt / "config.json").is_file():
        on_top = dict(resume_fields(_read(current))) if current.is_file() else {}
        return for_resume(read_config(ckpt), {**on_top, **given})
    if current.is_file():
        return dataclasses.replace(_read(current), **given)
    return None


def _read(path: Path) -> TrainConfig:
    try:
        return TrainConfig.from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, TypeError) as exc:
        raise ValueError(f"{path}: bad config: {exc}") from exc


def print_result(result: Mapping[str, Any]) -> None:
    """Print the final evaluation's `RESULT_KEYS` as one JSON line (what the commands end with)."""
    print(json.dumps({k: result[k] for k in RESULT_KEYS}))
