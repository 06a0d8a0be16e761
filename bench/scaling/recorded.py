"""The recorded Obstacle push runs (results/runs/obstacle-push/*/metrics.csv) read for the model.

The time to 0.80 success on Obstacle push is the env steps at which the recorded runs first
reached it (`steps_to_success`, `success_target`), divided by the predicted env steps/s; the
recorded distributed runs' own rates are checked against the model on their hosts' cores
(`recorded_check`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import statistics
from pathlib import Path
from typing import Any

from bench.scaling.model import Parts, predict

TARGET_SUCCESS = 0.8
FALLBACK_SUCCESS = 0.7


def first_reached(metrics: Path, threshold: float) -> int | None:
    """Env steps of the first evaluation row with success_rate >= threshold (None if never)."""
    with metrics.open() as f:
        for row in csv.DictReader(f):
            v = row.get("success_rate") or ""
            if v and float(v) >= threshold:
                return int(row["env_steps"])
    return None


def steps_to_success(runs: Path) -> dict[str, Any]:
    """Per (meta, meta_window, seed): the fewest env steps at which a run first reached 0.80 and 0.70.

    A warm-started run (`info.json` `warm_started_from`) counts the env steps of the run it started
    from too (its weights were trained for them; its replay and schedule start over)."""

    def offset(folder: Path) -> int:
        info = json.loads((folder / "info.json").read_text()) if (folder / "info.json").is_file() else {}
        src = info.get("warm_started_from")
        if not src:
            return 0
        return int(json.loads((folder.parent / src / "config.json").read_text())["steps"]) + offset(folder.parent / src)

    lineages: dict[str, dict[str, Any]] = {}
    for metrics in sorted(runs.glob("*/metrics.csv")):
        folder = metrics.parent
        cfg = json.loads((folder / "config.json").read_text())
        if cfg.get("meta") != "learned":
            continue
        key = f"learned w={cfg.get('meta_window')} seed {cfg.get('seed')}"
        off = offset(folder)
        e = lineages.setdefault(key, {"runs": [], "meta_window": cfg.get("meta_window")})
        e["runs"].append(folder.name)
        for thr, name in ((TARGET_SUCCESS, "steps_to_0.80"), (FALLBACK_SUCCESS, "steps_to_0.70")):
            got = first_reached(metrics, thr)
            if got is not None and (e.get(name) is None or got + off < e[name]):
                e[name] = got + off
    return lineages


def success_target(lineages: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The env steps the prediction uses: the median over lineages that reached 0.80, else over 0.70."""
    for name, thr in (("steps_to_0.80", TARGET_SUCCESS), ("steps_to_0.70", FALLBACK_SUCCESS)):
        got = [e[name] for e in lineages.values() if e.get(name) is not None]
        if got:
            return {
                "success": thr,
                "env_steps": int(statistics.median(got)),
                "from": sorted(k for k, e in lineages.items() if e.get(name) is not None),
                "not_reached": sorted(k for k, e in lineages.items() if e.get(name) is None),
            }
    raise ValueError("no recorded run reached 0.70")


def recorded_check(parts: Parts, runs: Path, updates_per_episode: int) -> list[dict[str, Any]]:
    """The recorded distributed w=7 runs that were not resumed (one learner process's whole run:
    env steps / wall_s of its last evaluation row) against the model on their hosts' cores, at each
    run's own gradient steps per env step."""
    out = []
    for metrics in sorted(runs.glob("learned-w7-*-dist*/metrics.csv")):
        info = json.loads((metrics.parent / "info.json").read_text())
        actors = re.search(r"-dist(\d+)", metrics.parent.name)
        cores = re.match(r"(\d+)-core", str(info.get("machine", "")))
        if info.get("resumed_from") or actors is None or cores is None:
            continue
        with metrics.open() as f:  # the "final" row comes from the process of the final evaluation
            rows = [r for r in csv.DictReader(f) if r.get("source") != "final"]
        if not rows:
            continue
        last = rows[-1]
        steps, wall, updates = int(last["env_steps"]), float(last["wall_s"]), int(last["updates"])
        ratio = updates / steps
        p = predict(
            dataclasses.replace(parts, updates_per_step=ratio, steps_per_episode=updates_per_episode / ratio),
            int(actors.group(1)),
            float(cores.group(1)),
        )
        out.append(
            {
                "run": metrics.parent.name,
                "machine": info["machine"],
                "actors": int(actors.group(1)),
                "env_steps": steps,
                "env_steps_per_s": steps / wall,
                "updates_per_env_step": ratio,
                "predicted_env_steps_per_s": p["env_steps_per_s"],
                "predicted_bottleneck": p["bottleneck"],
                "measured_over_predicted": steps / wall / p["env_steps_per_s"],
            }
        )
    return out


def recorded_ratio(runs: Path) -> float | None:
    """Gradient steps per env step at the end of the longest recorded distributed w=7 run."""
    best: tuple[int, float] | None = None
    for metrics in runs.glob("learned-w7-*/metrics.csv"):
        with metrics.open() as f:
            rows = list(csv.DictReader(f))
        if rows:
            last = rows[-1]
            steps, upd = int(last["env_steps"]), int(last["updates"])
            if best is None or steps > best[0]:
                best = (steps, upd / steps)
    return round(best[1], 4) if best else None
