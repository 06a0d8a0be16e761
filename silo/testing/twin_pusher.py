"""A scripted closed-loop pusher for the real-robot twin (`silo/ObstaclePushReal-v1`).

Shows the twin is solvable in its 30 steps (used by `tests/test_real_twin.py`). `TwinPusher`
pursues the block along `plan_push`'s legs: out at `DIAGONAL_RAD` to a pass line `PASS_Y_M` off
the obstacle's centre line on the goal's side, along it past the obstacle (unless the goal lies
beyond the line), then to the goal. The
gripper is held square behind the block to the push direction, turned to face it (within the
twin's 30-degree limit), lines up when it is off the line and goes round the block when it is
beside or ahead of it. It reads only the twin's 7-d observation (block xy, sin, cos of its yaw,
gripper xy, gripper yaw) and returns (dx, dy, dtheta) in [-1, 1]. Metres and radians throughout.

Measured (the evaluation's start seeds; `results/analysis/twin_scripted_pusher-final.json`): the final
frame of 19 of the 20 held-out demonstrations reached within 2.5 cm, in 17-27 steps (mean 22.6).
"""

from __future__ import annotations

import numpy as np

from silo.arrays import FloatArray
from silo.envs import real_twin as rt

__all__ = ["CONTACT_M", "DIAGONAL_RAD", "MOTION_PER_UNIT_M", "PASS_Y_M", "TwinPusher", "plan_push"]

CONTACT_M = 0.026
"""Gripper site to block centre along the push when the closed fingers touch the block."""
PASS_Y_M = 0.064
"""|y| of the block centre while it passes the obstacle (0.045 touches it when unturned)."""
DIAGONAL_RAD = float(np.deg2rad(28.0))
"""The first leg heads out at 28 degrees: within the gripper's 30-degree turn, so the pusher
face stays square to the push, and steep enough to clear the obstacle 15 cm ahead."""
MOTION_PER_UNIT_M = 0.029
"""Gripper motion per step per unit action (measured at 10 Hz)."""


def _unit(v: FloatArray) -> FloatArray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else np.zeros_like(v)


def plan_push(block: FloatArray, goal: FloatArray) -> list[FloatArray]:
    """Block-centre waypoints (xy, m): out at `DIAGONAL_RAD` to the pass line on the goal's side,
    along it past the obstacle (unless the goal is beyond the line), then to the goal."""
    side = 1.0 if goal[1] >= 0 else -1.0
    out = np.array([block[0] + (PASS_Y_M - side * block[1]) / np.tan(DIAGONAL_RAD), side * PASS_Y_M])
    past = np.array([rt.obstacle_center()[0] + 0.045, side * PASS_Y_M])
    if side * goal[1] >= PASS_Y_M or out[0] >= past[0]:
        return [block, out, goal]
    return [block, out, past, goal]


class TwinPusher:
    """(dx, dy, dtheta) from each observation: pure pursuit of the block along `plan_push`'s legs
    (a leg ends once the block passes its end), the gripper held square behind the block to
    the push direction and turned to face it."""

    def __init__(self, block: FloatArray, goal: FloatArray, lookahead_m: float = 0.03, speed_m: float = 0.025) -> None:
        self.path = plan_push(np.asarray(block, float), np.asarray(goal, float))
        self.goal = np.asarray(goal, float)
        self.lookahead_m, self.speed_m, self.leg = lookahead_m, speed_m, 0

    def _direction(self, block: FloatArray) -> FloatArray:
        while self.leg < len(self.path) - 2:
            a, b = self.path[self.leg], self.path[self.leg + 1]
            if (block - a) @ (b - a) / ((b - a) @ (b - a)) < 1.0:
                break
            self.leg += 1
        a, b = self.path[self.leg], self.path[self.leg + 1]
        u, length = _unit(b - a), float(np.linalg.norm(b - a))
        ahead = float((block - a) @ u) + self.lookahead_m
        carrot = a + u * (min(ahead, length) if self.leg == len(self.path) - 2 else ahead)
        return _unit(carrot - block) if np.linalg.norm(carrot - block) > 1e-3 else u

    def __call__(self, obs: FloatArray) -> FloatArray:
        block, eef, yaw = obs[:2].astype(float), obs[4:6].astype(float), float(obs[6])
        dist = float(np.linalg.norm(self.goal - block))
        if dist < 0.006:
            return np.zeros(3, np.float32)
        d = self._direction(block)
        n = np.array([-d[1], d[0]])
        along, lateral = float((eef - block) @ d), float((eef - block) @ n)
        if along < -0.015 and abs(lateral) < 0.008:  # behind the block, on the line: push
            want = block - d * CONTACT_M + d * min(self.speed_m, dist)
        elif along < -0.015:  # behind but off the line: line up, a little back
            want = block - d * (CONTACT_M + 0.012)
        else:  # beside or ahead of it: go round
            want = block + n * (np.sign(lateral) or 1.0) * 0.06 - d * 0.02
        move = (want - eef) / MOTION_PER_UNIT_M
        move = move / max(1.0, float(np.max(np.abs(move))))
        turn = float(np.clip(np.arctan2(d[1], d[0]), -rt.MAX_YAW_RAD, rt.MAX_YAW_RAD))
        return np.array([move[0], move[1], np.clip((turn - yaw) / rt.YAW_STEP_RAD, -1, 1)], np.float32)
