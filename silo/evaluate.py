"""Held-out evaluation (paper Table 1): success rate and coverage with greedy policies.

success = the block reached the demonstration's final frame; coverage = the fraction of the
demonstration's frames reached. Both are averaged over demonstrations. When the sub-goal checks
use a learned embedding (the position predictor), the same figures counted only where the true
block position agreed are added under `true_position_check`. Each demonstration i
is run from env seed `EVAL_SEED_BASE + i`, so every evaluation of every checkpoint sees the same
start states.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.rollout import LowPolicy, RolloutResult, rollout

EVAL_SEED_BASE = 1_000_000
DISTANCE_BINS_M = (0.0, 0.02, 0.04, 0.06, 0.08, 0.12, 1.0)


def evaluate(
    env: Any,
    demos: Sequence[FloatArray],
    meta: Any,
    low: LowPolicy,
    *,
    window_size: int,
    threshold_m: float,
    seed: int = 0,
    keep_paths: bool = False,
) -> dict[str, Any]:
    """Greedy rollouts over `demos` (each (T, 3) positions); returns the figures as a dict."""
    rng = np.random.default_rng(seed)
    results: list[RolloutResult] = []
    for i, demo in enumerate(demos):
        results.append(
            rollout(
                env,
                demo,
                meta,
                low,
                window_size=window_size,
                threshold_m=threshold_m,
                greedy=True,
                rng=rng,
                seed=EVAL_SEED_BASE + i,
            )
        )
    return summarize(results, keep_paths=keep_paths)


def summarize(results: Sequence[RolloutResult], keep_paths: bool = False) -> dict[str, Any]:
    """Success, coverage, and the low-level reach rate by the sub-goal's distance when picked."""
    dist = np.concatenate([np.asarray(r.goal_distance_m) for r in results])
    hit = np.concatenate([np.isin(r.chosen, r.reached) for r in results])
    bins: dict[str, Any] = {}
    for lo, hi in zip(DISTANCE_BINS_M, DISTANCE_BINS_M[1:], strict=False):
        sel = (dist >= lo) & (dist < hi)
        if sel.any():
            bins[f"{lo:.2f}-{hi:.2f}"] = {"n": int(sel.sum()), "reach_rate": float(hit[sel].mean())}
    out: dict[str, Any] = {
        "num_demos": len(results),
        "success_rate": float(np.mean([r.success for r in results])),
        "coverage": float(np.mean([r.coverage for r in results])),
        "subgoals_reached": float(np.mean([r.subgoals_reached for r in results])),
        "subgoal_reach_rate": float(hit.mean()) if hit.size else 0.0,
        "mean_skip": float(np.mean([np.mean(np.diff([-1, *r.chosen])) for r in results])),
        "reach_rate_by_distance_m": bins,
    }
    if any(r.embedding_checked for r in results):
        out["true_position_check"] = true_position_check(results)
    if keep_paths:
        out["episodes"] = [
            {"chosen": r.chosen, "reached": r.reached, "success": r.success, "block_path": r.low.achieved.tolist()}
            for r in results
        ]
    return out


def true_position_check(results: Sequence[RolloutResult]) -> dict[str, Any]:
    """How far the true block position agrees with a learned embedding's "reached".

    `success_rate` / `coverage`: as in `summarize`, counting a reached frame only if the true
    position was also within the threshold when the embedding said reached; `reached_confirmed`:
    the share of reached sub-goals so confirmed; `true_distance_m_mean` / `_p90`: the true
    position's distance (metres) to the sub-goal at those moments.
    """
    true = np.concatenate([np.asarray(r.true_distance_m, dtype=np.float64) for r in results])
    confirmed = np.concatenate([np.asarray(r.reached_confirmed, dtype=bool) for r in results])
    return {
        "success_rate": float(np.mean([r.confirmed_success for r in results])),
        "coverage": float(np.mean([r.confirmed_coverage for r in results])),
        "reached_confirmed": float(confirmed.mean()) if confirmed.size else 0.0,
        "true_distance_m_mean": float(true.mean()) if true.size else 0.0,
        "true_distance_m_p90": float(np.percentile(true, 90)) if true.size else 0.0,
    }
