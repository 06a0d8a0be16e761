"""Can the low-level still get round once the meta's chain has brought the block to the obstacle?

    python scripts/meta_override.py CHECKPOINT DEMOS [--num N] [--out FILE]

For Obstacle push and its real twin. Each held-out demonstration is rolled out (Algorithm 1,
greedy policies, the evaluation's seeds) with the run's own meta policy choosing among its
usual window, except that whenever it picks a frame at the obstacle (`infeasible` or `behind`,
`silo.envs.geometry.obstacle_frame_class`) the demonstration's final frame is asked for instead,
from wherever the chain has left the block. Set against `scripts/twin_scripted_pusher.py
--checkpoint` (the final frame asked for from the first step), it tells how much the start of
the chain costs. Prints and writes the success rate, coverage and the number of overrides.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config
from silo.demos.format import load_demos
from silo.embeddings import wrap_env
from silo.embeddings.dataset import atomic_write
from silo.envs import make_task
from silo.envs.geometry import obstacle_frame_class
from silo.evaluate import EVAL_SEED_BASE
from silo.evaluate_cli import _resolve
from silo.rollout import rollout
from silo.subgoals import demo_subgoals


class FinalAtObstacle:
    """The run's meta over its own window; the final frame instead of any pick at the obstacle.

    Used with `window_size` = the demonstration's length, so that the final frame is always a
    candidate (the last real one); the wrapped meta sees only its first `window` candidates.
    """

    def __init__(self, meta: Any, window: int, obstacle: tuple[np.ndarray, np.ndarray], threshold_m: float) -> None:
        self.meta, self.window, self.threshold_m = meta, window, threshold_m
        self.centre, self.half = obstacle[0][:2], obstacle[1][:2]
        self.overrides = 0

    def select(
        self, obs: np.ndarray, cands: np.ndarray, mask: np.ndarray, greedy: bool, rng: np.random.Generator
    ) -> int:
        n = int(mask.sum())
        w = min(self.window, n)
        k = int(self.meta.select(obs, cands[:w], mask[:w], greedy, rng))
        if obstacle_frame_class(cands[k][:2], self.centre, self.half, self.threshold_m) != "clear":
            self.overrides += 1
            return n - 1
        return k


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=None)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    path = _resolve(Path(a.checkpoint))
    cfg = read_config(path)
    if cfg.task not in ("obstacle-push", "obstacle-push-real"):
        raise SystemExit(f"{a.checkpoint}: task {cfg.task!r} has no obstacle")
    torch.set_num_threads(1)
    env = wrap_env(make_task(cfg.task), cfg)
    agent = SiloAgent.for_env(cfg, env)
    load_weights(agent, path)
    meta = FinalAtObstacle(agent.meta, cfg.meta_window, env.unwrapped.obstacle_box(), cfg.threshold_m)
    rng = np.random.default_rng(cfg.seed)
    success, coverage = [], []
    for i, demo in enumerate(load_demos(a.demos)[: a.num]):
        sub = demo_subgoals(cfg.task, demo.frames)
        r = rollout(
            env,
            sub,
            meta,
            agent.low,
            window_size=len(sub),
            threshold_m=cfg.threshold_m,
            greedy=True,
            rng=rng,
            seed=EVAL_SEED_BASE + i,
        )
        success.append(bool(r.success))
        coverage.append(r.coverage)
    env.close()
    out = {
        "checkpoint": a.checkpoint,
        "demos": a.demos,
        "episodes": len(success),
        "success_rate": float(np.mean(success)),
        "coverage": float(np.mean(coverage)),
        "overrides": meta.overrides,
        "succeeded": [i for i, s in enumerate(success) if s],
    }
    print(json.dumps(out, indent=1))
    if a.out is not None:
        atomic_write(a.out, lambda f: f.write((json.dumps(out, indent=1) + "\n").encode()))


if __name__ == "__main__":
    main()
