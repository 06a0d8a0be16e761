"""Task geometry in world metres, shared by the learner's tasks and the demonstrators.

One place for the numbers of paper App. A.1-A.2 as this implementation reads them, so that the
Sawyer tasks (`silo.envs.tasks`) and the Baxter demonstrations (`silo.demos.baxter`) cannot
disagree. Frame: table centre at (0, 0), table top at `TABLE_TOP_Z`, +x ahead of the robot,
+y to its left. "Height" means the block centre's height above the table top.
"""

from __future__ import annotations

import numpy as np

from silo.arrays import FloatArray
from silo.envs.scene import BLOCK_HALF_SIZE, OBSTACLE_HALF_SIZE, TABLE_TOP_Z

__all__ = [
    "BLOCK_HALF_SIZE",
    "BLOCK_REST_Z",
    "DEMO_FRAME_SPACING_M",
    "OBSTACLE_HALF_SIZE",
    "PICK_HEIGHT_RANGE",
    "PICK_MILESTONE_ABS_Y_RANGE",
    "PICK_MILESTONE_X_RANGE",
    "PICK_REACH_Y_DEFAULT",
    "PICK_REACH_Y_SHORT",
    "PICK_TARGET_X_RANGE",
    "PICK_TARGET_Y_RANGE",
    "PUSH_GOAL_CENTER_XY",
    "PUSH_GOAL_X_RANGE",
    "PUSH_GOAL_Y_RANGE",
    "PUSH_OBSTACLE_AHEAD_M",
    "PUSH_START_RADIUS_M",
    "SUBGOAL_THRESHOLD_M",
    "TABLE_TOP_Z",
    "obstacle_frame_class",
    "pick_reach_box",
    "push_obstacle_center",
]

BLOCK_REST_Z = TABLE_TOP_Z + float(BLOCK_HALF_SIZE[2])
"""World z of the block centre resting on the table."""

SUBGOAL_THRESHOLD_M = 0.02
"""A sub-goal is reached when the block is within 2 cm of the demo frame (paper Sec. 4)."""

DEMO_FRAME_SPACING_M = 0.025
"""Demonstrations keep one frame per 2.5 cm of block travel (the demonstrator's own pace is
irrelevant to the learner): the obstacle then hides 2-4 consecutive frames, which a meta window
of 5 can skip, as the paper's tasks need."""

# --- Obstacle push (App. A.1) -------------------------------------------------------------
PUSH_START_RADIUS_M = 0.02
"""The block starts uniformly in a 2 cm-radius disc around the table centre."""
PUSH_OBSTACLE_AHEAD_M = 0.16
"""The obstacle's centre is 0.16 m ahead (+x) of the table centre (the block's mean start)."""
PUSH_GOAL_CENTER_XY = (0.25, 0.0)
PUSH_GOAL_X_RANGE = (0.22, 0.30)
"""Goal x: around 0.25, kept past the obstacle (whose far face is at x = 0.18) so that the goal
itself is always reachable."""
PUSH_GOAL_Y_RANGE = (-0.10, 0.10)
"""Goal y: 0 with the paper's randomness of 0.1."""


def push_obstacle_center() -> FloatArray:
    """World xyz of the obstacle's centre (it rests on the table)."""
    return np.array([PUSH_OBSTACLE_AHEAD_M, 0.0, TABLE_TOP_Z + float(OBSTACLE_HALF_SIZE[2])])


# --- Pick-and-place (App. A.2) ------------------------------------------------------------
PICK_HEIGHT_RANGE = (0.06, 0.07)
"""Both milestones hold the block 6-7 cm above the table top."""
PICK_MILESTONE_ABS_Y_RANGE = (0.135, 0.15)
"""The lateral milestone, to the left or right (the paper's |x| > 0.14): at least 3.1 cm beyond
what the held block's centre can reach (|y| <= ~0.104 m), so never within the 2 cm threshold.
Demonstrations v1 used (0.15, 0.18): 40% of the held-out ones then held 5-6 consecutive frames
out of reach, more than a meta window of 5 can step over (`pick_script.check` now bounds it)."""
PICK_MILESTONE_X_RANGE = (0.0, 0.04)
PICK_TARGET_Y_RANGE = (-0.05, 0.05)
"""The final target area, lateral coordinate U(-0.05, 0.05) (the paper's x)."""
PICK_TARGET_X_RANGE = (0.06, 0.10)
PICK_REACH_Y_DEFAULT = 0.10
"""The Sawyer's lateral reach |y| <= 0.10 m (the paper's red planes): the milestone is >= 3.5 cm
outside it, more than the 2 cm threshold, while the target area is inside."""
PICK_REACH_Y_SHORT = 0.06
"""The reduced reach of `silo/PickAndPlaceShortReach-v1` (the paper's window ablation, Sec. 4.4):
the same demonstrations then hold 5-8 consecutive frames out of reach (1-4 at the default), while
every final frame (|y| <= 0.05 m) stays inside."""


def pick_reach_box(reach_y: float = PICK_REACH_Y_DEFAULT) -> tuple[FloatArray, FloatArray]:
    """The box (low xyz, high xyz) the Sawyer's gripper is held in for Pick-and-place."""
    low = np.array([-0.20, -reach_y, TABLE_TOP_Z])
    high = np.array([0.20, reach_y, TABLE_TOP_Z + 0.25])
    return low, high


def obstacle_frame_class(
    goal_xy: FloatArray, obstacle_xy: FloatArray, obstacle_half_xy: FloatArray, threshold_m: float
) -> str:
    """Where a push sub-goal puts the block relative to the obstacle (xy, axis-aligned squares).

    - "infeasible": the block's square would overlap the obstacle's so deeply that no
      collision-free block centre lies within `threshold_m` of the sub-goal;
    - "behind": feasible, past the obstacle's centre in x and in line with it in y (the squares
      would overlap in y): reaching it takes the way round the obstacle and back behind it;
    - "clear": every other sub-goal.

    Metres throughout; the block's half size is `BLOCK_HALF_SIZE`.
    """
    reach = np.asarray(obstacle_half_xy, dtype=float) + BLOCK_HALF_SIZE[:2]
    goal = np.asarray(goal_xy, dtype=float)
    d = np.abs(goal - np.asarray(obstacle_xy, dtype=float))
    if np.all(d < reach) and float(np.min(reach - d)) > threshold_m:
        return "infeasible"  # the nearest collision-free centre is min(reach - d) away
    return "behind" if goal[0] > obstacle_xy[0] and d[1] < reach[1] else "clear"
