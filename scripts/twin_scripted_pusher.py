"""Is the real-robot twin solvable in its 30 steps? A scripted pusher on the held-out goals.

    python scripts/twin_scripted_pusher.py DEMOS [--target final|first-behind] [--checkpoint RUN]
        [--num N] [--out FILE]

The learned runs on `obstacle-push-real` reach the final demo frame in 0-10% of the held-out
demos. This script separates "the task cannot be done in 30 steps" from "the learner has not
learned it": `silo.testing.twin_pusher.TwinPusher`, a hand-written closed-loop controller on the
twin's observation, pushes the block out at 28 degrees to a line 6.4 cm off the obstacle's
centre line on the target's side, past the obstacle and on to the target, turning the gripper
square to each push. The target is each demonstration's final frame (`final`, the success criterion)
or its first frame wholly past the obstacle's far face (`first-behind`, the hardest pick the
learned meta makes there: it lies in the obstacle's shadow). Episodes start from the
evaluation's seeds (`EVAL_SEED_BASE + i`), end at 30 steps, on an early termination, or when
the block is within the task's 2.5 cm threshold. With `--checkpoint RUN` a trained run's
low-level policy (greedy) pushes instead, given the same target as its one sub-goal for the
whole episode: whether it has learned the way round, whatever its meta policy picks. Prints
and writes (JSON) per-demo outcomes and the reached fraction.
"""

from __future__ import annotations

import argparse
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config
from silo.demos.format import load_demos
from silo.embeddings.dataset import atomic_write
from silo.envs import make_task
from silo.envs.real_twin import OBSTACLE_HALF_SIZE, obstacle_center
from silo.envs.scene import BLOCK_HALF_SIZE
from silo.evaluate import EVAL_SEED_BASE
from silo.evaluate_cli import _resolve
from silo.subgoals import demo_subgoals
from silo.testing.twin_pusher import TwinPusher

Controller = Callable[[np.ndarray], np.ndarray]


def first_behind(positions: np.ndarray) -> int:
    """Index of the first frame whose block lies wholly past the obstacle's far face (x)."""
    far_x = obstacle_center()[0] + OBSTACLE_HALF_SIZE[0] + BLOCK_HALF_SIZE[0]
    past = np.nonzero(positions[:, 0] >= far_x)[0]
    if past.size == 0:
        raise ValueError("no demonstration frame lies past the obstacle")
    return int(past[0])


def _learned_low(checkpoint: str | None, env: Any) -> Any:
    """The checkpoint's low-level policy (a twin run on the state embedding), or None."""
    if checkpoint is None:
        return None
    path = _resolve(Path(checkpoint))
    cfg = read_config(path)
    if cfg.task != "obstacle-push-real" or cfg.embedding != "state":
        raise SystemExit(
            f"{checkpoint}: task {cfg.task!r}, embedding {cfg.embedding!r}; expected obstacle-push-real, state"
        )
    torch.set_num_threads(1)
    agent = SiloAgent.for_env(cfg, env)
    load_weights(agent, path)
    return agent.low


def run(demos_path: str, target_kind: str, num: int | None, checkpoint: str | None = None) -> dict[str, Any]:
    demos = load_demos(demos_path)[:num]
    env = make_task("obstacle-push-real")
    low = _learned_low(checkpoint, env)
    threshold = float(env.subgoal_threshold_m)
    rows = []
    for i, demo in enumerate(demos):
        idx = len(demo) - 1 if target_kind == "final" else first_behind(demo.positions)
        target = demo.positions[idx, :2].astype(float)
        obs, info = env.reset(seed=EVAL_SEED_BASE + i)
        if low is None:
            pusher: Controller = TwinPusher(obs[:2], target)
        else:
            goal = demo_subgoals("obstacle-push-real", demo.frames)[idx]
            pusher = functools.partial(low.act, goal=goal, deterministic=True)
        reached, terminated, steps = False, False, 0
        while steps < env.max_episode_steps:
            obs, _, terminated, truncated, info = env.step(pusher(obs))
            steps += 1
            reached = bool(np.linalg.norm(info["achieved_goal"][:2] - target) < threshold)
            if reached or terminated or truncated:
                break
        rows.append(
            {
                "demo": i,
                "frame": idx,
                "target_xy": np.round(target, 4).tolist(),
                "reached": reached,
                "steps": steps,
                "terminated": bool(terminated),
                "final_distance_m": round(float(np.linalg.norm(info["achieved_goal"][:2] - target)), 4),
            }
        )
        print(rows[-1], flush=True)
    env.close()
    n_reached = sum(r["reached"] for r in rows)
    return {
        "demos": demos_path,
        "target": target_kind,
        "controller": "silo.testing.twin_pusher.TwinPusher" if checkpoint is None else f"low-level of {checkpoint}",
        "threshold_m": threshold,
        "max_episode_steps": int(env.max_episode_steps),
        "num": len(rows),
        "reached": n_reached,
        "reached_fraction": n_reached / max(len(rows), 1),
        "mean_steps_reached": float(np.mean([r["steps"] for r in rows if r["reached"]])) if n_reached else None,
        "episodes": rows,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("demos")
    parser.add_argument("--target", choices=("final", "first-behind"), default="final")
    parser.add_argument("--checkpoint", default=None, help="a twin run: its low-level policy pushes instead")
    parser.add_argument("--num", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    summary = run(args.demos, args.target, args.num, args.checkpoint)
    print(json.dumps({k: v for k, v in summary.items() if k != "episodes"}, indent=1))
    if args.out is not None:
        atomic_write(args.out, lambda f: f.write((json.dumps(summary, indent=1) + "\n").encode()))


if __name__ == "__main__":
    main()
