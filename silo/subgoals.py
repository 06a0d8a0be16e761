"""Demonstration frames -> the sub-goal embedding a task's `info["achieved_goal"]` uses.

Demo files store frames as (T, 7): object xyz (m) + quaternion w-x-y-z. Most tasks check
sub-goals on the object's xyz (the first three columns). A task with another embedding (e.g.
furniture assembly's keypoints) names its `embed_frames(frames) -> (T, D)` in its
`silo.tasks.TaskSpec.embedder`, so runners need no per-task code.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from silo.arrays import FloatArray


def frame_embedder(task: str) -> Callable[[FloatArray], FloatArray] | None:
    """The task's embedding function (`silo.tasks.TaskSpec.embedder`), or None when the task uses
    object xyz (or is unknown)."""
    from silo.tasks import TASKS

    spec = TASKS.get(task)
    return None if spec is None else spec.frame_embedder()


def demo_subgoals(task: str, frames: FloatArray) -> FloatArray:
    """Sub-goals (T, goal_dim) float32 for one demonstration's (T, 7) frames on `task`."""
    embed = frame_embedder(task)
    arr = np.asarray(frames, dtype=np.float32)
    if embed is None:
        return np.ascontiguousarray(arr[:, :3])
    return np.asarray(embed(arr), dtype=np.float32)
