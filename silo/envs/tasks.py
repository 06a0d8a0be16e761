"""Gymnasium tasks with a simulated Sawyer learner: Obstacle push and Pick-and-place (and its
reduced-reach variant for the meta-window ablation).

Both tasks have no reward of their own (paper App. A: the only signal is whether the block
reaches a demonstration frame chosen by SILO's meta policy); `step` returns reward 0.0 and
`info["achieved_goal"]`, the embedding used for sub-goal checks (block world xyz, metres).

Observation (21, float32), paper Table 3: block position (3) and quaternion w-x-y-z (4), then
the gripper's position (3), quaternion (4), linear velocity (3, m/s), angular velocity (3,
rad/s) and finger opening (1, m). Episodes truncate after 50 steps (`truncated`, never
`terminated`); `terminated` is set only if the block falls off the table.

Each step runs the scene's `TableScene.advance`: robosuite's physics and controllers through
`silo.envs.lean_step.LeanStep`, bit for bit robosuite's own `step` and about twice as fast
(`bench/env_speed.py`); `env.scene.lean_step = False` steps through robosuite's `step` instead.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from silo.arrays import FloatArray
from silo.envs import geometry as geo
from silo.envs.scene import DOWNWARD_GRIPPER_MAT, TableScene

_CALIBRATED_QPOS: dict[tuple[str, tuple[float, ...]], FloatArray] = {}
OSC_DELTA_M = 0.05
"""A unit action moves the OSC position target by 5 cm."""
OSC_DELTA_RAD = 0.5
"""A unit rotation input turns the OSC orientation target by 0.5 rad."""
PICK_START_ABOVE_BLOCK_M = 0.0
"""Pick-and-place start: the gripper site this high above the block's centre, fingers open.
0 (v3): the open fingers straddle the block, so closing them grasps it; v2 started 6 cm above."""


class _SawyerTask(gym.Env[FloatArray, FloatArray]):
    """Shared machinery: the scene, the 21-d observation, calibrated start pose, reach box."""

    metadata: dict[str, Any] = {"render_modes": []}
    max_episode_steps = 50
    obs_dim = 21
    task_id = ""

    def __init__(self, obstacle: bool, eef_start: FloatArray, reach: tuple[FloatArray, FloatArray]) -> None:
        self.scene = self._make_scene(obstacle)
        self._robot = self.scene.robots[0]
        self._arm = self._robot.arms[0]
        self._site_id = self._robot.eef_site_id[self._arm]
        self._eef_start = np.asarray(eef_start, dtype=float)
        self._reach_low, self._reach_high = (np.asarray(r, dtype=float) for r in reach)
        self._robot.init_qpos = self._calibrate_start_qpos()
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float32)
        self._steps = 0
        self._gripper_cmd = 1.0

    # -- helpers ---------------------------------------------------------------------------
    def _make_scene(self, obstacle: bool) -> TableScene:
        """The robosuite scene (a hook: `silo.envs.real_twin` builds its own obstacle and rate)."""
        obstacle_xy = tuple(geo.push_obstacle_center()[:2]) if obstacle else None
        return TableScene(
            robot="Sawyer",
            obstacle_center_xy=obstacle_xy,
            control_orientation=True,
            learner_physics=True,
        )

    def _calibrate_start_qpos(self) -> FloatArray:
        """Joint angles putting the gripper at `eef_start`, pointing down (`DOWNWARD_GRIPPER_MAT`).

        Found once per task by damped least-squares inverse kinematics on the arm's 7 joints
        (kinematics only, no simulation steps); raises if it does not converge to 0.1 mm.
        """
        key = (type(self).__name__, tuple(np.round(self._eef_start, 4)))
        if key not in _CALIBRATED_QPOS:
            self.scene.set_block_init(np.array([0.3, 0.3, geo.BLOCK_REST_Z]))  # out of the way
            self.scene.reset()
            model, data = self.scene.sim.model._model, self.scene.sim.data._data
            qpos_idx = np.asarray(self._robot._ref_joint_pos_indexes)
            dof_idx = np.asarray(self._robot._ref_joint_vel_indexes)
            jac_pos, jac_rot = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            rest = np.asarray(self._robot.robot_model.init_qpos, dtype=float)
            error = np.full(6, np.inf)
            for _ in range(500):
                mujoco.mj_forward(model, data)
                error = np.concatenate([self._eef_start - self._eef_pos(), self._orientation_error()])
                if np.linalg.norm(error) < 1e-4:
                    break
                mujoco.mj_jacSite(model, data, jac_pos, jac_rot, self._site_id)
                jac = np.vstack([jac_pos, jac_rot])[:, dof_idx]
                step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), error)
                # Redundancy (7 joints, 6 constraints): drift toward robosuite's default posture.
                null = np.eye(len(dof_idx)) - np.linalg.pinv(jac) @ jac
                data.qpos[qpos_idx] += step + 0.1 * null @ (rest - data.qpos[qpos_idx])
            if np.linalg.norm(error) >= 1e-4:
                raise RuntimeError(f"{self.task_id}: no joint angles put the gripper at {self._eef_start}")
            _CALIBRATED_QPOS[key] = np.array(data.qpos[qpos_idx])
        return _CALIBRATED_QPOS[key].copy()

    def _orientation_error(self) -> FloatArray:
        """Axis-angle (3,, rad, world frame) turning the gripper's orientation onto the downward pose."""
        current = np.asarray(self.scene.sim.data.site_xmat[self._site_id], dtype=float).reshape(3, 3)
        error_quat = np.empty(4)
        mujoco.mju_mat2Quat(error_quat, (DOWNWARD_GRIPPER_MAT @ current.T).ravel())
        rotvec = np.empty(3)
        mujoco.mju_quat2Vel(rotvec, error_quat, 1.0)
        return rotvec

    def _gripper_cmd_start(self) -> float:
        return 1.0

    def _eef_pos(self) -> FloatArray:
        return np.array(self.scene.sim.data.site_xpos[self._site_id])

    def _observe(self) -> FloatArray:
        data, model = self.scene.sim.data, self.scene.sim.model
        eef_quat = np.empty(4)
        mujoco.mju_mat2Quat(eef_quat, np.asarray(data.site_xmat[self._site_id], dtype=float))
        vel = np.empty(6)
        mujoco.mj_objectVelocity(model._model, data._data, mujoco.mjtObj.mjOBJ_SITE, self._site_id, vel, 0)
        qpos = data.qpos[self._robot._ref_gripper_joint_pos_indexes[self._arm]]
        finger = np.array([qpos[0] - qpos[1]])
        obs: FloatArray = np.concatenate(
            [self.scene.block_pose(), self._eef_pos(), eef_quat, vel[3:], vel[:3], finger]
        ).astype(np.float32)
        return obs

    def _controller_action(self, move: FloatArray, grip: float) -> FloatArray:
        """The OSC_POSE action for a (3,) move in [-1, 1] and a gripper command.

        The position target is clamped to the reach box; the orientation target is always the
        fixed downward pose `DOWNWARD_GRIPPER_MAT` (the policy never rotates the gripper), so
        contact forces cannot roll the gripper over the course of an episode.
        """
        eef = self._eef_pos()
        target = np.clip(eef + move * OSC_DELTA_M, self._reach_low, self._reach_high)
        rot = np.clip(self._orientation_error() / OSC_DELTA_RAD, -1.0, 1.0)
        return np.concatenate([(target - eef) / OSC_DELTA_M, rot, [grip]])

    def _sample_block_start(self, rng: np.random.Generator) -> FloatArray:
        raise NotImplementedError

    def _move(self, action: FloatArray) -> tuple[FloatArray, float]:
        raise NotImplementedError

    # -- gymnasium API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        super().reset(seed=seed)
        self.scene.set_block_init(self._sample_block_start(self.np_random))
        self.scene.reset()
        self._steps = 0
        obs = self._observe()
        return obs, self._info(obs)

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            raise ValueError(f"{self.task_id}: action shape {action.shape}, expected {self.action_space.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"{self.task_id}: action has non-finite values: {action}")
        move, grip = self._move(np.clip(action, -1.0, 1.0))
        self.scene.advance(self._controller_action(move, grip))
        self._steps += 1
        obs = self._observe()
        terminated = self._terminated(obs)
        truncated = self._steps >= self.max_episode_steps and not terminated
        return obs, 0.0, terminated, truncated, self._info(obs, terminated)

    def _terminated(self, obs: FloatArray) -> bool:
        """Whether the episode ends early: here, when the block has fallen off the table."""
        return bool(obs[2] < geo.TABLE_TOP_Z - 0.05)

    def _info(self, obs: FloatArray, terminated: bool = False) -> dict[str, Any]:
        return {"achieved_goal": obs[:3].astype(np.float64), "eef_pos": obs[7:10].astype(np.float64)}

    # -- geometry for analysis -------------------------------------------------------------
    def reach_box(self) -> tuple[FloatArray, FloatArray]:
        """(low xyz, high xyz) in world metres that the gripper's target is held inside."""
        return self._reach_low.copy(), self._reach_high.copy()

    def obstacle_box(self) -> tuple[FloatArray, FloatArray] | None:
        """(centre xyz, half-sizes xyz) of the obstacle in world metres, or None if none."""
        return None

    def close(self) -> None:
        self.scene.close()


class ObstaclePushEnv(_SawyerTask):
    """Push the block; a fixed obstacle 0.16 m ahead blocks every demonstration (App. A.1).

    Action (2,) in [-1, 1]: the gripper's (dx, dy), 5 cm of OSC target per unit; the gripper
    height is held at `PUSH_Z` (fingertips about 1 cm above the table: low, to avoid tipping).
    """

    task_id = "obstacle-push"
    PUSH_Z = geo.TABLE_TOP_Z + 0.025

    def __init__(self) -> None:
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        reach = (np.array([-0.30, -0.30, self.PUSH_Z]), np.array([0.38, 0.30, self.PUSH_Z]))
        super().__init__(obstacle=True, eef_start=np.array([-0.07, 0.0, self.PUSH_Z]), reach=reach)

    def _sample_block_start(self, rng: np.random.Generator) -> FloatArray:
        r = geo.PUSH_START_RADIUS_M * np.sqrt(rng.uniform())
        angle = rng.uniform(0, 2 * np.pi)
        return np.array([r * np.cos(angle), r * np.sin(angle), geo.BLOCK_REST_Z])

    def _move(self, action: FloatArray) -> tuple[FloatArray, float]:
        return np.array([action[0], action[1], 0.0]), 1.0

    def obstacle_box(self) -> tuple[FloatArray, FloatArray] | None:
        return geo.push_obstacle_center(), geo.OBSTACLE_HALF_SIZE.copy()


class PickAndPlaceEnv(_SawyerTask):
    """Pick the block up and carry it; the Sawyer's lateral reach is bounded (App. A.2).

    Action (4,) in [-1, 1]: (dx, dy, dz) of the gripper (5 cm of OSC target per unit) and the
    gripper command (> 0 closes). The gripper is kept inside `reach_box()`, |y| <= `reach_y`,
    so the demonstrations' lateral milestone (|y| > 0.14 m) is out of reach; a smaller
    `reach_y` makes more consecutive frames infeasible (the paper's window ablation).
    """

    task_id = "pick-and-place"

    def __init__(
        self, reach_y: float = geo.PICK_REACH_Y_DEFAULT, start_above_block_m: float = PICK_START_ABOVE_BLOCK_M
    ) -> None:
        if not 0.02 <= reach_y <= 0.3:
            raise ValueError(f"pick-and-place: reach_y={reach_y} m is outside [0.02, 0.3]")
        if not 0.0 <= start_above_block_m <= 0.15:
            raise ValueError(f"pick-and-place: start_above_block_m={start_above_block_m} m is outside [0, 0.15]")
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        start = np.array([0.0, 0.0, geo.BLOCK_REST_Z + start_above_block_m])
        super().__init__(obstacle=False, eef_start=start, reach=geo.pick_reach_box(reach_y))

    def _gripper_cmd_start(self) -> float:
        return -1.0

    def _sample_block_start(self, rng: np.random.Generator) -> FloatArray:
        return np.array([0.0, 0.0, geo.BLOCK_REST_Z])

    def _move(self, action: FloatArray) -> tuple[FloatArray, float]:
        return action[:3], float(action[3])


class PickAndPlaceShortReachEnv(PickAndPlaceEnv):
    """Pick-and-place with the reach reduced to |y| <= `PICK_REACH_Y_SHORT` (0.06 m): the paper's
    meta-window ablation (Sec. 4.4). Pick-and-place's demonstrations then hold 5-8 consecutive
    frames out of reach, more than a meta window of 5 can step over."""

    task_id = "pick-and-place-short-reach"

    def __init__(self, start_above_block_m: float = PICK_START_ABOVE_BLOCK_M) -> None:
        super().__init__(reach_y=geo.PICK_REACH_Y_SHORT, start_above_block_m=start_above_block_m)
