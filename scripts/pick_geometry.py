"""Which short picks does the low-level miss? Reach rate by where the gripper stands at the pick.

    python scripts/pick_geometry.py CHECKPOINT DEMOS [--num 100] [--meta-window W] [--out FILE]

For Obstacle push (observation: block pose 0:7, gripper xyz 7:10). A pusher reaches a sub-goal
easily when it already stands behind the block as seen from the sub-goal, and must first walk
round the block when it does not. For every pick of every held-out episode (greedy policies, the
evaluation's seeds) this records, at the step the pick is made: the block-to-sub-goal distance
(m), the cosine between the push direction (sub-goal - block, xy) and the gripper-to-block
direction (block - gripper, xy) -- +1: the gripper is right behind the block, 0: beside it, -1:
in front of it, between the block and the sub-goal -- the gripper-to-block xy distance (m), and
where the sub-goal lies (before / at / after the obstacle, by its x as in `diagnose.py`). Prints
and writes reach rates by cosine bin, overall and for the 2-6 cm picks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from time_budget import _Clocked, _Counting  # scripts/ is on sys.path when a script runs

from silo.agent import SiloAgent
from silo.checkpoint import load_weights
from silo.demos.format import load_demos
from silo.embeddings import wrap_env
from silo.envs import make_task
from silo.evaluate import EVAL_SEED_BASE
from silo.evaluate_cli import checkpoint_config
from silo.rollout import rollout
from silo.subgoals import demo_subgoals

COS_BINS = ((-1.01, -0.5), (-0.5, 0.0), (0.0, 0.5), (0.5, 0.9), (0.9, 1.01))
"""Cosine bins: gripper in front of the block ... right behind it."""


def _where(x: float) -> str:
    return "before obstacle" if x < 0.12 else ("at obstacle" if x <= 0.20 else "after obstacle")


def _rates(picks: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for lo, hi in COS_BINS:
        sel = [q for q in picks if lo <= q["cos"] < hi]
        out[f"{max(lo, -1.0):+.1f}..{min(hi, 1.0):+.1f}"] = {
            "n": len(sel),
            "reach_rate": float(np.mean([q["reached"] for q in sel])) if sel else None,
            "median_gripper_block_m": float(np.median([q["gripper_block_m"] for q in sel])) if sel else None,
        }
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--meta-window", type=int, default=None, help="pick from another window than the run's")
    p.add_argument("--out", default=None)
    a = p.parse_args()
    path, cfg = checkpoint_config(Path(a.checkpoint), a.meta_window)
    if cfg.task != "obstacle-push":
        raise SystemExit(f"pick_geometry: {a.checkpoint} is a {cfg.task!r} policy; this reads Obstacle push only")
    torch.set_num_threads(1)
    demos = load_demos(a.demos)[: a.num]
    env = _Counting(wrap_env(make_task(cfg.task), cfg))
    agent = SiloAgent.for_env(cfg, env.env)
    load_weights(agent, path)
    rng = np.random.default_rng(cfg.seed)
    picks: list[dict[str, Any]] = []
    for i, d in enumerate(demos):
        clock = _Clocked(agent.meta, env)
        sub = demo_subgoals(cfg.task, d.frames)
        r = rollout(
            env,
            sub,
            clock,
            agent.low,
            window_size=cfg.meta_window,
            threshold_m=cfg.threshold_m,
            greedy=True,
            rng=rng,
            seed=EVAL_SEED_BASE + i,
        )
        for g, dist, t0 in zip(r.chosen, r.goal_distance_m, clock.times, strict=True):
            block = r.low.obs[t0][0:2]
            grip = r.low.obs[t0][7:9]
            push = sub[g][:2] - block
            behind = block - grip
            denom = float(np.linalg.norm(push) * np.linalg.norm(behind))
            cos = float(push @ behind / denom) if denom > 1e-9 else 1.0
            picks.append(
                {
                    "demo": i,
                    "frame": g,
                    "dist": float(dist),
                    "reached": g in r.reached,
                    "cos": cos,
                    "gripper_block_m": float(np.linalg.norm(behind)),
                    "where": _where(float(sub[g][0])),
                }
            )
    env.env.close()
    short = [q for q in picks if 0.02 <= q["dist"] < 0.06]
    out = {
        "checkpoint": a.checkpoint,
        "meta_window": cfg.meta_window,
        "episodes": len(demos),
        "picks": len(picks),
        "reach_rate": float(np.mean([q["reached"] for q in picks])),
        "by_cos_all": _rates(picks),
        "by_cos_2_6cm": _rates(short),
        "by_cos_2_6cm_by_where": {
            w: _rates([q for q in short if q["where"] == w])
            for w in ("before obstacle", "at obstacle", "after obstacle")
        },
        "missed_2_6cm": [q for q in short if not q["reached"]],
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
