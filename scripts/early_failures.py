"""Failures before the obstacle: which sub-goal failed, and where the block and the frame were.

    python scripts/early_failures.py CHECKPOINT data/obstacle-push-test.h5 [--num 100] [--out FILE]

For each failed held-out Obstacle push episode whose failed sub-goal lies before the obstacle
(frame x < 0.12 m), prints and writes as JSON: the frame index, the picks and reached frames, the
frame's and the block's xy (start and end, metres) and the block's closest approach to the frame
(cm). Separates misses of the demonstration's first frames (the demonstrator's block start is
drawn apart from the learner's, both in the 2 cm disc) from the rest.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from silo.demos.format import load_demos
from silo.evaluate_cli import run_eval

BEFORE_X_M = 0.12
"""Sub-goals with x below this lie before the obstacle's near face (x = 0.14 m) less a block half."""


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    res = run_eval(Path(a.checkpoint), a.demos, a.num, keep_paths=True)
    demos = [d.positions for d in load_demos(a.demos)[: a.num]]
    rows = []
    for i, (demo, ep) in enumerate(zip(demos, res["episodes"], strict=True)):
        if ep["reached"] and ep["reached"][-1] == len(demo) - 1:
            continue
        failed = [g for g in ep["chosen"] if g not in ep["reached"]]
        g = failed[0] if failed else ep["chosen"][-1]
        if demo[g][0] >= BEFORE_X_M:
            continue
        path = np.array(ep["block_path"])[:, :2]
        rows.append(
            {
                "demo": i,
                "frame": int(g),
                "chosen": ep["chosen"],
                "reached": ep["reached"],
                "frame_xy_m": demo[g][:2].round(4).tolist(),
                "block_start_xy_m": path[0].round(4).tolist(),
                "block_end_xy_m": path[-1].round(4).tolist(),
                "closest_cm": round(float(np.min(np.linalg.norm(path - demo[g][:2], axis=1))) * 100, 2),
                "block_moved_cm": round(float(np.linalg.norm(path[-1] - path[0])) * 100, 2),
            }
        )
    summary = {
        "checkpoint": a.checkpoint,
        "episodes": len(res["episodes"]),
        "failures_before_obstacle": len(rows),
        "at_first_pick": sum(1 for r in rows if not r["reached"]),
        "rows": rows,
    }
    text = json.dumps(summary, indent=2)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
