"""Evaluation under a learned embedding also reports what the true block position says.

A position predictor can call a sub-goal reached when the block is not there (or the reverse);
`evaluate` then adds `true_position_check`, the same figures counted only where the true
position agreed. Checked on the fake point env with a "predictor" that is off by a fixed offset.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from silo.agents.meta import SequentialMeta
from silo.evaluate import evaluate
from silo.testing.fakes import PointReachEnv


class OffsetEmbedding(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """`achieved_goal` = true position + `offset` (m); the true one kept as the predictor does."""

    def __init__(self, env: gym.Env[np.ndarray, np.ndarray], offset: tuple[float, float, float]) -> None:
        super().__init__(env)
        self.offset = np.asarray(offset)

    def _info(self, info: dict[str, Any]) -> dict[str, Any]:
        info = dict(info)
        info["true_achieved_goal"] = info["achieved_goal"]
        info["achieved_goal"] = info["achieved_goal"] + self.offset
        return info

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        return obs, self._info(info)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward), terminated, truncated, self._info(info)


class StandStill:
    def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool) -> np.ndarray:
        return np.zeros(3, np.float32)


def _eval(env: gym.Env[np.ndarray, np.ndarray], frame: tuple[float, float, float]) -> dict[str, Any]:
    demos = [np.array([frame], np.float32) for _ in range(4)]
    return evaluate(env, demos, SequentialMeta(), StandStill(), window_size=5, threshold_m=0.02)


# The point starts within 1 cm of the origin in x and y, so a one-frame demo at the origin is
# reached at once. With a 3 cm offset in x and the frame at x = 3 cm the embedding says reached at
# once too, while the true point is 2-4 cm away: never confirmed.
@pytest.mark.parametrize(
    ("offset", "frame", "success", "confirmed_success", "true_min_m", "true_max_m"),
    [
        ((0.001, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 1.0, 0.0, 0.0142),
        ((0.03, 0.0, 0.0), (0.03, 0.0, 0.0), 1.0, 0.0, 0.02, 0.0412),
    ],
)
def test_true_position_check(
    offset: tuple[float, float, float],
    frame: tuple[float, float, float],
    success: float,
    confirmed_success: float,
    true_min_m: float,
    true_max_m: float,
) -> None:
    res = _eval(OffsetEmbedding(PointReachEnv(), offset), frame)
    assert res["success_rate"] == success
    check = res["true_position_check"]
    assert check["success_rate"] == confirmed_success
    assert check["coverage"] == confirmed_success  # one frame per demo
    assert check["reached_confirmed"] == confirmed_success
    assert true_min_m <= check["true_distance_m_mean"] <= true_max_m
    assert check["true_distance_m_mean"] <= check["true_distance_m_p90"] <= true_max_m


def test_state_embedding_adds_no_true_check() -> None:
    res = _eval(PointReachEnv(), (0.0, 0.0, 0.0))
    assert res["success_rate"] == 1.0 and "true_position_check" not in res
