"""What a policy release says about where it came from: `info.json` of `scripts/release.py`.

`release_info` reads only files of the run (its `checkpoint/`, `final_eval.json`, `run.json`,
`resume.jsonl`) and, for a warm start (`TrainConfig.init_weights`), of the run its weights came
from; it builds no networks, so it is cheap to test. Paths it writes are relative to `base`
(the repository root, where the commands are run) when they lie under it.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

from silo.checkpoint import WEIGHTS, read_config, read_state
from silo.config import TrainConfig
from silo.tasks import task_spec
from silo.time_budget import UNBOUNDED_STEPS, format_duration


def relative_to(path: str | Path, base: Path) -> str:
    """`path` relative to `base` when it lies under `base` (absolute or not), else as given."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(base.resolve()))
    except ValueError:
        return str(path)


def distributed_flags(run: Path) -> str:
    """' --distributed --actors N' for a distributed run (its run.json lists the actors), else ''."""
    run_json = run / "run.json"
    if not run_json.is_file():
        return ""
    return f" --distributed --actors {len(json.loads(run_json.read_text())['actors'])}"


def other_flags(cfg: TrainConfig, base: Path) -> str:
    """The `silo train` flags of every other config field that differs from the default (the demo
    files excepted: `silo train` defaults them to the task's `data/` files); `init_weights`
    relative to `base`."""
    default = TrainConfig(task=cfg.task)
    skip = {"task", "meta", "seed", "steps", "train_demos", "eval_demos"}
    flags = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.name in skip or value == getattr(default, f.name):
            continue
        if f.name == "init_weights":
            value = relative_to(value, base)
        if f.name == "time_budget_s":
            flags.append(f" --time-budget {format_duration(value)}")
            continue
        flags.append(f" --{f.name.replace('_', '-')} {value}")
    return "".join(flags)


def steps_flag(cfg: TrainConfig) -> str:
    """' --steps N', or '' for a run that only a time budget ends (`UNBOUNDED_STEPS`)."""
    if cfg.time_budget_s > 0 and cfg.steps >= UNBOUNDED_STEPS:
        return ""
    return f" --steps {cfg.steps}"


def recreate_command(cfg: TrainConfig, run: Path, base: Path, out: str | None = None) -> str:
    """The `silo train` command that runs `run` through in one go, into `out` (default: `run`)."""
    return (
        f"silo train{distributed_flags(run)} --task {cfg.task} --meta {cfg.meta} --seed {cfg.seed}"
        f"{steps_flag(cfg)}{other_flags(cfg, base)} --out {out or relative_to(run, base)}"
    )


def last_env_steps(run: Path) -> int:
    """The env steps a run (a run folder or a recorded copy of one) had when it stopped: its
    checkpoint's counter when it has one, else the last row of its metrics.csv. Raises
    CheckpointError for a bad state.json, FileNotFoundError when it has neither, ValueError when
    metrics.csv has no rows."""
    if (run / "checkpoint" / "state.json").is_file():
        return int(read_state(run / "checkpoint")["env_steps"])
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{run / 'metrics.csv'}: no rows")
    return int(float(rows[-1]["env_steps"]))


def weights_source(init_weights: str) -> tuple[Path, Path]:
    """(weights file, the run folder that holds it) for a `TrainConfig.init_weights` value: a
    `.safetensors` file or a folder with `weights.safetensors` (a recorded run, or a run's
    `checkpoint/`, whose run folder is its parent). Paths only: neither need exist."""
    path = Path(init_weights)
    file = path if path.suffix == ".safetensors" else path / WEIGHTS
    folder = file.parent
    return file, folder.parent if folder.name == "checkpoint" else folder


def warm_start_info(cfg: TrainConfig, env_steps: int, base: Path) -> dict[str, Any] | None:
    """For a warm-started run (`cfg.init_weights`), where its weights came from: the file, the
    env steps its source run had (None when the source's records are gone), the total, and the
    source's own recreate command when its config.json is there. None for a run from scratch."""
    if not cfg.init_weights:
        return None
    file, source = weights_source(cfg.init_weights)
    info: dict[str, Any] = {"weights": relative_to(file, base), "source_run": relative_to(source, base)}
    try:
        its_steps: int | None = last_env_steps(source)
    except (FileNotFoundError, ValueError):
        its_steps = None
    info["its_env_steps"] = its_steps
    info["total_env_steps"] = None if its_steps is None else its_steps + env_steps
    if (source / "checkpoint" / "config.json").is_file():  # a run folder
        info["its_recreate"] = recreate_command(read_config(source / "checkpoint"), source, base)
    elif (source / "config.json").is_file():  # a recorded copy: re-create it into a fresh run folder
        src_cfg = read_config(source)
        info["its_recreate"] = recreate_command(src_cfg, source, base, out=f"runs/{src_cfg.task}/{source.name}")
    info["note"] = "a new run from those weights: optimisers, replay, counters and epsilon started afresh"
    return info


def release_info(run: Path, dest: Path, base: Path) -> dict[str, Any]:
    """`info.json` for releasing `run` (a run folder with `checkpoint/` and `final_eval.json`) to
    `dest`: source, env steps, the held-out figures, the commands that re-create and evaluate it,
    where it was resumed, and for a warm start `warm_started_from`. Raises CheckpointError for a
    missing or bad checkpoint config, FileNotFoundError for a missing final_eval.json."""
    cfg = read_config(run / "checkpoint")
    final = json.loads((run / "final_eval.json").read_text())
    env_steps = last_env_steps(run)
    test_demos = f"data/{task_spec(cfg.task).demo_task}-test.h5"
    info: dict[str, Any] = {
        "source_run": relative_to(run, base),
        "env_steps": env_steps,
        "held_out": {k: final[k] for k in ("num_demos", "success_rate", "coverage", "subgoal_reach_rate")},
        "recreate": recreate_command(cfg, run, base),
        "evaluate": f"silo eval --checkpoint {relative_to(dest, base)} --demos {test_demos} --json",
    }
    resumes = run / "resume.jsonl"
    if resumes.is_file():  # say where the run was resumed: `recreate` runs it through in one go
        info["resumed_at_env_steps"] = [json.loads(x)["env_steps"] for x in resumes.read_text().splitlines() if x]
    warm = warm_start_info(cfg, env_steps, base)
    if warm is not None:
        info["warm_started_from"] = warm
    return info
