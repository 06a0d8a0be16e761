"""Obstacle push (Real), simulated: a twin of the paper's real-robot push task (App. A.3-A.4).

The paper's fourth task has a real Sawyer push a box to where a human pushed it by hand, with
a 4 x 5 cm block glued on the table after the 32 demonstrations were recorded, in the way of
every one of them. This module rebuilds it on the robosuite scene of `silo.envs.scene` so that
the learning code can be run on it without the robot (`silo/ObstaclePushReal-v1`):

* Observation (7, float32), paper Table 3: the block's (x, y) (world m), sin and cos of its
  yaw theta, then the gripper's (x, y) (m) and its measured rotation about the vertical axis
  (rad; 0 = the downward pose `DOWNWARD_GRIPPER_MAT`).
* Action (3,) in [-1, 1]: (dx, dy) of the gripper, 5 cm of OSC target per unit as in the
  other tasks (about 2.9 cm of motion per step at full action), and dtheta: the yaw target is
  the gripper's measured yaw plus `YAW_STEP_RAD` per unit, clamped to +-`MAX_YAW_RAD` (the
  paper's 30 degrees). Both are relative to where the gripper is, so the observation is the
  whole state the action acts on. The OSC_POSE orientation target is the downward pose turned
  by the yaw target about world z; the wrist turns at most ~4.5 degrees per step (its 9 N m
  motor), so +-30 degrees takes about 7 steps.
* Episodes truncate after 30 steps. They *terminate* (a failure) when the block leaves the
  camera's workspace `WORKSPACE_X_RANGE` x `WORKSPACE_Y_RANGE` or drops below the table top,
  the paper's out-of-boundary termination. The env gives no reward; SILO's replay
  (`silo.replay.EpisodeReplay.sample`, max_len = `max_episode_steps`) charges the App. A.4
  penalty t_max - t_alive (plus the step's own -1) on the last step of a terminated episode.
  `info["t_max"]` and, on a terminating step, `info["early_termination_penalty"]` give the
  same numbers.
* `info["achieved_goal"]` is the block's world xyz (3,), the embedding of the demonstrations'
  frames (`goal_dim = 3`); a sub-goal counts as reached within `subgoal_threshold_m` (2.5 cm).

The control rate is `CONTROL_FREQ_HZ` = 10 Hz, not the simulated tasks' 20 Hz: a 30-step
episode must push the block 30 cm and around the obstacle (the real robot took ~4 s a step:
11,000 steps in 12 hours). `RealTwinScene` lists three changes to the shared scene's physics.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from silo.arrays import FloatArray
from silo.envs import geometry as geo
from silo.envs.scene import DOWNWARD_GRIPPER_MAT, TableScene
from silo.envs.tasks import _SawyerTask

__all__ = [
    "BLOCK_START_NOISE_M",
    "BLOCK_START_XY",
    "CONTROL_FREQ_HZ",
    "GOAL_AHEAD_JITTER_M",
    "GOAL_AHEAD_M",
    "GOAL_LATERAL_RANGE_M",
    "GRIPPER_BEHIND_M",
    "GRIPPER_CONTACT_M",
    "GRIPPER_TANGENT_NOISE_M",
    "MAX_YAW_RAD",
    "OBSTACLE_AHEAD_M",
    "OBSTACLE_HALF_SIZE",
    "PUSH_Z",
    "WORKSPACE_X_RANGE",
    "WORKSPACE_Y_RANGE",
    "YAW_STEP_RAD",
    "ObstaclePushRealEnv",
    "RealTwinScene",
    "obstacle_center",
    "sample_goal_xy",
]

CONTROL_FREQ_HZ = 10
"""Control steps per second (the simulated tasks run at 20 Hz)."""
BLOCK_START_XY = (-0.12, 0.0)
"""Where the box is placed at the start of every episode and demonstration ("a central position"),
12 cm toward the robot from the table centre so that the goals 30 cm ahead stay within the
Sawyer's comfortable reach."""
BLOCK_START_NOISE_M = 0.005
"""The learner's box is put back on its mark to within this radius (uniform in a disc)."""
GRIPPER_CONTACT_M = 0.025
"""Gripper site to block centre (along x) when the closed fingers touch the block's -x face."""
GRIPPER_BEHIND_M = 0.03
"""The gripper starts this far behind the box (gap between the fingers and its -x face, m)."""
GRIPPER_TANGENT_NOISE_M = 0.02
"""The gripper's start is offset sideways (y) by U(-0.02, 0.02) m, the paper's 2 cm of noise."""
OBSTACLE_AHEAD_M = 0.15
"""The obstacle's centre is 15 cm ahead (+x) of the box's start (paper App. A.3)."""
OBSTACLE_HALF_SIZE = np.array([0.02, 0.025, 0.025])
"""A 4 cm (along the push, x) by 5 cm (across it, y) obstacle, 5 cm tall: taller than the 4 cm
block, which climbs anything much lower in this scene (see `silo.envs.scene`)."""
GOAL_AHEAD_M = 0.30
"""Goals lie 30 cm ahead (+x) of the box's start (paper App. A.3) ..."""
GOAL_AHEAD_JITTER_M = 0.01
"""... to within U(-0.01, 0.01) m along the push (a hand-placed end point) ..."""
GOAL_LATERAL_RANGE_M = (-0.10, 0.10)
"""... and vary across it ("in the tangent direction"): goal y - start y ~ U(-0.10, 0.10) m."""
MAX_YAW_RAD = float(np.deg2rad(30.0))
"""The gripper's commanded rotation about the vertical axis stays within +-30 degrees."""
YAW_STEP_RAD = float(np.deg2rad(10.0))
"""A unit dtheta action asks for 10 degrees more yaw than the gripper has. Larger steps barely
turn it faster (the wrist's motor saturates) but let it drift more sideways while it turns: 1.4
cm over a 60-degree swing with 15 degrees, 6 mm with 10 (the OSC's position hold slips when a
joint torque saturates)."""
WORKSPACE_X_RANGE = (-0.22, 0.28)
"""The block's x must stay in this range (the tag camera's view); outside it the episode ends."""
WORKSPACE_Y_RANGE = (-0.20, 0.20)
"""The block's y must stay in this range; outside it the episode ends (terminated)."""
CONTACT_SOLREF = (0.004, 1.0)
"""MuJoCo solref (time constant s, damping ratio) of the block's and the obstacle's geoms: the
stiffest the 2 ms physics step allows (time constant >= 2 steps) ..."""
CONTACT_SOLIMP = (0.99, 0.999, 0.001)
"""... and their solimp (impedance 0.99-0.999 within 1 mm): near-rigid contacts."""
PUSH_Z = geo.TABLE_TOP_Z + 0.025
"""Gripper site height: fingertips about 1 cm above the table (as in `ObstaclePushEnv`)."""
REACH_LOW = np.array([-0.25, -0.25, PUSH_Z])
REACH_HIGH = np.array([0.30, 0.25, PUSH_Z])
"""The gripper's OSC target is held in [REACH_LOW, REACH_HIGH] (world m): wider than the
workspace across y, so the learner can push the block out of it (and learn not to)."""


def obstacle_center() -> FloatArray:
    """World xyz (m) of the obstacle's centre; it rests on the table."""
    return np.array(
        [BLOCK_START_XY[0] + OBSTACLE_AHEAD_M, BLOCK_START_XY[1], geo.TABLE_TOP_Z + float(OBSTACLE_HALF_SIZE[2])]
    )


def sample_goal_xy(rng: np.random.Generator) -> FloatArray:
    """A goal for the block centre (world xy, m), drawn from the ranges above."""
    ahead = GOAL_AHEAD_M + rng.uniform(-GOAL_AHEAD_JITTER_M, GOAL_AHEAD_JITTER_M)
    lateral = rng.uniform(*GOAL_LATERAL_RANGE_M)
    return np.array([BLOCK_START_XY[0] + ahead, BLOCK_START_XY[1] + lateral])


def _yaw_of(rot: FloatArray) -> float:
    """Rotation (rad) about world z of a 3x3 rotation's x axis (its heading in the xy plane)."""
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def _rot_z(yaw: float) -> FloatArray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class RealTwinScene(TableScene):
    """`TableScene` with the real task's obstacle (4 x 5 cm, 15 cm ahead of the box's start).

    Three edits to the MJCF before it is compiled, none of them made to the shared scene (the
    simulated tasks' physics stay as they are):

    * the obstacle's geoms are resized to `OBSTACLE_HALF_SIZE` and moved to `obstacle_center()`;
    * the block's and the obstacle's contacts get `CONTACT_SOLREF` and `CONTACT_SOLIMP`: with
      MuJoCo's soft defaults the arm squeezed the 13 g block 2.8 cm into the obstacle and 5 mm
      into the table; now it stops within 0.3 mm of flush, 0.1 mm into the table;
    * the contact between the Sawyer's first link and its base link is excluded. The base is
      welded to the world, so MuJoCo's parent filter keeps that contact, and its friction held
      joint 0 still (81 N m of constraint torque against the 80 N m motor): sideways moves
      were 3-5x slower than forward ones and curved. Without it both run at ~2.9 cm per step.
    """

    def __init__(self, **kwargs: Any) -> None:
        center = obstacle_center()
        super().__init__(obstacle_center_xy=(float(center[0]), float(center[1])), **kwargs)

    def _load_model(self) -> None:
        super()._load_model()
        obstacle = self.model.worldbody.find(f"./body[@name='{self.obstacle.root_body}']")
        obstacle.set("pos", _mjcf_vec(obstacle_center()))
        for geom in obstacle.iter("geom"):
            geom.set("size", _mjcf_vec(OBSTACLE_HALF_SIZE))
        for name in (self.block.root_body, self.obstacle.root_body):
            for geom in self.model.worldbody.find(f".//body[@name='{name}']").iter("geom"):
                geom.set("solref", _mjcf_vec(CONTACT_SOLREF))
                geom.set("solimp", _mjcf_vec(CONTACT_SOLIMP))
        prefix = self.robots[0].robot_model.naming_prefix
        exclude = ET.SubElement(self.model.contact, "exclude")
        exclude.set("body1", f"{prefix}right_arm_base_link")
        exclude.set("body2", f"{prefix}right_l0")


def _mjcf_vec(values: Any) -> str:
    return " ".join(f"{float(v):g}" for v in values)


class ObstaclePushRealEnv(_SawyerTask):
    """Push the box 30 cm to a goal past a 4 x 5 cm obstacle, rotating the gripper (App. A.3).

    See the module docstring for the observation, action, episode and termination contract.
    Class attributes `goal_dim`, `subgoal_threshold_m` and `max_episode_steps` tell the
    learning code the embedding size, the paper's 2.5 cm sub-goal threshold and t_max.
    """

    task_id = "obstacle-push-real"
    max_episode_steps = 30
    obs_dim = 7
    goal_dim = 3
    subgoal_threshold_m = 0.025
    PUSH_Z = PUSH_Z

    def __init__(self) -> None:
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        eef_start = np.array([BLOCK_START_XY[0] - GRIPPER_CONTACT_M - GRIPPER_BEHIND_M, BLOCK_START_XY[1], PUSH_Z])
        self._yaw_target = 0.0
        super().__init__(obstacle=True, eef_start=eef_start, reach=(REACH_LOW, REACH_HIGH))

    # -- scene and start pose ------------------------------------------------------------------
    def _make_scene(self, obstacle: bool) -> TableScene:
        return RealTwinScene(robot="Sawyer", control_orientation=True, control_freq=CONTROL_FREQ_HZ)

    def _sample_block_start(self, rng: np.random.Generator) -> FloatArray:
        r = BLOCK_START_NOISE_M * np.sqrt(rng.uniform())
        angle = rng.uniform(0, 2 * np.pi)
        return np.array(
            [BLOCK_START_XY[0] + r * np.cos(angle), BLOCK_START_XY[1] + r * np.sin(angle), geo.BLOCK_REST_Z]
        )

    def _place_gripper(self, target: FloatArray) -> None:
        """Move the arm (kinematically) so the gripper site is at `target`, pointing down.

        A few damped least-squares steps from the calibrated start pose, which is within 2 cm;
        raises if they do not converge to 0.1 mm.
        """
        model, data = self.scene.sim.model._model, self.scene.sim.data._data
        qpos_idx = np.asarray(self._robot._ref_joint_pos_indexes)
        dof_idx = np.asarray(self._robot._ref_joint_vel_indexes)
        jac_pos, jac_rot = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        error = np.full(6, np.inf)
        for _ in range(50):
            mujoco.mj_forward(model, data)
            error = np.concatenate([target - self._eef_pos(), self._orientation_error()])
            if np.linalg.norm(error) < 1e-4:
                break
            mujoco.mj_jacSite(model, data, jac_pos, jac_rot, self._site_id)
            jac = np.vstack([jac_pos, jac_rot])[:, dof_idx]
            data.qpos[qpos_idx] += jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), error)
        if np.linalg.norm(error) >= 1e-4:
            raise RuntimeError(f"{self.task_id}: cannot put the gripper at {target}")
        data.qvel[dof_idx] = 0.0
        mujoco.mj_forward(model, data)
        # The controllers cache the arm's state once per step: refresh it, or the first step
        # would steer back toward the calibrated pose (measured: half the offset, 9 mm).
        for controller in self._robot.composite_controller.part_controllers.values():
            controller.update(force=True)
            controller.reset_goal()

    # -- observation and action -------------------------------------------------------------
    def _gripper_yaw(self) -> float:
        """The gripper's rotation about world z relative to the downward pose (rad)."""
        current = np.asarray(self.scene.sim.data.site_xmat[self._site_id], dtype=float).reshape(3, 3)
        return _yaw_of(current @ DOWNWARD_GRIPPER_MAT.T)

    def _observe(self) -> FloatArray:
        pose = self.scene.block_pose()
        w, x, y, z = pose[3:]
        theta = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        eef = self._eef_pos()
        return np.array(
            [pose[0], pose[1], np.sin(theta), np.cos(theta), eef[0], eef[1], self._gripper_yaw()], dtype=np.float32
        )

    def _orientation_error(self) -> FloatArray:
        """Axis-angle (3,, rad, world) turning the gripper onto the downward pose turned by the yaw target."""
        current = np.asarray(self.scene.sim.data.site_xmat[self._site_id], dtype=float).reshape(3, 3)
        target = _rot_z(self._yaw_target) @ DOWNWARD_GRIPPER_MAT
        error_quat = np.empty(4)
        mujoco.mju_mat2Quat(error_quat, (target @ current.T).ravel())
        rotvec = np.empty(3)
        mujoco.mju_quat2Vel(rotvec, error_quat, 1.0)
        return rotvec

    def _move(self, action: FloatArray) -> tuple[FloatArray, float]:
        yaw = self._gripper_yaw() + float(action[2]) * YAW_STEP_RAD
        self._yaw_target = float(np.clip(yaw, -MAX_YAW_RAD, MAX_YAW_RAD))
        return np.array([action[0], action[1], 0.0]), 1.0

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        """Box on its mark, gripper `GRIPPER_BEHIND_M` behind it with sideways noise, pointing down."""
        super().reset(seed=seed, options=options)
        self._yaw_target = 0.0
        offset = self.np_random.uniform(-GRIPPER_TANGENT_NOISE_M, GRIPPER_TANGENT_NOISE_M)
        self._place_gripper(self._eef_start + np.array([0.0, offset, 0.0]))
        obs = self._observe()
        return obs, self._info(obs)

    def _terminated(self, obs: FloatArray) -> bool:
        return self.out_of_bounds()

    def out_of_bounds(self) -> bool:
        """Whether the block has left the workspace or fallen off the table (ends the episode)."""
        x, y, z = self.scene.block_pose()[:3]
        inside = WORKSPACE_X_RANGE[0] <= x <= WORKSPACE_X_RANGE[1] and WORKSPACE_Y_RANGE[0] <= y <= WORKSPACE_Y_RANGE[1]
        return bool(not inside or z < geo.TABLE_TOP_Z - 0.01)

    def _info(self, obs: FloatArray, terminated: bool = False) -> dict[str, Any]:
        pose = self.scene.block_pose()
        info: dict[str, Any] = {
            "achieved_goal": pose[:3].astype(np.float64),
            "eef_pos": self._eef_pos(),
            "t_max": self.max_episode_steps,
        }
        if terminated:
            info["early_termination_penalty"] = float(self.max_episode_steps - self._steps)
        return info

    # -- geometry for analysis -------------------------------------------------------------
    def obstacle_box(self) -> tuple[FloatArray, FloatArray] | None:
        return obstacle_center(), OBSTACLE_HALF_SIZE.copy()
