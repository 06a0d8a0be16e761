"""Held-out error (mm) of several position predictors on the same frames, none trained on by any.

    python scripts/predictor_compare.py --data SHARD [SHARD ...] --holdout-of MODEL_DIR \
        --only SHARD_K --predictors DIR_A DIR_B ... [--out FILE.json]

`--data` must be the frames files `MODEL_DIR` was trained on, in the same order, so that
`split_episodes` with that model's `seed` and a 0.2 holdout gives back its held-out rollouts.
`--only` keeps the held-out frames of one of those files (e.g. a shard collected with a seed
that no other predictor saw), so that every predictor is scored on frames it never trained on.
Prints and writes mean / median / p90 error in mm per predictor and the size of the set.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from silo.embeddings.dataset import load_many
from silo.embeddings.position_predictor import error_stats_mm, load_predictor, split_episodes


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="frames files MODEL_DIR was trained on, in order")
    ap.add_argument("--holdout-of", required=True, help="predictor folder whose held-out split is used")
    ap.add_argument("--only", required=True, help="one of --data: keep only its held-out frames")
    ap.add_argument("--predictors", nargs="+", required=True, help="predictor folders to score")
    ap.add_argument("--out", default="", help="JSON file to write (optional)")
    args = ap.parse_args()
    if args.only not in args.data:
        ap.error(f"--only {args.only} is not one of --data")
    ref = load_predictor(args.holdout_of)
    seed = int(ref.metrics.get("seed", 0))
    frames = load_many(args.data)
    _, held = split_episodes(frames.episodes, 0.2, seed)
    k = args.data.index(args.only)
    sizes = []  # frames per file, from the small `positions` array only (load_many read them all)
    for path in args.data:
        with np.load(path) as z:
            sizes.append(int(z["positions"].shape[0]))
    lo, hi = int(np.sum(sizes[:k])), int(np.sum(sizes[: k + 1]))
    held = held[(held >= lo) & (held < hi)]
    if len(held) == 0:
        raise SystemExit(f"no held-out frames of {args.only} in {args.holdout_of}'s split")
    true = frames.positions[held].astype(np.float64)
    report: dict[str, object] = {"frames": int(len(held)), "from": args.only, "split_of": args.holdout_of}
    mean_err = error_stats_mm(np.broadcast_to(true.mean(0), true.shape), true)
    report["predict_the_mean"] = mean_err
    scores = {}
    for d in args.predictors:
        stats = error_stats_mm(load_predictor(d).predict(frames.images[held]), true)
        scores[d] = stats
        print(f"{d}: mean {stats['mean_mm']:.1f} mm, median {stats['median_mm']:.1f}, p90 {stats['p90_mm']:.1f}")
    report["predictors"] = scores
    print(f"{len(held)} held-out frames of {args.only}; predicting their mean: {mean_err['mean_mm']:.1f} mm")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
