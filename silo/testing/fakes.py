"""A tiny goal-reaching env with an unreachable region, and demonstrations for it.

`PointReachEnv` is a point "object" the agent moves directly (2 cm per unit action per step)
inside a reach box |y| <= `reach_y`; `point_demos` are C-shaped paths that go out to
|y| = 0.15 m and come back, like Pick-and-place's demonstrations: following them frame by
frame is impossible, skipping the outer frames is not. It has the Gymnasium API and the
`info["achieved_goal"]` embedding of the real tasks, runs in microseconds per step, and is
used by the "does it learn" and resume tests.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from silo.arrays import FloatArray


class PointReachEnv(gym.Env[FloatArray, FloatArray]):
    """obs (6,) = point xyz + last move (m); action (3,) in [-1, 1]; 25-step episodes."""

    max_episode_steps = 25
    step_m = 0.02

    def __init__(self, reach_y: float = 0.10) -> None:
        self.reach_y = reach_y
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._pos = np.zeros(3)
        self._last = np.zeros(3)
        self._t = 0

    def _obs(self) -> FloatArray:
        return np.concatenate([self._pos, self._last]).astype(np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = np.array([self.np_random.uniform(-0.01, 0.01), self.np_random.uniform(-0.01, 0.01), 0.0])
        self._last = np.zeros(3)
        self._t = 0
        return self._obs(), {"achieved_goal": self._pos.copy()}

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        move = np.clip(np.asarray(action, dtype=float), -1, 1) * self.step_m
        new = self._pos + move
        new[1] = np.clip(new[1], -self.reach_y, self.reach_y)
        new[2] = np.clip(new[2], -0.1, 0.1)
        self._last, self._pos = new - self._pos, new
        self._t += 1
        truncated = self._t >= self.max_episode_steps
        return self._obs(), 0.0, False, truncated, {"achieved_goal": self._pos.copy()}


def point_demos(num: int, seed: int, spacing_m: float = 0.03) -> list[FloatArray]:
    """C-shaped demos: start near 0, out to |y| = 0.15 (unreachable), back to a target inside."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(num):
        side = rng.choice([-1.0, 1.0])
        way = [
            np.zeros(3),
            np.array([0.03, side * 0.15, 0.0]),
            np.array([rng.uniform(0.10, 0.14), rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03)]),
        ]
        pts = [way[0]]
        for a, b in zip(way, way[1:], strict=False):
            n = max(1, int(round(np.linalg.norm(b - a) / spacing_m)))
            pts += [a + (b - a) * (k + 1) / n for k in range(n)]
        demos.append(np.asarray(pts, dtype=np.float32))
    return demos
