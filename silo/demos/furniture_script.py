"""Scripted Furniture assembly demonstrations: the parts move by themselves, no agent (App. A.3).

As in the paper, a demonstration shows how the furniture moves, not who moves it: the parts
are moved kinematically along a scripted path (no simulator runs). Each phase lifts its part,
carries it at `CARRY_Z` and, half-way, flicks it up through an apex above what the cursor can
reach (`furniture_layout.MAX_FEASIBLE_Z` = 0.245 m: those frames are infeasible for the learner
and must be skipped), then lowers it straight onto its goal, tilting it on the way: phase 1
takes A from its start to `A_TARGET_POSE`, phase 2 takes B from its start to the attach pose
against A, turning it upright.

The excursion is sized for SILO's meta window of 5 (paper App. B): in every phase at least one
frame is strictly infeasible and at most `MAX_SKIP` = 4 consecutive frames lie above
`CARRIED_Z_MAX` (0.21 m, the highest a part is held by a top or centre grasp), so a meta policy
can always step over them; apexes are redrawn (deterministically, from the same generator)
until both hold.

Frames (T, 7) are the current part's pose: A's while phase 1 lasts, then B's, so the frames'
embedding (`furniture_layout.keypoints`, 9-d) is the env's `achieved_goal` for the same part pose,
and it jumps from A's goal to B's start at the phase switch. One frame is kept per
`FRAME_SPACING_M` of keypoint travel (the largest of the three keypoints' displacements), and
each phase's first and last poses are always kept. Per-demo meta: `phase` (T,) int8 (1 or 2),
`phase2_start` (index of B's first frame), the parts' start poses, both apexes and
`num_infeasible` (frames above `MAX_FEASIBLE_Z`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from silo.arrays import BoolArray, FloatArray, IntArray
from silo.envs import furniture_layout as lay

FRAME_SPACING_M = 0.025
"""One frame per 2.5 cm of keypoint travel (as the other tasks' one per 2.5 cm of block travel)."""
CARRY_Z = 0.15
"""Height (m) of the part's centre while carried, either side of the excursion."""
APEX_Z_RANGE = (0.25, 0.275)
"""Apex height of the part's centre (m); above `MAX_FEASIBLE_Z` = 0.245 m."""
APEX_HALF_WIDTH_M = 0.015
"""The excursion rises and falls within 1.5 cm either side of the start-goal midpoint."""
APEX_LATERAL_M = 0.03
"""... shifted sideways by up to 3 cm."""
LIFT_M = 0.06
"""Each phase first lifts its part straight up by 6 cm ..."""
APPROACH_M = 0.08
"""... and ends lowering it straight down by 8 cm, already in its goal orientation."""
TILT_MAX_RAD = 0.3
"""While carried the part tilts about a random horizontal axis by up to 0.3 rad (zero at both ends)."""
MAX_SKIP = 4
"""At most this many consecutive frames above `CARRIED_Z_MAX` (meta window 5 minus one)."""
DENSE_SAMPLES = 2000
"""Poses per phase path before frames are picked (sub-millimetre steps)."""
MAX_TRIES = 200


def _slerp(q0: FloatArray, q1: FloatArray, u: FloatArray) -> FloatArray:
    """Spherical interpolation between unit quaternions for u (N,) in [0, 1]: (N, 4)."""
    if np.dot(q0, q1) < 0:
        q1 = -q1
    rel = lay.rotvec_from_quat(lay.quat_mul(q1, lay.quat_conj(q0)))
    return lay.canonical_quat(lay.quat_mul(lay.quat_from_rotvec(u[:, None] * rel), q0[None, :]))


def phase_path(start: FloatArray, goal: FloatArray, apex: FloatArray, tilt_rotvec: FloatArray) -> FloatArray:
    """Dense poses (DENSE_SAMPLES, 7) from `start` to `goal` with the excursion to `apex`.

    Position, straight segments evenly sampled by length: start -> LIFT_M up -> CARRY_Z just
    before the apex -> apex -> CARRY_Z just after -> APPROACH_M above goal -> goal. Orientation:
    slerp from start to goal, done (with the tilt `tilt_rotvec` x sin, back to zero) by the time
    the final descent begins.
    """
    along = goal[:2] - start[:2]
    along = along / max(float(np.linalg.norm(along)), 1e-9)
    before = np.append(apex[:2] - APEX_HALF_WIDTH_M * along, CARRY_Z)
    after = np.append(apex[:2] + APEX_HALF_WIDTH_M * along, CARRY_Z)
    waypoints = np.stack(
        [start[:3], start[:3] + [0, 0, LIFT_M], before, apex, after, goal[:3] + [0, 0, APPROACH_M], goal[:3]]
    )
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    knots = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, knots[-1], DENSE_SAMPLES)
    pos = np.stack([np.interp(s, knots, waypoints[:, k]) for k in range(3)], axis=1)
    u = np.clip(s / knots[-2], 0.0, 1.0)
    ease = u * u * (3 - 2 * u)
    quat = _slerp(lay.canonical_quat(start[3:]), lay.canonical_quat(goal[3:]), ease)
    tilt = lay.quat_from_rotvec(np.sin(np.pi * u)[:, None] * tilt_rotvec[None, :])
    return np.concatenate([pos, lay.canonical_quat(lay.quat_mul(tilt, quat))], axis=1)


def pick_frames(poses: FloatArray, spacing_m: float = FRAME_SPACING_M) -> IntArray:
    """Indices into dense `poses` (N, 7): the first, one per `spacing_m` of keypoint travel, the last."""
    kp = lay.keypoints(poses).reshape(len(poses), 3, 3)
    step = np.max(np.linalg.norm(np.diff(kp, axis=0), axis=2), axis=1)
    travel = np.concatenate([[0.0], np.cumsum(step)])
    marks = np.arange(spacing_m, travel[-1], spacing_m)
    idx = np.searchsorted(travel, marks)
    if len(idx) and travel[-1] - travel[idx[-1]] < 0.3 * spacing_m:
        idx = idx[:-1]  # too close to the goal frame to be a separate sub-goal
    picked: IntArray = np.unique(np.concatenate([[0], idx, [len(poses) - 1]]))
    return picked


def longest_run(mask: BoolArray) -> int:
    """The longest run of consecutive True values in a boolean mask."""
    best = run = 0
    for value in np.asarray(mask, dtype=bool):
        run = run + 1 if value else 0
        best = max(best, run)
    return best


def _phase_frames(rng: np.random.Generator, start: FloatArray, goal: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(frames (T, 7), apex (3,)) of one phase whose excursion satisfies the module's skip rule."""
    along = goal[:2] - start[:2]
    side = np.array([-along[1], along[0]]) / max(float(np.linalg.norm(along)), 1e-9)
    for _ in range(MAX_TRIES):
        xy = (start[:2] + goal[:2]) / 2 + side * rng.uniform(-APEX_LATERAL_M, APEX_LATERAL_M)
        apex = np.array([xy[0], xy[1], rng.uniform(*APEX_Z_RANGE)])
        angle = rng.uniform(0.0, 2 * np.pi)
        tilt = rng.uniform(-TILT_MAX_RAD, TILT_MAX_RAD) * np.array([np.cos(angle), np.sin(angle), 0.0])
        path = phase_path(start, goal, apex, tilt)
        frames = path[pick_frames(path)]
        frames[-1] = goal
        high = frames[:, 2] > lay.CARRIED_Z_MAX
        if lay.infeasible_frames(frames).any() and longest_run(high) <= MAX_SKIP:
            return frames, apex
    raise RuntimeError(f"no excursion from {start[:3]} met the skip rule in {MAX_TRIES} tries")


def record_furniture_demo_with_meta(seed: int) -> tuple[FloatArray, dict[str, Any]]:
    """One demonstration from its integer seed: (frames (T, 7) float32, meta); deterministic."""
    rng = np.random.default_rng(int(seed))
    start_a, start_b = lay.sample_start_poses(rng)
    goal_a = lay.A_TARGET_POSE.copy()
    frames_a, apex_a = _phase_frames(rng, start_a, goal_a)
    frames_b, apex_b = _phase_frames(rng, start_b, lay.b_target_pose(goal_a))
    frames = np.concatenate([frames_a, frames_b]).astype(np.float32)
    phase = np.concatenate([np.full(len(frames_a), 1), np.full(len(frames_b), 2)]).astype(np.int8)
    meta: dict[str, Any] = {
        "phase": phase,
        "phase2_start": len(frames_a),
        "part_a_start": start_a,
        "part_b_start": start_b,
        "apex_a_xyz": apex_a,
        "apex_b_xyz": apex_b,
        "num_infeasible": int(np.sum(lay.infeasible_frames(frames))),
    }
    return frames, meta
