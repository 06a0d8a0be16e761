"""A SILO task as a flat goal-conditioned env (gymnasium GoalEnv style) and its evaluation figures.

`FlatGoalEnv` wraps a `silo.envs` task: the observation is a Dict of `observation` (the task's
21-d vector), `achieved_goal` (the block's xyz, metres: `info["achieved_goal"]`) and
`desired_goal` (a demonstration's final frame xyz). The reward is the sparse HER one, 0 when the
block is within `threshold_m` of the goal and -1 otherwise (strictly closer, as
`silo.rollout.rollout` decides "reached"). Episodes end as the task's do: truncated after 50
steps, terminated only when the block falls off the table; reaching the goal ends nothing.

`chain_coverage` turns one evaluation episode's block path into SILO's figures
(`silo.rollout.RolloutResult.success` / `.coverage`), so the flat agent is scored like SILO.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from silo.arrays import FloatArray


class FlatGoalEnv(gym.Env[dict[str, Any], FloatArray]):
    """`env` with a Dict observation and a sparse -1/0 reward towards one demo's final frame.

    `goals` (N, 3) are the candidate desired goals; each `reset()` draws one (uniformly, from a
    generator seeded by `seed`), or takes `options["goal"]`. `reset(seed=s)` resets the task env
    from seed `s`; `reset()` draws the task's seed from the same generator.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: Any, goals: Sequence[FloatArray], threshold_m: float, seed: int = 0) -> None:
        self.env = env
        self.goals = np.asarray(goals, dtype=np.float32).reshape(len(goals), -1)
        self.threshold_m = float(threshold_m)
        self.rng = np.random.default_rng(seed)
        goal_dim = self.goals.shape[1]
        box = gym.spaces.Box(-np.inf, np.inf, shape=(goal_dim,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {"observation": env.observation_space, "achieved_goal": box, "desired_goal": box}
        )
        self.action_space = env.action_space
        self.goal = self.goals[0]

    def _obs(self, obs: FloatArray, info: dict[str, Any]) -> dict[str, FloatArray]:
        return {
            "observation": np.asarray(obs, dtype=np.float32),
            "achieved_goal": np.asarray(info["achieved_goal"], dtype=np.float32),
            "desired_goal": self.goal.copy(),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, FloatArray], dict[str, Any]]:
        options = options or {}
        if "goal" in options:
            self.goal = np.asarray(options["goal"], dtype=np.float32).reshape(self.goals.shape[1])
        else:
            self.goal = self.goals[int(self.rng.integers(len(self.goals)))]
        env_seed = int(self.rng.integers(2**31)) if seed is None else seed
        obs, info = self.env.reset(seed=env_seed)
        return self._obs(obs, info), dict(info)

    def step(self, action: FloatArray) -> tuple[dict[str, FloatArray], float, bool, bool, dict[str, Any]]:
        obs, _, terminated, truncated, info = self.env.step(action)
        out = self._obs(obs, info)
        info = dict(info, is_success=self.is_success(out["achieved_goal"], self.goal))
        return out, float(self.compute_reward(out["achieved_goal"], self.goal, info)), terminated, truncated, info

    def is_success(self, achieved_goal: FloatArray, desired_goal: FloatArray) -> bool:
        return bool(np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal)) < self.threshold_m)

    def compute_reward(self, achieved_goal: FloatArray, desired_goal: FloatArray, info: Any) -> FloatArray:
        """0.0 where `achieved_goal` is within `threshold_m` of `desired_goal`, else -1.0.

        Vectorised over leading axes: (..., goal_dim) pairs give (...) float32 rewards (a (B, 3)
        batch from SB3's `HerReplayBuffer` gives (B,)); `info` is unused.
        """
        a, d = np.asarray(achieved_goal, dtype=np.float64), np.asarray(desired_goal, dtype=np.float64)
        if a.shape[-1] != self.goals.shape[1] or d.shape[-1] != self.goals.shape[1]:
            raise ValueError(f"compute_reward: goals must end in {self.goals.shape[1]}, got {a.shape} and {d.shape}")
        reward: FloatArray = np.where(np.linalg.norm(a - d, axis=-1) < self.threshold_m, 0.0, -1.0).astype(np.float32)
        return reward

    def close(self) -> None:
        self.env.close()


def chain_coverage(path: FloatArray, frames: FloatArray, threshold_m: float) -> tuple[list[int], bool]:
    """SILO's figures for one block path: (0-based frames reached in order, success).

    `path` (S, 3) is the block's xyz from the reset state on (one row per env step, reset
    included); `frames` (T, 3) the demo's sub-goals. The frames are walked in order: frame j counts
    when the block is within `threshold_m` of it at some step at or after the step where the
    previous counted frame was reached (SILO checks the next sub-goal on that same state first);
    a frame never so reached is skipped, as SILO's meta policy may skip frames. Success = the
    block came within the threshold of the final frame at some step (SILO's episode ends there).
    Coverage = len(reached) / T (`silo.rollout.RolloutResult.coverage`).
    """
    p, f = np.asarray(path, dtype=np.float64), np.asarray(frames, dtype=np.float64)
    if p.ndim != 2 or f.ndim != 2 or p.shape[1] != f.shape[1] or len(p) == 0 or len(f) == 0:
        raise ValueError(f"chain_coverage: path (S, D) and frames (T, D) expected, got {p.shape} and {f.shape}")
    reached: list[int] = []
    start = 0
    for j, frame in enumerate(f):
        hits = np.flatnonzero(np.linalg.norm(p[start:] - frame, axis=1) < threshold_m)
        if hits.size:
            reached.append(j)
            start += int(hits[0])
    success = bool((np.linalg.norm(p - f[-1], axis=1) < threshold_m).any())
    return reached, success
