"""Record a finished run: copy its small summary into `results/runs/<task>/<name>/` with an info.json.

The summary is config.json, metrics.csv, final_eval.json and the final weights (`checkpoint/
weights.safetensors`, or the run's own `weights.safetensors`: the flat peer's), ~1 MB, so it can
be committed while the run folder (replays, optimiser state) stays out of git. info.json says
where and how the run ran (docs/runs.md is generated from these): run, machine, recorded (date),
env_steps, run_folder, resumed_from, stopped, wall_s, time, notes and the command that re-creates
it. `scripts/record_run.py` and `silo experiments` (`silo.experiments.sweep`) both record through
`record_run`.
"""

from __future__ import annotations

import csv
import json
import os
import platform
import shutil
from datetime import date
from pathlib import Path
from typing import Any

SUMMARY_FILES = ("config.json", "metrics.csv", "final_eval.json")
WEIGHTS = "weights.safetensors"


class RecordError(ValueError):
    """A run that cannot be recorded (not finished, or its summary folder exists)."""


def metrics_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a metrics.csv (empty when the file is missing)."""
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def final_env_steps(run: Path) -> int:
    """The env steps a finished run trained for: metrics.csv's last row (written by the final
    evaluation), else the checkpoint's counter, else final_eval.json's."""
    rows = metrics_rows(run / "metrics.csv")
    if rows and rows[-1].get("env_steps"):
        return int(float(rows[-1]["env_steps"]))
    state = run / "checkpoint" / "state.json"
    if state.is_file():
        return int(json.loads(state.read_text())["env_steps"])
    return int(json.loads((run / "final_eval.json").read_text()).get("env_steps") or 0)


def describe_host() -> str:
    """This machine in words: CPU count (as `nproc` counts) and model (/proc/cpuinfo)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cores}-core {model}"


def record_run(
    run: Path,
    dest: Path,
    machine: str,
    recreate: str,
    notes: list[str] | None = None,
    time: str | None = None,
    resumed_from: str | None = None,
) -> dict[str, Any]:
    """Copy `run`'s summary to `dest` (created) and write `dest/info.json`; returns the info.

    `time` is the run's wall-clock and speed in words. Raises `RecordError` for a run without
    final_eval.json (not finished) or an existing `dest`; nothing is written then.
    """
    final_path = run / "final_eval.json"
    if not final_path.is_file():
        raise RecordError(f"{run} has no final_eval.json (not finished)")
    if dest.exists():
        raise RecordError(f"{dest} exists")
    dest.mkdir(parents=True)
    for name in SUMMARY_FILES:
        shutil.copy2(run / name, dest / name)
    for weights in (run / "checkpoint" / WEIGHTS, run / WEIGHTS):
        if weights.is_file():
            shutil.copy2(weights, dest / WEIGHTS)
            break
    final = json.loads(final_path.read_text())
    info: dict[str, Any] = {
        "run": f"{dest.parent.name}/{dest.name}",
        "machine": machine,
        "recorded": date.today().isoformat(),
        "env_steps": final_env_steps(run),
        "run_folder": str(run),
        "resumed_from": resumed_from,
        "stopped": final.get("stopped_by", "steps"),
        "wall_s": final.get("wall_s"),
    }
    if time is not None:
        info["time"] = time
    info["notes"] = list(notes or [])
    info["recreate"] = recreate
    (dest / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    return info
