"""Demonstration frames -> the sub-goal embedding a task's `info["achieved_goal"]` uses.

Demo files store frames as (T, 7): object xyz (m) + quaternion w-x-y-z. Most tasks check
sub-goals on the object's xyz (the first three columns). A task with another embedding (e.g.
furniture assembly's keypoints) gives its env class a static `embed_frames(frames) -> (T, D)`;
`demo_subgoals` finds it through the Gymnasium registration, so runners need no per-task code.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import numpy as np


def frame_embedder(task: str) -> Callable[[np.ndarray], np.ndarray] | None:
    """The task env class's `embed_frames`, or None when the task uses object xyz."""
    import gymnasium as gym

    from silo.envs import TASK_IDS

    if task not in TASK_IDS:
        return None
    entry = gym.spec(TASK_IDS[task]).entry_point
    if not isinstance(entry, str):
        return getattr(entry, "embed_frames", None)
    module, name = entry.split(":")
    cls: Any = getattr(importlib.import_module(module), name)
    return getattr(cls, "embed_frames", None)


def demo_subgoals(task: str, frames: np.ndarray) -> np.ndarray:
    """Sub-goals (T, goal_dim) float32 for one demonstration's (T, 7) frames on `task`."""
    embed = frame_embedder(task)
    arr = np.asarray(frames, dtype=np.float32)
    if embed is None:
        return np.ascontiguousarray(arr[:, :3])
    return np.asarray(embed(arr), dtype=np.float32)
