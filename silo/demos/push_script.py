"""The Baxter's Obstacle-push script (paper App. A.1) and its checks.

The block starts in the 2 cm disc at the table centre; the goal is sampled in the goal box
ahead. The Baxter pushes with its closed fingers' pair face (about 3 cm wide), the fingers' lowest
point `FINGER_CLEARANCE_M` above the table so the cube is pushed low and does not tip, in three
straight legs, each a closed-loop push along a line:

1. straight ahead (+x) from the start until the block centre is at `FIRST_PUSH_X_M` (just past
   the far face of the learner's obstacle, x = 0.18, or 1.2 cm short of the goal's x): the block
   crosses the obstacle's square;
2. sideways (+-y) to the goal's y, at that x (outside the obstacle's square);
3. ahead (+x) to the goal.

Between legs the Baxter backs off, lifts its fingers over the block, turns them to face the new
direction and lowers them behind it. Axis-aligned legs keep the face square to the push; the arm
on the side the sideways push starts from does the episode (`arm_for`), which keeps its reach,
and so the gripper's forward pitch, moderate.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from silo.arrays import BoolArray, FloatArray
from silo.demos.driver import PUSH_INIT_QPOS, BaxterDriver
from silo.envs import geometry as geo

FIRST_PUSH_X_M = 0.21
"""The straight push ends with the block centre here (the obstacle's square spans x 0.14-0.18;
block and obstacle squares overlap while the block centre is within x 0.12-0.20), so that the
sideways leg runs clear of the obstacle and it hides only the 3-4 frames of the straight leg."""
FINGER_CLEARANCE_M = 0.01
"""The fingers' lowest point stays this far above the table while pushing."""
LIFT_CLEARANCE_M = 0.06
"""... and this far while passing over the block (2 cm above its top)."""
CONTACT_OFFSET_M = 0.028
"""Initial guess of block centre minus grip site along the push (re-estimated while pushing)."""
PUSH_SPEED_M = 0.01
"""The pusher's command advances at most this far per control step (m)."""
MAX_LEAD_M = 0.03
"""How far ahead of the contact point the pusher's command may run (the grip site trails its
command by ~2 cm while pushing)."""
MOVE_SPEED_M = 0.03
"""Commanded speed per step for free moves."""
GOAL_TOL_M = 0.015
"""A demonstration must end with the block this close to its goal (xy)."""
_STOP_M = 0.003
_SKIP_LEG_M = 0.006
_STEER_GAIN = 0.8
_MAX_STEER_M = 0.008
_SPIN_MARGIN_DEG = 20.0
_LAG_STEPS = 3.0
_COAST_STEPS = 1.3
_DECEL = 0.2
SIDEWAYS_BACK_M = 0.006
"""On sideways legs the grip site pushes this far behind (-x) the block's centre. The fingertips
lean forward with the gripper's pitch; centred, the fingers turn the block by 12-16 degrees over
a sideways leg, and squaring it up in the next leg then shifts it ~1 cm sideways. This offset
(tried from -8 to 8 mm) keeps the turn to a few degrees."""


def sample_task(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Block start (xyz, uniform in the start disc) and goal (xy, uniform in the goal box)."""
    r = geo.PUSH_START_RADIUS_M * np.sqrt(rng.uniform())
    theta = rng.uniform(0.0, 2.0 * np.pi)
    start = np.array([r * np.cos(theta), r * np.sin(theta), geo.BLOCK_REST_Z])
    goal = np.array([rng.uniform(*geo.PUSH_GOAL_X_RANGE), rng.uniform(*geo.PUSH_GOAL_Y_RANGE)])
    return start, goal


def arm_for(start_xy: FloatArray, goal_xy: FloatArray) -> str:
    """The sideways leg pushes from the side away from the goal's y: the right arm pushes
    towards +y, the left towards -y."""
    return "right" if goal_xy[1] >= start_xy[1] else "left"


def _at(xy: FloatArray, z: float) -> FloatArray:
    return np.array([xy[0], xy[1], z])


def _site_z(driver: BaxterDriver, xy: FloatArray, clearance_m: float) -> float:
    """Grip-site height putting the fingers `clearance_m` above the table with the command at xy."""
    drop = driver.finger_drop_m(driver.pitch_at(xy), driver.spin_target_deg)
    return geo.TABLE_TOP_Z + clearance_m + drop


def _spin_for_face(driver: BaxterDriver, xy: FloatArray, face_angle: float) -> float:
    """The spin (degrees) turning the fingers' pair face to the horizontal angle `face_angle`
    (radians) with the command at xy.

    The front face of a gripper pitched by p and spun by s looks along (cos p cos s, -sin s), so
    tan s = -tan(angle) cos p; the back face (s + 180) pushes just as well, and is used where
    the front one would need more wrist roll than the arm has (w2 reaches its limit for right-arm
    spins below about -25 degrees, and mirror-wise for the left arm).
    """
    pitch = np.radians(driver.pitch_at(xy))
    spin = float(np.degrees(np.arctan2(-np.sin(face_angle) * np.cos(pitch), np.cos(face_angle))))
    low = -_SPIN_MARGIN_DEG if driver.arm == "right" else _SPIN_MARGIN_DEG - 180.0
    return (spin - low) % 180.0 + low


def _reposition(driver: BaxterDriver, direction: FloatArray) -> None:
    """Back off the block, lift over it, face `direction` and lower the fingers behind it."""
    block = driver.block_pose()[:2]
    here = driver.site_pos()[:2]
    away = here - block
    away = away / max(float(np.linalg.norm(away)), 1e-6)
    back = here + 0.02 * away
    driver.move_to(_at(back, _site_z(driver, back, LIFT_CLEARANCE_M)), 1.0, MOVE_SPEED_M, tol_m=0.015, max_steps=10)
    behind = block - (CONTACT_OFFSET_M + 0.035) * direction
    driver.spin_target_deg = _spin_for_face(driver, behind, float(np.arctan2(direction[1], direction[0])))
    driver.move_to(_at(behind, _site_z(driver, behind, LIFT_CLEARANCE_M)), 1.0, MOVE_SPEED_M, tol_m=0.02, max_steps=30)
    for _ in range(20):  # finish turning before the fingers go down
        if driver.spin_settled():
            break
        driver.step(driver.command, 1.0, 0.0)
    driver.move_to(
        _at(behind, _site_z(driver, behind, FINGER_CLEARANCE_M)), 1.0, MOVE_SPEED_M, tol_m=0.008, max_steps=15
    )


def _side_offset(direction: FloatArray) -> float:
    """Where across a leg to push: `SIDEWAYS_BACK_M` behind (-x) the block's centre on sideways
    legs, at the centre otherwise (in the leg's `across` coordinate)."""
    across_x = -float(direction[1])
    return -SIDEWAYS_BACK_M * across_x if abs(across_x) > 0.5 else 0.0


def _push_line(
    driver: BaxterDriver, point: FloatArray, direction: FloatArray, steer: bool = False, max_steps: int = 70
) -> None:
    """Push the block along the line through `point` with unit `direction` until its centre
    reaches `point`.

    Closed loop: the fingers' face stays square to `direction` (spin 0 or +-90 degrees keeps
    both fingers touching the block) and centred on the block, so that it does not turn: a
    turned block would slide sideways when the next leg's face squares it up again. Only with
    `steer` (the last leg) is it steered back onto the line, by pushing off its centre on the
    side it has drifted to (which, as the face squares it up, moves it back). The pusher is
    commanded `_LAG_STEPS` steps' travel ahead of where its grip site is (the OSC trails its
    command by about that) at a speed that falls with the distance left (to the contact, then
    to the end), and no more than
    `MAX_LEAD_M` ahead of the contact point; it stops when the block would coast the rest of the
    way (`_COAST_STEPS` steps at its current speed).
    """
    across = np.array([-direction[1], direction[0]])
    angle = float(np.arctan2(direction[1], direction[0]))
    offset = CONTACT_OFFSET_M
    prev = driver.block_pose()[:2]
    for _ in range(max_steps):
        block = driver.block_pose()[:2]
        remaining = float((point - block) @ direction)
        if remaining < _STOP_M + _COAST_STEPS * float((block - prev) @ direction):
            break  # it coasts the rest of the way
        if np.linalg.norm(block - prev) > 0.002:  # pushing: the site is in contact
            offset = float(np.clip(0.7 * offset + 0.3 * float((block - driver.site_pos()[:2]) @ direction), 0.02, 0.04))
        prev = block
        drift = float((block - point) @ across)
        side = float(block @ across) + _side_offset(direction)
        if steer:
            side -= float(np.clip(_STEER_GAIN * drift, -_MAX_STEER_M, _MAX_STEER_M))
        site_along = float(driver.site_pos()[:2] @ direction)
        gap = max(0.0, float(block @ direction) - offset - site_along)  # still to go before contact
        speed = float(np.clip(_DECEL * (remaining + gap), 0.0015, PUSH_SPEED_M))
        along = min(site_along + _LAG_STEPS * speed, float(block @ direction) - offset + MAX_LEAD_M)
        target = along * direction + side * across
        driver.spin_target_deg = _spin_for_face(driver, target, angle)
        driver.step(_at(target, _site_z(driver, target, FINGER_CLEARANCE_M)), 1.0, PUSH_SPEED_M + 0.01)
    driver.hold_here(2, 1.0)


def run(driver: BaxterDriver, rng: np.random.Generator) -> dict[str, Any]:
    """One scripted push episode on `driver`; returns the sampled task."""
    start, goal = sample_task(rng)
    driver.reset(start, arm_for(start[:2], goal), PUSH_INIT_QPOS)
    driver.hold(3, 1.0)  # close the fingers
    ahead = np.array([1.0, 0.0])
    behind = start[:2] - (CONTACT_OFFSET_M + 0.035) * ahead
    driver.move_to(
        _at(behind, _site_z(driver, behind, FINGER_CLEARANCE_M)), 1.0, MOVE_SPEED_M, tol_m=0.005, max_steps=20
    )
    stop_x = min(FIRST_PUSH_X_M, float(goal[0]) - 0.012)
    _push_line(driver, np.array([stop_x, start[1]]), ahead)
    block = driver.block_pose()[:2]
    if abs(goal[1] - block[1]) > _SKIP_LEG_M:
        side = np.array([0.0, float(np.sign(goal[1] - block[1]))])
        _reposition(driver, side)
        _push_line(driver, np.array([block[0], goal[1]]), side)
    block = driver.block_pose()[:2]
    if goal[0] - block[0] > _SKIP_LEG_M:
        _reposition(driver, ahead)
        _push_line(driver, goal, ahead, steer=True)
    return {"start_xyz": start, "goal_xy": goal}


MAX_HIDDEN_RUN = 4
"""At most this many consecutive frames may overlap the obstacle: SILO's meta policy picks its
next sub-goal among the next 5 frames, so it can skip at most 4 unreachable ones."""


def obstacle_overlaps(frames: FloatArray) -> BoolArray:
    """Per frame, whether the block's square overlaps the obstacle's square (axis-aligned, xy)."""
    centre = geo.push_obstacle_center()[:2]
    reach = geo.BLOCK_HALF_SIZE[:2] + geo.OBSTACLE_HALF_SIZE[:2]
    return np.asarray(np.all(np.abs(np.asarray(frames)[:, :2] - centre) < reach, axis=1), dtype=np.bool_)


def footprint_overlap(frames: FloatArray) -> bool:
    """Whether some frame's block square overlaps the obstacle's square."""
    return bool(obstacle_overlaps(frames).any())


def longest_run(flags: BoolArray) -> int:
    """The longest run of consecutive True values."""
    best = run = 0
    for flag in flags:
        run = run + 1 if flag else 0
        best = max(best, run)
    return best


def upright(quat_wxyz: FloatArray, max_tilt_deg: float = 10.0) -> bool:
    """Whether the block's z axis is within `max_tilt_deg` of vertical."""
    _, x, y, _ = (float(v) for v in quat_wxyz)
    return bool(1.0 - 2.0 * (x * x + y * y) > np.cos(np.radians(max_tilt_deg)))


def check(frames: FloatArray, meta: dict[str, Any]) -> str | None:
    """None if the push demonstration is usable, else what is wrong with it."""
    if len(frames) < 4:
        return f"only {len(frames)} frames"
    hidden = obstacle_overlaps(frames)
    if not hidden.any():
        return "the block's path misses the obstacle footprint"
    if longest_run(hidden) > MAX_HIDDEN_RUN:
        return f"{longest_run(hidden)} consecutive frames overlap the obstacle (at most {MAX_HIDDEN_RUN})"
    miss = float(np.linalg.norm(frames[-1, :2] - meta["goal_xy"]))
    if miss > GOAL_TOL_M:
        return f"ended {miss:.3f} m from the goal"
    if not all(upright(q) for q in frames[:, 3:]):
        return "the block tipped over"
    if np.any(np.abs(frames[:, 2] - geo.BLOCK_REST_Z) > 0.01):
        return "the block left the table surface"
    return None
