"""The Baxter's Pick-and-place script (paper App. A.2) and its checks.

The block starts upright at the table centre with the open gripper above it. The Baxter lowers
its fingers around the block, closes them (a friction grasp: the pads squeeze the block's +-y
faces), lifts it to the first carry height, carries it in a C: out to the lateral milestone
(|y| >= 0.135 m, outside the Sawyer's reach of |y| <= 0.10 m), then in to the target (inside the
reach), and holds it there; at most `MAX_SKIP` consecutive frames are out of reach. Heights are
the block centre's height above the table top, sampled in `PICK_HEIGHT_RANGE` separately for the
milestone and the target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.demos.driver import PICK_INIT_QPOS, BaxterDriver
from silo.envs import geometry as geo

GRASP_SITE_Z = geo.BLOCK_REST_Z + 0.006
"""Grip-site height for closing the fingers: pads centred on the block, fingertips ~1 cm above
the table."""
PICK_PITCH_DEG = -12.0
"""The gripper keeps this forward pitch throughout (the right arm then reaches both milestones
with margin; the block is held at a constant pitch)."""
CARRY_SPEED_M = 0.015
"""Top carrying speed (m per control step)."""
MOVE_SPEED_M = 0.02
CLOSE_STEPS = 7
"""Control steps to close the gripper (0.2 of its range per step) and let the grasp settle."""
HOLD_STEPS = 6
"""Steps the block is held still at the target at the end."""
MILESTONE_TOL_M = 0.015
TARGET_TOL_M = 0.015
MAX_SKIP = 4
"""At most this many consecutive frames lie out of the Sawyer's reach (paper Sec. 4: "requires
to skip 1-4 states with the meta window size of 5"), so a feasible frame is always in the window."""
OUT_OF_REACH_MARGIN_M = 0.01
"""A frame counts as out of reach for `MAX_SKIP` when |y| > reach + this (conservative: frames up
to 2 cm beyond the box are feasible in principle, but only with the block pressed to its edge)."""


def sample_task(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Milestone and target block-centre positions (world xyz, m)."""
    side = 1.0 if rng.uniform() < 0.5 else -1.0
    milestone = np.array(
        [
            rng.uniform(*geo.PICK_MILESTONE_X_RANGE),
            side * rng.uniform(*geo.PICK_MILESTONE_ABS_Y_RANGE),
            geo.TABLE_TOP_Z + rng.uniform(*geo.PICK_HEIGHT_RANGE),
        ]
    )
    target = np.array(
        [
            rng.uniform(*geo.PICK_TARGET_X_RANGE),
            rng.uniform(*geo.PICK_TARGET_Y_RANGE),
            geo.TABLE_TOP_Z + rng.uniform(*geo.PICK_HEIGHT_RANGE),
        ]
    )
    return milestone, target


def _carry(driver: BaxterDriver, block_goal: FloatArray, max_steps: int, tol_m: float = 0.003) -> bool:
    """Glide the held block's centre to `block_goal` (the site's goal follows how the block sits
    in the grasp right now, so a slip is corrected too)."""

    def site_goal() -> FloatArray:
        return block_goal - (driver.block_pose()[:3] - driver.site_pos())

    return driver.glide_to(site_goal, 1.0, CARRY_SPEED_M, tol_m=tol_m, max_steps=max_steps, settle=tol_m < 0.005)


def run(driver: BaxterDriver, rng: np.random.Generator) -> dict[str, Any]:
    """One scripted pick-and-place episode on `driver`; returns the sampled task."""
    milestone, target = sample_task(rng)
    start = np.array([0.0, 0.0, geo.BLOCK_REST_Z])
    driver.reset(start, "right", PICK_INIT_QPOS)
    driver.pitch_override_deg = PICK_PITCH_DEG
    driver.move_to(np.array([0.0, 0.0, GRASP_SITE_Z]), -1.0, MOVE_SPEED_M, tol_m=0.003, max_steps=20)
    driver.hold(CLOSE_STEPS, 1.0)
    lift = np.array([0.0, 0.0, milestone[2]])
    _carry(driver, lift, max_steps=20, tol_m=0.015)  # a waypoint: on without stopping
    _carry(driver, milestone, max_steps=50)
    driver.mark()
    _carry(driver, target, max_steps=50)
    driver.hold(HOLD_STEPS, 1.0)
    return {"milestone_xyz": milestone, "target_xyz": target}


def longest_out_of_reach_run(
    frames: FloatArray, reach_y: float = geo.PICK_REACH_Y_DEFAULT, margin_m: float = OUT_OF_REACH_MARGIN_M
) -> int:
    """The most consecutive frames (T, >= 2) with |y| > reach_y + margin_m (0 if none)."""
    out = np.abs(np.asarray(frames)[:, 1]) > reach_y + margin_m
    runs = np.diff(np.flatnonzero(np.concatenate([[True], ~out, [True]]))) - 1
    return int(runs.max())


def check(frames: FloatArray, meta: dict[str, Any]) -> str | None:
    """None if the pick-and-place demonstration is usable, else what is wrong with it."""
    if len(frames) < 4:
        return f"only {len(frames)} frames"
    low, high = geo.pick_reach_box()
    inside = np.all((frames[:, :3] >= low) & (frames[:, :3] <= high), axis=1)
    if inside.all():
        return "no frame outside the Sawyer's reach box"
    if not inside[-1]:
        return "the last frame is outside the Sawyer's reach box"
    longest = longest_out_of_reach_run(frames, high[1])
    if longest > MAX_SKIP:
        return f"{longest} consecutive frames out of reach (at most {MAX_SKIP})"
    near_milestone = float(np.min(np.linalg.norm(frames[:, :3] - meta["milestone_xyz"], axis=1)))
    if near_milestone > MILESTONE_TOL_M:
        return f"passed {near_milestone:.3f} m from the milestone"
    miss = float(np.linalg.norm(frames[-1, :3] - meta["target_xyz"]))
    if miss > TARGET_TOL_M:
        return f"ended {miss:.3f} m from the target"
    # Held throughout: once lifted, the block never drops back towards the table.
    lifted = np.nonzero(frames[:, 2] > geo.BLOCK_REST_Z + 0.03)[0]
    if len(lifted) == 0 or np.any(frames[lifted[0] :, 2] < geo.BLOCK_REST_Z + 0.03):
        return "the block was dropped"
    return None
