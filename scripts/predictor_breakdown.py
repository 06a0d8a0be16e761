"""Where a position predictor errs: held-out error (mm) by the object's height above the table.

    python scripts/predictor_breakdown.py --data SHARD [SHARD ...] --predictor DIR [--all-frames] [--out FILE.json]

`--data` must be the frames files DIR was trained on, in the same order, so that
`split_episodes` with DIR's `seed` and `holdout` gives back its held-out rollouts. Each held-out
frame is binned by the true object centre's height above its resting height
(`silo.envs.geometry.BLOCK_REST_Z`; cm bins below); per bin it prints and writes the number of
frames and the mean / median / p90 xyz error, and the mean error of z alone, in mm. For
Pick-and-place this separates the frames with the block on the table from those with it lifted
in the gripper. `--all-frames` scores every frame of `--data` instead: for frames DIR never
trained on (a new collection).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from silo.embeddings.dataset import load_many
from silo.embeddings.position_predictor import error_stats_mm, load_predictor, split_episodes
from silo.envs import geometry as geo

HEIGHT_BINS_CM = ((-10.0, 0.5), (0.5, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, 100.0))
"""Height of the object centre above its resting height, cm."""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="frames files DIR was trained on, in order")
    ap.add_argument("--predictor", required=True, help="predictor folder (its held-out split is used)")
    ap.add_argument("--all-frames", action="store_true", help="score all frames of --data (new frames)")
    ap.add_argument("--out", default="", help="JSON file to write (optional)")
    args = ap.parse_args()
    pred = load_predictor(args.predictor)
    seed = int(pred.metrics.get("seed", 0))
    holdout = float(pred.metrics.get("holdout", 0.2))
    frames = load_many(args.data)
    if frames.task != pred.task:
        raise SystemExit(f"{args.predictor} is a {pred.task!r} predictor; the frames are {frames.task!r}")
    held = np.arange(len(frames)) if args.all_frames else split_episodes(frames.episodes, holdout, seed)[1]
    true = frames.positions[held].astype(np.float64)
    guess = pred.predict(frames.images[held]).astype(np.float64)
    height_cm = (true[:, 2] - geo.BLOCK_REST_Z) * 100.0
    report: dict[str, object] = {
        "predictor": args.predictor,
        "data": args.data,
        "frames_scored": "all" if args.all_frames else "held-out split",
        "heldout_frames": int(len(held)),
        "all": error_stats_mm(guess, true),
    }
    bins = {}
    for lo, hi in HEIGHT_BINS_CM:
        sel = (height_cm >= lo) & (height_cm < hi)
        if not sel.any():
            continue
        stats = error_stats_mm(guess[sel], true[sel])
        stats["frames"] = int(sel.sum())
        stats["z_mean_mm"] = float(np.mean(np.abs(guess[sel, 2] - true[sel, 2])) * 1000.0)
        key = f"{max(lo, 0.0):g}-{hi:g} cm" if lo >= 0 else f"<{hi:g} cm"
        bins[key] = stats
        print(
            f"height {key:>10}: {stats['frames']:6d} frames, mean {stats['mean_mm']:.1f} mm, "
            f"median {stats['median_mm']:.1f}, p90 {stats['p90_mm']:.1f}, |z| {stats['z_mean_mm']:.1f}"
        )
    report["by_height"] = bins
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
