"""Deterministic train/test splits of Baxter demonstrations.

A split is fixed by (task, generator seed, number): demonstration i is recorded with the
integer seed `demo_seeds(seed, num)[i]`, drawn from `SeedSequence(seed).spawn(...)`, so the first
k demonstrations of a split do not depend on how many are generated, and a file's per-demo
`seed` attribute re-creates that demonstration alone. The default train and test splits
(`DEFAULT_SPLITS`) use different generator seeds, so their demonstrations differ.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.demos.format import DEFAULT_SPLITS, SPLITS, TASKS, Demonstration, split_spec
from silo.tasks import load, task_spec

__all__ = ["DEFAULT_SPLITS", "demo_seeds", "generate_split", "record_demo"]


def demo_seeds(seed: int, num: int) -> list[int]:
    """The per-demonstration integer seeds (uint32) of a split with generator seed `seed`."""
    children = np.random.SeedSequence(int(seed)).spawn(int(num))
    return [int(child.generate_state(1, dtype=np.uint32)[0]) for child in children]


def record_demo(task: str, seed: int) -> tuple[FloatArray, dict[str, Any]]:
    """Record one demonstration of `task` from its integer seed: (frames (T, 7), meta), with the
    task's recorder (`silo.tasks.TaskSpec.recorder`, imported now: it may need a simulator)."""
    frames, meta = load(task_spec(task).recorder)(seed)
    return np.asarray(frames), dict(meta)


def generate_split(
    task: str,
    split: str,
    num: int | None = None,
    seed: int | None = None,
    progress: Callable[[int, int, Demonstration], None] | None = None,
) -> list[Demonstration]:
    """Record `num` demonstrations of `task` for `split` (defaults from `split_spec`).

    `progress(i, num, demo)` is called after each one. Each demonstration's `meta` holds its
    `seed` and the sampled task (goal or milestone and target), ready for `save_demos`. Raises
    `silo.demos.baxter.DemoScriptError` if the scripted Baxter fails one seed every time.
    """
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r} (expected one of {', '.join(SPLITS)})")
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    uses = task_spec(task).demos_of
    if uses is not None:
        raise ValueError(f"{task} has no demonstrations of its own: it uses {uses}'s (generate those)")
    spec = split_spec(task, split)
    num = spec.num if num is None else int(num)
    seed = spec.seed if seed is None else int(seed)
    if num < 1:
        raise ValueError(f"num must be >= 1, got {num}")
    demos = []
    for i, demo_seed in enumerate(demo_seeds(seed, num)):
        frames, meta = record_demo(task, demo_seed)
        demo = Demonstration(frames, task, i, {"seed": demo_seed, **meta})
        demos.append(demo)
        if progress is not None:
            progress(i, num, demo)
    return demos
