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

demos = load_demos("data/pick-and-place-test.h5")
r = run_eval(Path("results/pick-and-place"), "data/pick-and-place-test.h5", 100, keep_paths=True)
out = {}
for side in ("+y", "-y"):
    idx = [i for i, d in enumerate(demos) if (d.meta["milestone_xyz"][1] > 0) == (side == "+y")]
    ok = [bool(r["episodes"][i]["reached"]) and r["episodes"][i]["reached"][-1] == len(demos[i]) - 1 for i in idx]
    out[side] = {"n": len(idx), "success": float(np.mean(ok))}
print(json.dumps(out))
Path("results/pick-and-place/by_side.json").write_text(json.dumps(out, indent=2))
