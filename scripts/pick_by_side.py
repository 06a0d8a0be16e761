"""Pick-and-place held-out success split by the side (+y / -y) of the demos' lateral milestone.

    python scripts/pick_by_side.py  # evaluates results/pick-and-place on data/pick-and-place-test.h5

Writes results/pick-and-place/by_side.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from silo.demos.format import load_demos
from silo.evaluate_cli import run_eval

DEMOS = "data/pick-and-place-test.h5"
RELEASE = Path("results/pick-and-place")


def main() -> None:
    result = run_eval(RELEASE, DEMOS, None, keep_paths=True)
    sides = ["+y" if d.meta["milestone_xyz"][1] > 0 else "-y" for d in load_demos(DEMOS)]
    out = {}
    for side in ("+y", "-y"):
        ok = [ep["success"] for ep, s in zip(result["episodes"], sides, strict=True) if s == side]
        out[side] = {"n": len(ok), "success": float(np.mean(ok))}
    print(json.dumps(out))
    (RELEASE / "by_side.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
