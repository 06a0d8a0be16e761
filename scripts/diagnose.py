"""Why does a policy fail? Classify the failing sub-goal of each held-out episode.

    python scripts/diagnose.py results/obstacle-push data/obstacle-push-test.h5 [--num 100] [--meta-window W]

For each episode whose final frame is not reached: where the failed sub-goal lies (before the
obstacle, beside/behind it, after it), how far the block was from it at the end (xy and z),
whether the block was tilted (|z - rest| > 5 mm), and the meta Q-values of the window at the
start. For the failures before the obstacle it also lists the picks, the frame's and the block's
xy (start and end, metres), the block's closest approach to the frame and how far it moved (cm),
and counts those lost at the episode's first pick. Writes the figures as JSON next to stdout.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from silo.demos.format import load_demos
from silo.envs import geometry as geo
from silo.evaluate_cli import run_eval


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--meta-window", type=int, default=None, help="pick from another window than the run's")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    res = run_eval(Path(a.checkpoint), a.demos, a.num, keep_paths=True, meta_window=a.meta_window)
    demos = [d.positions for d in load_demos(a.demos)[: a.num]]  # object xyz: push / pick only
    rows = []
    before: list[dict[str, object]] = []
    for i, (demo, ep) in enumerate(zip(demos, res["episodes"], strict=True)):
        if ep["reached"] and ep["reached"][-1] == len(demo) - 1:
            continue
        failed = [g for g in ep["chosen"] if g not in ep["reached"]]
        g = failed[0] if failed else ep["chosen"][-1]
        frame = demo[g]
        end = np.array(ep["block_path"][-1])
        x = frame[0]
        where = "before obstacle" if x < 0.12 else ("at obstacle" if x <= 0.20 else "after obstacle")
        if where == "before obstacle":
            path = np.array(ep["block_path"])[:, :2]
            before.append(
                {
                    "demo": i,
                    "frame": int(g),
                    "chosen": ep["chosen"],
                    "reached": ep["reached"],
                    "frame_xy_m": frame[:2].round(4).tolist(),
                    "block_start_xy_m": path[0].round(4).tolist(),
                    "block_end_xy_m": path[-1].round(4).tolist(),
                    "closest_cm": round(float(np.min(np.linalg.norm(path - frame[:2], axis=1))) * 100, 2),
                    "block_moved_cm": round(float(np.linalg.norm(path[-1] - path[0])) * 100, 2),
                }
            )
        rows.append(
            {
                "where": where,
                "xy_miss_m": float(np.linalg.norm(end[:2] - frame[:2])),
                "z_miss_m": float(abs(end[2] - frame[2])),
                "tilted": bool(abs(end[2] - geo.BLOCK_REST_Z) > 0.005),
                "frame_index": g,
                "frames": len(demo),
            }
        )
    summary: dict[str, object] = {
        "episodes": len(demos),
        "meta_window": res["meta_window"],
        "failures": len(rows),
        "success_rate": res["success_rate"],
        "coverage": res["coverage"],
        "failed_subgoal_location": {
            w: sum(r["where"] == w for r in rows) for w in ("before obstacle", "at obstacle", "after obstacle")
        },
        "tilted_at_failure": sum(r["tilted"] for r in rows),
        "xy_within_2cm_but_z_off": sum(r["xy_miss_m"] < 0.02 and r["z_miss_m"] > 0.005 for r in rows),
        "median_xy_miss_m": float(np.median([r["xy_miss_m"] for r in rows])) if rows else 0.0,
        "reach_rate_by_distance_m": res["reach_rate_by_distance_m"],
        "failed_at_first_pick": sum(1 for r in before if not r["reached"]),
        "before_obstacle_detail": before,
    }
    text = json.dumps(summary, indent=2)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
