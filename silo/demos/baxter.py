"""Scripted, physically simulated Baxter demonstrators for Obstacle push and Pick-and-place.

Each `record_*_demo(seed)` runs one scripted episode of a Baxter (`silo.demos.driver`) in the
shared `TableScene` without an obstacle, records the block pose every 20 Hz control step, checks
that the script did what the task needs, and returns the keyframes (`keyframes`): world xyz (m)
and quaternion w-x-y-z, float32, shape (T, 7). The block moves only through contact with the
gripper (pushing) or a friction grasp between its fingers (pick-and-place).

Determinism: a seed fixes the sampled start, goal and milestones; MuJoCo is deterministic and
every episode starts from `mj_resetData`, so the same seed gives bit-identical frames in any
process and in any order. A scripted attempt that fails its checks is retried with the next
sub-seed (`SeedSequence(seed).spawn`), which is deterministic too; `DemoScriptError` is raised
after `MAX_ATTEMPTS`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.demos import pick_script, push_script
from silo.demos.driver import BaxterDriver
from silo.envs import geometry as geo

__all__ = [
    "MAX_ATTEMPTS",
    "DemoScriptError",
    "keyframes",
    "record_pick_place_demo",
    "record_push_demo",
    "rng_from",
]

MAX_ATTEMPTS = 6
"""Scripted attempts per demonstration before giving up."""

SeedLike = int | np.random.SeedSequence | np.random.Generator
"""An int seed, a `SeedSequence`, or a `Generator` (one uint32 is drawn from it as the seed)."""

_DRIVER: BaxterDriver | None = None


class DemoScriptError(RuntimeError):
    """The scripted Baxter failed `MAX_ATTEMPTS` times in a row for one seed."""


def _driver() -> BaxterDriver:
    """One Baxter scene per process (building it takes ~2 s; episodes reuse it)."""
    global _DRIVER
    if _DRIVER is None:
        _DRIVER = BaxterDriver()
    return _DRIVER


def rng_from(seed: SeedLike) -> np.random.SeedSequence:
    """A fresh `SeedSequence` to record a demonstration from (a given sequence is copied, so
    spawning from it never changes the caller's; a Generator gives up one uint32 as the seed)."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key)
    if isinstance(seed, np.random.Generator):
        return np.random.SeedSequence(int(seed.integers(2**32)))
    return np.random.SeedSequence(int(seed))


def keyframes(
    trace: FloatArray,
    spacing_m: float = geo.DEMO_FRAME_SPACING_M,
    final_min_m: float = 0.01,
    anchors: Sequence[int] = (),
) -> FloatArray:
    """Thin a per-step pose trace (N, 7) to one frame per `spacing_m` of block travel.

    Keeps the first frame, then each frame whose position is >= `spacing_m` along the path from
    the last kept one, then the final frame, which replaces the last kept frame if it lies less
    than `final_min_m` (straight-line distance) from it. Frames where the block rests (the
    Baxter approaching or repositioning) are dropped by the rule itself. `anchors` (trace
    indices, e.g. the block held at a milestone) are kept too, and restart the spacing.
    """
    trace = np.asarray(trace)
    forced = set(int(i) for i in anchors)
    kept = [0]
    travelled = 0.0
    for i in range(1, len(trace)):
        travelled += float(np.linalg.norm(trace[i, :3] - trace[i - 1, :3]))
        if i in forced and np.linalg.norm(trace[i, :3] - trace[kept[-1], :3]) < final_min_m and kept[-1] != 0:
            kept[-1] = i  # an anchor just after a spaced frame replaces it
            travelled = 0.0
        elif travelled >= spacing_m or i in forced:
            kept.append(i)
            travelled = 0.0
    last = len(trace) - 1
    if kept[-1] != last:
        close = np.linalg.norm(trace[last, :3] - trace[kept[-1], :3]) < final_min_m
        if len(kept) > 1 and close and kept[-1] not in forced:
            kept[-1] = last
        else:
            kept.append(last)
    return trace[kept].astype(np.float32)


def _record(
    seed: SeedLike,
    script: Callable[[BaxterDriver, np.random.Generator], dict[str, Any]],
    check: Callable[[FloatArray, dict[str, Any]], str | None],
) -> tuple[FloatArray, dict[str, Any]]:
    """Run `script` with sub-seeds of `seed` until `check` passes on its keyframes."""
    problems = []
    sequence = rng_from(seed)
    for attempt, attempt_seed in enumerate(sequence.spawn(MAX_ATTEMPTS)):
        driver = _driver()
        meta = script(driver, np.random.default_rng(attempt_seed))
        frames = keyframes(np.array(driver.trace), anchors=driver.anchors)
        problem = check(frames, meta)
        if problem is None:
            meta["attempt"] = attempt
            meta["arm"] = driver.arm
            return frames, meta
        problems.append(problem)
    raise DemoScriptError(
        f"scripted Baxter failed {MAX_ATTEMPTS} attempts for seed {sequence.entropy}: {'; '.join(problems)}"
    )


def record_push_demo(seed: SeedLike) -> FloatArray:
    """One Obstacle-push demonstration (T, 7): see `record_push_demo_with_meta`."""
    return record_push_demo_with_meta(seed)[0]


def record_push_demo_with_meta(seed: SeedLike) -> tuple[FloatArray, dict[str, Any]]:
    """An Obstacle-push demonstration and its sampled task (`{"goal_xy": (2,), "start_xyz": (3,)}`).

    The block starts in the 2 cm disc at the table centre; the Baxter pushes it straight ahead to
    x ~ 0.20 m, through where the learner's obstacle stands, then lifts, goes round behind it and
    pushes it to the goal (within `push_script.GOAL_TOL_M`).
    """
    return _record(seed, push_script.run, push_script.check)


def record_pick_place_demo(seed: SeedLike) -> FloatArray:
    """One Pick-and-place demonstration (T, 7): see `record_pick_place_demo_with_meta`."""
    return record_pick_place_demo_with_meta(seed)[0]


def record_pick_place_demo_with_meta(seed: SeedLike) -> tuple[FloatArray, dict[str, Any]]:
    """A Pick-and-place demonstration and its task (`{"milestone_xyz": (3,), "target_xyz": (3,)}`).

    The Baxter grasps the block at the table centre, lifts it, carries it out to the lateral
    milestone (outside the Sawyer's reach) and in to the target, and holds it there.
    """
    return _record(seed, pick_script.run, pick_script.check)
