"""What a run's low-level replay holds about the obstacle: how many of its episodes ever got the
block past it (the experience HER needs before the low-level can learn to reach frames behind it).

For each local run folder (its `checkpoint/replay.npz`; distributed runs keep their replay in
Redis instead), per quarter of the replay in insertion order: the fraction of episodes whose block
got wholly past the obstacle's far face (block centre beyond it by the block's half size, 2 cm)
and, of those, the fraction that also came back to within 2.5 cm of the obstacle's centre line
behind it (where the demonstrations' frames behind the obstacle lie); plus the quantiles of the
furthest x the block reached.

    python scripts/replay_probe.py TASK RUN_DIR [RUN_DIR ...] [--out FILE.json]

TASK is obstacle-push or obstacle-push-real (the two tasks with an obstacle).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def obstacle(task: str) -> tuple[np.ndarray, np.ndarray]:
    """(centre xyz, half sizes) of the task's obstacle, in world metres."""
    if task == "obstacle-push":
        from silo.envs import geometry as geo

        return geo.push_obstacle_center(), geo.OBSTACLE_HALF_SIZE.copy()
    if task == "obstacle-push-real":
        from silo.envs import real_twin as rt

        return rt.obstacle_center(), rt.OBSTACLE_HALF_SIZE.copy()
    raise ValueError(f"task {task!r} has no obstacle (obstacle-push or obstacle-push-real)")


def probe(replay: Path, centre: np.ndarray, half: np.ndarray, block_half_m: float = 0.02) -> dict[str, Any]:
    """Per-quarter fractions of the replay's episodes that got past the obstacle (see the module)."""
    z = np.load(replay)
    achieved, length = z["low.data.achieved"], z["low.data.length"].astype(int)
    n = int(z["low.counters"][0])
    if n > len(length):
        raise ValueError(f"{replay}: the replay wrapped around ({n} episodes into {len(length)}); order is lost")
    far = float(centre[0] + half[0]) + block_half_m
    past, back, max_x = [], [], []
    for i in range(n):
        xy = achieved[i, : length[i] + 1, :2]
        beyond = xy[:, 0] > far
        past.append(bool(beyond.any()))
        back.append(bool((beyond & (np.abs(xy[:, 1] - centre[1]) < 0.025)).any()))
        max_x.append(float(xy[:, 0].max()))
    p, b = np.array(past), np.array(back)
    quarters = np.array_split(np.arange(n), 4)
    return {
        "episodes": n,
        "past_obstacle": round(float(p.mean()), 4),
        "past_obstacle_by_quarter": [round(float(p[q].mean()), 4) for q in quarters],
        "past_and_back_on_the_line": round(float(b.mean()), 4),
        "past_and_back_by_quarter": [round(float(b[q].mean()), 4) for q in quarters],
        "max_x_quantiles_m": dict(
            zip(
                ("q50", "q90", "q99", "max"),
                (round(float(v), 3) for v in np.quantile(max_x, [0.5, 0.9, 0.99, 1])),
                strict=True,
            )
        ),
        "far_face_plus_block_half_x_m": round(far, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task")
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    centre, half = obstacle(args.task)
    result: dict[str, Any] = {"task": args.task, "obstacle_centre_m": centre.round(3).tolist()}
    for run in args.runs:
        replay = run / "checkpoint" / "replay.npz"
        if not replay.is_file():
            raise SystemExit(f"error: {replay} not found (a local run's checkpoint holds its replay)")
        result[str(run)] = probe(replay, centre, half)
        print(run, json.dumps(result[str(run)]), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
