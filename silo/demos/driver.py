"""A Baxter in the shared `TableScene`, driven to commanded gripper poses.

The demonstrators (`silo.demos.push_script`, `silo.demos.pick_script`) script one Baxter
gripper as straight-line moves; this module turns those into controller actions and physics
steps, so the block is moved only by contact with, or a friction grasp between, the fingers.

How the Baxter is set up (found once offline with a collision-aware inverse kinematics search
and checked in simulation):

* One arm works per episode (`arm`, "right" or "left"); the other is parked swung out to its
  side (`PARKED_LEFT_QPOS`, or its mirror image) and held still with zero actions. The left arm's
  joint angles mirror the right's (`mirror_qpos`), so one set of start poses serves both.
* The table centre is 0.66 m ahead of the Baxter's base; beyond ~0.74 m from the working
  shoulder a vertical gripper no longer reaches the table, so the gripper is pitched forward
  about world y by `gripper_pitch_deg(xy, arm)` (0 within 0.70 m, up to 50 degrees at 0.87 m).
  The pitch axis is the fingers' closing axis, so the finger pads stay parallel to the block's
  faces; the scripts may also spin the gripper about its own axis (`spin_target_deg`).
* The Baxter model's collision cylinder at each upper arm's roll joint (`e0`) lies against the
  convex hull of the torso mesh in most reaching poses (only 6 mm apart even in robosuite's
  default pose); contact there throws the arm off its target, so both `e0` cylinders have their
  collisions disabled. They are at the shoulders, never near the table or block.
* robosuite's OSC_POSITION controller has no orientation input. After each reset its goals are
  re-expressed in the arm's base frame (robosuite 1.5.2's `reset_goal` leaves them in world
  coordinates) and switched to the "desired" update mode, and the orientation goal is set
  directly each step: full pose control. The nullspace target is the reset joint configuration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from silo.arrays import FloatArray
from silo.envs.scene import TableScene

__all__ = [
    "PARKED_LEFT_QPOS",
    "PICK_INIT_QPOS",
    "PUSH_INIT_QPOS",
    "BaxterDriver",
    "gripper_pitch_deg",
    "gripper_rotation",
    "mirror_qpos",
]

PARKED_LEFT_QPOS = np.array([0.5, -0.636, -0.114, 1.432, -0.735, 1.205, 0.269])
"""Idle left arm (s0, s1, e0, e1, w0, w1, w2): robosuite's default with s0 swung out to 0.5 rad,
gripper near world (-0.17, 0.72, 0.99)."""
PUSH_INIT_QPOS = np.array([0.7537, -0.4845, 0.6935, 1.6744, -0.9637, 0.7598, -1.9971])
"""Right arm start for Obstacle push: vertical gripper, grip site at world (-0.075, 0, 0.83),
behind the block (mirror it for the left arm)."""
PICK_INIT_QPOS = np.array([0.502, -0.1415, 1.2565, 1.4318, -1.3797, 1.2833, -2.0434])
"""Right arm start for Pick-and-place: vertical gripper, grip site at world (0, 0, 0.90), above
the block."""
SHOULDER_XY = np.array([-0.53, -0.25])
"""Right arm's reach centre (world xy, m) for the pitch schedule; the left's is mirrored."""

_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
_DISABLED_COLLISION_GEOMS = ("robot0_right_e0_collision", "robot0_left_e0_collision")
_PITCH_RATE_DEG = 1.5
_LAG_STEPS = 3.0
_SPIN_RATE_DEG = 12.0
_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Right grip-site axes (columns) for a vertical gripper: closing axis x along world y,
approach axis z down."""
_Y_FLIP = np.diag([1.0, -1.0, 1.0])
_HALF_TURN = np.diag([-1.0, -1.0, 1.0])


def mirror_qpos(qpos: FloatArray) -> FloatArray:
    """The other arm's joint angles for the mirror-image (y -> -y) pose."""
    mirrored: FloatArray = np.asarray(qpos, dtype=float) * _MIRROR
    return mirrored


def gripper_pitch_deg(xy: FloatArray, arm: str = "right") -> float:
    """Forward pitch (degrees, negative = fingertips ahead) the `arm` gripper uses at world xy.

    Zero within 0.70 m of the shoulder, then 2.9 degrees per cm (the least pitch that reaches
    the table there, found by inverse kinematics, plus ~10 degrees), at most 50.
    """
    shoulder = SHOULDER_XY if arm == "right" else SHOULDER_XY * np.array([1.0, -1.0])
    dist = float(np.linalg.norm(np.asarray(xy, dtype=float)[:2] - shoulder))
    return -float(np.clip(290.0 * (dist - 0.70), 0.0, 50.0))


def gripper_rotation(pitch_deg: float, spin_deg: float = 0.0, arm: str = "right") -> FloatArray:
    """World rotation (3x3) of the `arm` grip site: spun by `spin_deg` about its approach axis,
    then pitched by `pitch_deg` about world y.

    The closed fingers' pair face then points horizontally along (cos p cos s, -sin s) for either
    arm (spin 0: the face looks along +x, the fingers close along world y).
    """
    a, b = np.radians(pitch_deg), np.radians(spin_deg if arm == "right" else -spin_deg)
    rot_y = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    rot_z = np.array([[np.cos(b), -np.sin(b), 0.0], [np.sin(b), np.cos(b), 0.0], [0.0, 0.0, 1.0]])
    rot: FloatArray = rot_y @ _DOWN @ rot_z
    return rot if arm == "right" else _Y_FLIP @ rot @ _Y_FLIP @ _HALF_TURN


class BaxterDriver:
    """One Baxter `TableScene` (no obstacle) and the working gripper's commanded pose.

    `reset` places the block and the arms; each `step` moves the commanded grip-site position at
    most `max_step_m` towards a target, turns the pitch and spin a little towards theirs, sets
    the gripper and runs one 20 Hz control step, appending the block pose to `trace`. The grip
    site trails the command by about three steps' travel.
    """

    def __init__(self) -> None:
        self.env = TableScene(robot="Baxter", obstacle_center_xy=None)
        self.arm = "right"
        self._cmd = np.zeros(3)
        self._pitch_deg = 0.0
        self._spin_deg = 0.0
        self.spin_target_deg = 0.0
        """Where `step` turns the gripper's spin to (at most `_SPIN_RATE_DEG` a step); 0 after reset."""
        self.pitch_override_deg: float | None = None
        """A fixed pitch instead of `gripper_pitch_deg` (None after reset)."""
        self.trace: list[FloatArray] = []
        self.anchors: list[int] = []
        """Indices into `trace` that the keyframes must keep (see `mark`)."""

    @property
    def _robot(self) -> Any:  # robosuite's robot object (untyped)
        return self.env.robots[0]

    @property
    def _ctrl(self) -> Any:
        return self._robot.part_controllers[self.arm]

    def reset(self, block_xyz: FloatArray, arm: str, right_qpos: FloatArray) -> None:
        """Start an episode: block upright at `block_xyz` (world m); `arm` works, starting from
        `right_qpos` (mirrored for the left arm), the other arm is parked."""
        self.arm = arm
        work = np.asarray(right_qpos, dtype=float) if arm == "right" else mirror_qpos(right_qpos)
        right, left = (work, mirror_qpos(PARKED_LEFT_QPOS)) if arm == "right" else (mirror_qpos(PARKED_LEFT_QPOS), work)
        robot = self._robot
        robot.init_qpos = np.concatenate([right, left])
        self.env.set_block_init(np.asarray(block_xyz, dtype=float))
        self.env.reset()
        model = self.env.sim.model
        for name in _DISABLED_COLLISION_GEOMS:  # (re-)applied: a hard reset would rebuild the model
            gid = model.geom_name2id(name)
            model.geom_contype[gid] = 0
            model.geom_conaffinity[gid] = 0
        for name, qpos in (("right", right), ("left", left)):
            ctrl = robot.part_controllers[name]
            ctrl.update_initial_joints(qpos)  # nullspace target; resets the goals
            ctrl.goal_pos = ctrl.origin_ori.T @ (ctrl.ref_pos - ctrl.origin_pos)
            ctrl.goal_ori = ctrl.origin_ori.T @ ctrl.ref_ori_mat
            ctrl.set_goal_update_mode("desired")
        self._site_id = model.site_name2id(f"gripper0_{arm}_grip_site")
        self._finger_geoms = [
            g
            for g in range(model.ngeom)
            if model.geom_type[g] == 6  # boxes: the finger and fingertip collision geoms
            and model.body_id2name(model.geom_bodyid[g]).startswith(f"gripper0_{arm}_")
            and "finger" in model.body_id2name(model.geom_bodyid[g])
            and model.geom_contype[g] + model.geom_conaffinity[g] > 0
        ]
        self._cmd = self.site_pos()
        self.pitch_override_deg = None
        self._pitch_deg = gripper_pitch_deg(self._cmd, arm)
        self._spin_deg = self.spin_target_deg = 0.0
        self.trace = [self.env.block_pose()]
        self.anchors = []

    def mark(self) -> None:
        """Make the latest trace frame a keyframe (e.g. the block held at a milestone)."""
        self.anchors.append(len(self.trace) - 1)

    # -- state --------------------------------------------------------------------------------
    def site_pos(self) -> FloatArray:
        """The working grip site's world position (m)."""
        return np.array(self.env.sim.data.site_xpos[self._site_id])

    def site_rot(self) -> FloatArray:
        """The working grip site's world rotation (3x3)."""
        return np.array(self.env.sim.data.site_xmat[self._site_id]).reshape(3, 3)

    def block_pose(self) -> FloatArray:
        """The block's world pose: xyz (m) + quaternion wxyz, shape (7,)."""
        return self.env.block_pose()

    @property
    def command(self) -> FloatArray:
        """The commanded grip-site position (world m)."""
        return self._cmd.copy()

    @property
    def pitch_deg(self) -> float:
        """The commanded gripper pitch (degrees)."""
        return self._pitch_deg

    def pitch_at(self, xy: FloatArray) -> float:
        """The pitch (degrees) `step` heads for with the command at world xy."""
        return gripper_pitch_deg(xy, self.arm) if self.pitch_override_deg is None else self.pitch_override_deg

    def spin_settled(self, tol_deg: float = 1.0) -> bool:
        """Whether the commanded spin has reached `spin_target_deg`."""
        return abs(self._spin_deg - self.spin_target_deg) < tol_deg

    def finger_drop_m(self, pitch_deg: float, spin_deg: float) -> float:
        """How far below the grip site the fingers' lowest point would be (m, >= 0) at
        `pitch_deg`/`spin_deg`, with the fingers opened or closed as they are now."""
        data, model = self.env.sim.data, self.env.sim.model
        site_p, site_r = self.site_pos(), self.site_rot()
        rot = gripper_rotation(pitch_deg, spin_deg, self.arm)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        lowest = 0.0
        for g in self._finger_geoms:
            axes = np.asarray(data.geom_xmat[g]).reshape(3, 3)
            corners = data.geom_xpos[g] + (signs * model.geom_size[g]) @ axes.T
            in_site = (corners - site_p) @ site_r  # corner coordinates in the site frame
            lowest = min(lowest, float(np.min(in_site @ rot[2])))
        return -lowest

    # -- motion -------------------------------------------------------------------------------
    def step(self, target_xyz: FloatArray, grip: float, max_step_m: float) -> None:
        """One control step: the command moves <= `max_step_m` towards `target_xyz`.

        `grip` is the gripper action (-1 opens, +1 closes, 0.2 of the range per step).
        """
        delta = np.asarray(target_xyz, dtype=float) - self._cmd
        dist = float(np.linalg.norm(delta))
        if dist > max_step_m:
            delta *= max_step_m / dist
        self._cmd = self._cmd + delta
        want = self.pitch_at(self._cmd)
        self._pitch_deg += float(np.clip(want - self._pitch_deg, -_PITCH_RATE_DEG, _PITCH_RATE_DEG))
        self._spin_deg += float(np.clip(self.spin_target_deg - self._spin_deg, -_SPIN_RATE_DEG, _SPIN_RATE_DEG))
        ctrl = self._ctrl
        ctrl.goal_ori = ctrl.origin_ori.T @ gripper_rotation(self._pitch_deg, self._spin_deg, self.arm)
        scale = np.asarray(ctrl.output_max[:3], dtype=float)
        action = np.zeros(self._robot.action_dim)
        # Composite-controller layout: right dxyz, left dxyz, right grip, left grip.
        first = 0 if self.arm == "right" else 3
        action[first : first + 3] = np.clip(ctrl.origin_ori.T @ delta / scale, -1.0, 1.0)
        action[6 if self.arm == "right" else 7] = grip
        self.env.step(action)
        self.trace.append(self.env.block_pose())

    def move_to(
        self, target_xyz: FloatArray, grip: float, max_step_m: float, tol_m: float = 0.004, max_steps: int = 80
    ) -> bool:
        """Step until the command is at `target_xyz` and the site within `tol_m` of it; returns
        whether that happened within `max_steps`. Fast; the arm may swing ~1 cm past."""
        target = np.asarray(target_xyz, dtype=float)
        for _ in range(max_steps):
            self.step(target, grip, max_step_m)
            if np.allclose(self._cmd, target) and np.linalg.norm(self.site_pos() - target) < tol_m:
                return True
        return False

    def glide_to(
        self,
        target_fn: Callable[[], FloatArray],
        grip: float,
        max_speed_m: float,
        tol_m: float = 0.003,
        max_steps: int = 80,
        settle: bool = True,
    ) -> bool:
        """Bring the grip site to `target_fn()` (re-evaluated each step) without overshoot.

        The arm under the OSC trails its command by ~3 steps' travel and carries its momentum
        on after the command stops, so the command is put only `_LAG_STEPS` steps' travel ahead
        of the site, at a speed that falls off with the distance left (a quarter of it per
        step, at most `max_speed_m`). Returns whether the site got within `tol_m` (and, with
        `settle`, came to rest: < 1 mm a step) within `max_steps`.
        """
        prev = self.site_pos()
        for _ in range(max_steps):
            site = self.site_pos()
            gap = np.asarray(target_fn(), dtype=float) - site
            dist = float(np.linalg.norm(gap))
            if dist < tol_m and (not settle or np.linalg.norm(site - prev) < 0.001):
                return True
            prev = site
            speed = min(max_speed_m, 0.25 * dist)
            goal = site + gap * min(1.0, _LAG_STEPS * speed / max(dist, 1e-9))
            self.step(goal, grip, 0.05)
        return False

    def hold(self, steps: int, grip: float) -> None:
        """Keep the command where it is for `steps` control steps."""
        for _ in range(steps):
            self.step(self._cmd, grip, 0.0)

    def hold_here(self, steps: int, grip: float) -> None:
        """Re-command the grip site where it is now (cancelling the OSC's lag), then hold."""
        self._cmd = self.site_pos()
        ctrl = self._ctrl
        ctrl.goal_pos = ctrl.origin_ori.T @ (self._cmd - ctrl.origin_pos)
        self.hold(steps, grip)
