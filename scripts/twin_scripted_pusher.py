"""Is the real-robot twin solvable in its 30 steps? A scripted pusher on the held-out goals.

    python scripts/twin_scripted_pusher.py DEMOS [--target final|first-behind] [--lateral 0.065]
        [--num N] [--out FILE]

The learned runs on `obstacle-push-real` reach the final demo frame in 0-10% of the held-out
demos. This script separates "the task cannot be done in 30 steps" from "the learner has not
learned it": a hand-written controller, using the env's true state, pushes the block with
axis-aligned pushes only (no rotation): sideways from its start to `--lateral` m off the
obstacle's centre line (on the goal's side), forward past the obstacle to the target's x, then
sideways to the target's y. Between pushes it moves the gripper round the block to the face it
pushes next. The target is each demonstration's final frame (`final`, the success criterion)
or its first frame wholly past the obstacle's far face (`first-behind`, the hardest pick the
learned meta makes there: it lies in the obstacle's shadow). Episodes start from the
evaluation's seeds (`EVAL_SEED_BASE + i`), end at 30 steps, on an early termination, or when
the block is within the task's 2.5 cm threshold. Prints and writes (JSON) per-demo outcomes
and the reached fraction.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from silo.demos.format import load_demos
from silo.envs import make_task
from silo.envs.real_twin import OBSTACLE_HALF_SIZE, obstacle_center
from silo.envs.scene import BLOCK_HALF_SIZE
from silo.evaluate import EVAL_SEED_BASE

STAGED_M = 0.045
"""Gripper site to block centre (m) where the gripper waits beside the face it will push."""
CONTACT_M = 0.025
"""Gripper site to block centre (m) when the closed fingers touch a face."""
GAIN_M = 0.03
"""A full action is asked for when the gripper is this far (m) from where it should be."""


class AxisPusher:
    """Three axis-aligned pushes (sideways, forward, sideways) of the block to `target` (xy, m).

    Each push has three stages: move to a point diagonally behind the face (so the gripper does
    not sweep the block), move beside the face, then push. `act(obs)` returns a (3,) action
    (dx, dy, dtheta = 0) in [-1, 1] from the twin's observation (block xy, sin, cos, gripper xy,
    yaw).
    """

    def __init__(self, target: np.ndarray, lateral_m: float) -> None:
        self.target = np.asarray(target, dtype=float)
        self.side = 1.0 if self.target[1] >= obstacle_center()[1] else -1.0
        self.lane_y = float(obstacle_center()[1] + self.side * lateral_m)
        self.phase, self.stage = "sideways-out", 0

    def _advance(self, block: np.ndarray) -> None:
        if self.phase == "sideways-out" and self.side * (block[1] - self.lane_y) >= -0.005:
            self.phase, self.stage = "forward", 0
        if self.phase == "forward" and block[0] >= self.target[0] - 0.005:
            self.phase, self.stage = "sideways-in", 0

    def _sideways(self, block: np.ndarray, grip: np.ndarray, to_y: float, pre_checked: bool) -> np.ndarray:
        s = 1.0 if to_y > block[1] else -1.0
        if self.stage == 0:
            wp = np.array([block[0] - STAGED_M, block[1] - s * STAGED_M])
            if np.linalg.norm(grip - wp) < 0.012 or (pre_checked and s * (block[1] - grip[1]) > 0.035):
                self.stage = 1
        if self.stage == 1:
            wp = np.array([block[0], block[1] - s * STAGED_M])
            if abs(grip[0] - block[0]) < 0.01:
                self.stage = 2
        if self.stage == 2:
            step = min(abs(to_y - block[1]) + 0.005, 0.03)
            wp = np.array([block[0], block[1] - s * CONTACT_M + s * step])
        return wp

    def _forward(self, block: np.ndarray, grip: np.ndarray) -> np.ndarray:
        if self.stage == 0:
            wp = np.array([block[0] - STAGED_M, grip[1]])
            if abs(grip[0] - wp[0]) < 0.012:
                self.stage = 1
        if self.stage == 1:
            wp = np.array([block[0] - STAGED_M, block[1]])
            if abs(grip[1] - block[1]) < 0.008:
                self.stage = 2
        if self.stage == 2:
            step = min(self.target[0] - block[0] + 0.005, 0.03)
            wp = np.array([block[0] - CONTACT_M + step, block[1]])
        return wp

    def act(self, obs: np.ndarray) -> np.ndarray:
        block, grip = obs[:2].astype(float), obs[4:6].astype(float)
        self._advance(block)
        if self.phase == "sideways-out":
            wp = self._sideways(block, grip, self.lane_y, pre_checked=True)
        elif self.phase == "forward":
            wp = self._forward(block, grip)
        else:
            wp = self._sideways(block, grip, float(self.target[1]), pre_checked=False)
        move = np.clip((wp - grip) / GAIN_M, -1.0, 1.0)
        return np.array([move[0], move[1], 0.0], dtype=np.float32)


def first_behind(positions: np.ndarray) -> int:
    """Index of the first frame whose block lies wholly past the obstacle's far face (x)."""
    far_x = obstacle_center()[0] + OBSTACLE_HALF_SIZE[0] + BLOCK_HALF_SIZE[0]
    past = np.nonzero(positions[:, 0] >= far_x)[0]
    if past.size == 0:
        raise ValueError("no demonstration frame lies past the obstacle")
    return int(past[0])


def run(demos_path: str, target_kind: str, lateral_m: float, num: int | None) -> dict[str, Any]:
    demos = load_demos(demos_path)[:num]
    env = make_task("obstacle-push-real")
    threshold = float(env.subgoal_threshold_m)
    rows = []
    for i, demo in enumerate(demos):
        idx = len(demo) - 1 if target_kind == "final" else first_behind(demo.positions)
        target = demo.positions[idx, :2].astype(float)
        obs, info = env.reset(seed=EVAL_SEED_BASE + i)
        pusher = AxisPusher(target, lateral_m)
        reached, terminated, steps = False, False, 0
        while steps < env.max_episode_steps:
            obs, _, terminated, truncated, info = env.step(pusher.act(obs))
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
        "lateral_m": lateral_m,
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
    parser.add_argument("--lateral", type=float, default=0.065, help="sideways lane off the obstacle's centre line (m)")
    parser.add_argument("--num", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    if not 0.045 <= args.lateral <= 0.15:
        parser.error(f"--lateral {args.lateral}: must be in [0.045, 0.15] m (clear of the obstacle, in the workspace)")
    summary = run(args.demos, args.target, args.lateral, args.num)
    print(json.dumps({k: v for k, v in summary.items() if k != "episodes"}, indent=1))
    if args.out is not None:
        tmp = args.out.with_suffix(args.out.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=1) + "\n")
        tmp.replace(args.out)


if __name__ == "__main__":
    main()
