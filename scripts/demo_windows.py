"""Can a meta window of w step over every out-of-reach stretch of the Pick-and-place demos?

    python scripts/demo_windows.py DEMOS [--time-budget JSON] [--window 5] [--out FILE]

For each demonstration: the longest run of consecutive frames with |y| beyond the Sawyer's reach
plus a margin (0.01 m: feasible only with the block pressed to the box's edge; 0.02 m: beyond the
sub-goal threshold of any reachable block centre, ~0.104 m). A run of >= w frames leaves a window
with no feasible frame, so no policy can finish that demonstration. With `--time-budget` (the
JSON of `scripts/time_budget.py`, whose misses name their demo) the failed demos are cross-tabulated.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from silo.demos.format import load_demos
from silo.demos.pick_script import OUT_OF_REACH_MARGIN_M, longest_out_of_reach_run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("demos")
    p.add_argument("--time-budget", default=None)
    p.add_argument("--window", type=int, default=5)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    demos = load_demos(a.demos)
    failed: set[int] | None = None
    if a.time_budget:
        failed = {int(m["demo"]) for m in json.loads(Path(a.time_budget).read_text())["missed_detail"]}
    out: dict[str, object] = {"demos": a.demos, "num_demos": len(demos), "window": a.window}
    for margin in (OUT_OF_REACH_MARGIN_M, 0.02):
        runs = [longest_out_of_reach_run(d.positions, margin_m=margin) for d in demos]
        blocked = {i for i, r in enumerate(runs) if r >= a.window}
        row: dict[str, object] = {
            "longest_out_of_reach_run_histogram": np.bincount(runs).tolist(),
            "demos_with_no_feasible_frame_in_some_window": len(blocked),
        }
        if failed is not None:
            row.update(
                failed=len(failed),
                failed_and_blocked=len(failed & blocked),
                succeeded_and_blocked=len(blocked - failed),
            )
        out[f"margin_{margin:.2f}_m"] = row
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
