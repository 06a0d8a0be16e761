"""Furniture assembly (paper App. A.3) as a plain MuJoCo scene: two panels, a table, a cursor.

The IKEA furniture env of the paper is not installable, so this builds its two-phase version
directly in MJCF: phase 1 moves part A (seat panel) to the table centre, phase 2 stands part B
(side panel) against A's +x end (`furniture_layout.B_IN_A_POSE`). One cursor does both phases.

Physics: the parts are free bodies under gravity with contacts; the cursor is a mocap body with
no collision geometry. Grasping is a weld equality constraint between cursor and part activated
at run time with the relative pose of that moment (no snap); while held the part's gravity is
compensated (`body_gravcomp`) so the weld does not sag; the weld's 4 ms time constant lets a
part trail the cursor by about 6 mm at full speed, with no overshoot. Releasing deactivates the
weld and zeroes the part's velocity (a gentle release: parts cannot be thrown out of reach).

Observation (10, float32), paper Table 3: the current part's position (3, m) and quaternion
w-x-y-z (4, w >= 0), then the cursor's position (3, m). No grasp flag: whether the part is held
follows from grip > 0 and the cursor being within `GRASP_RADIUS_M` of the part (the weld keeps it
there), so the observation plus the action carry it. Action (7,) in [-1, 1]: (dx, dy, dz) x
`MOVE_SCALE_M` (cursor position, clamped to the reach box), (rx, ry, rz) x `ROTATE_SCALE_RAD`
(world-frame rotation of the cursor, and of a held part about the cursor), grip (> 0 grasps/holds
the current part, <= 0 releases). One step is 10 physics steps of 2 ms (20 ms).

Cursor start (v2): at reset the cursor is put at the current part's centre (grip > 0 on the
first step grasps it), and when phase 1 is done it is handed to part B's centre at the switch
(the mocap cursor has no collision geometry, so this moves nothing else). v1 started the cursor
at `CURSOR_START`, 19 cm from part A, and left it where phase 1 ended: a random policy then
almost never grasps a part (a part moves only while held), so HER had nothing to relabel and the
low-level reached 8% of its sub-goals in 100K steps. `FurnitureAssemblyEnv(cursor_at_part=False)`
is v1. `reset(options={"cursor_pos": ...})` overrides the start either way.

Phases: phase p is done when the current part's keypoint embedding is within
`SUBGOAL_THRESHOLD_M` of its goal (A: `A_TARGET_POSE`; B: A's pose composed with `B_IN_A_POSE`).
The part is then snapped exactly onto the goal and welded in place (A to the table, B to A: a
"connection" as in the IKEA env) and released. That step's observation and `achieved_goal` still
describe the finished part (so a demo's last phase-1 frame can be seen reached); after phase 1
the current part becomes B at the start of the next step (`info["phase"]` says which part the
observation describes). `info["assembled"]` is True once phase 2 is done. Reward is always 0
(SILO's only signal is reaching demonstration frames); `terminated` only if a part falls off the
table; `truncated` after `max_episode_steps` = 150.

`info`: "achieved_goal" (9,) float64, the current part's keypoints (`furniture_layout.keypoints`;
demo frames map to the same space through `embed_frames`); "phase" (1 or 2); "grasped";
"phase_done" (this phase's part is finished, the switch is pending or the furniture assembled);
"assembled"; "cursor_pos" (3,); "goal_distance_m" (embedding distance to the phase's goal).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from silo.arrays import FloatArray
from silo.envs import furniture_layout as lay

PHYSICS_DT_S = 0.002
SUBSTEPS = 10
"""Physics steps per env step (20 ms per step)."""


def _box_body(name: str, pose: FloatArray, half: FloatArray, rgba: str) -> str:
    return (
        f'<body name="{name}" pos="{pose[0]} {pose[1]} {pose[2]}">'
        f'<freejoint name="{name}"/>'
        f'<geom type="box" size="{half[0]} {half[1]} {half[2]}" mass="0.3" rgba="{rgba}" friction="1 0.01 0.001"/>'
        "</body>"
    )


def build_mjcf() -> str:
    """The scene as an MJCF string: table, cursor (mocap), parts A and B, four inactive welds."""
    tx, ty = lay.TABLE_HALF_XY
    c = lay.CURSOR_START
    return f"""<mujoco model="silo_furniture">
  <option timestep="{PHYSICS_DT_S}" gravity="0 0 -9.81"/>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom name="table" type="box" size="{tx} {ty} 0.02" pos="0 0 {lay.TABLE_TOP_Z - 0.02}" rgba="0.6 0.45 0.3 1"/>
    <body name="cursor" mocap="true" pos="{c[0]} {c[1]} {c[2]}">
      <geom type="sphere" size="0.01" contype="0" conaffinity="0" rgba="1 0.2 0.2 0.6"/>
    </body>
    {_box_body("part_a", np.array([-0.16, 0.0, 0.015]), lay.PART_A_HALF_SIZE, "0.8 0.7 0.5 1")}
    {_box_body("part_b", np.array([0.10, 0.15, 0.015]), lay.PART_B_HALF_SIZE, "0.5 0.6 0.8 1")}
  </worldbody>
  <equality>
    <weld name="grasp_a" body1="cursor" body2="part_a" active="false" solref="0.004 1"/>
    <weld name="grasp_b" body1="cursor" body2="part_b" active="false" solref="0.004 1"/>
    <weld name="lock_a" body1="world" body2="part_a" active="false"/>
    <weld name="connect_b" body1="part_a" body2="part_b" active="false"/>
  </equality>
</mujoco>"""


class FurnitureAssemblyEnv(gym.Env[FloatArray, FloatArray]):
    """Two-phase furniture assembly with one cursor (see the module docstring for the contract).

    `reset(options=...)` accepts "part_a_pose" / "part_b_pose" ((7,) start poses overriding the
    sampled ones), "cursor_pos" ((3,)) and "phase" (2: start with A already locked at the centre,
    B current). `embed_frames` turns demonstration frames (T, 7) into sub-goals (T, `goal_dim`).
    """

    metadata: dict[str, Any] = {"render_modes": []}
    task_id = "furniture-assembly"
    max_episode_steps = 150
    obs_dim = 10
    goal_dim = lay.GOAL_DIM
    """Keypoint embedding: three points of the current part (`furniture_layout.keypoints`)."""
    subgoal_threshold_m = lay.SUBGOAL_THRESHOLD_M
    """2 cm on the 9-d embedding: <= 11.5 mm of pure translation, <= 0.40 rad of pure rotation
    about the part's x or y axis, <= 0.28 rad about its z axis."""

    def __init__(self, cursor_at_part: bool = True) -> None:
        self.cursor_at_part = bool(cursor_at_part)
        """Start the cursor at the current part's centre and hand it to part B at the switch (v2)."""
        self.model = mujoco.MjModel.from_xml_string(build_mjcf())
        self.data = mujoco.MjData(self.model)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(self.obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(7,), dtype=np.float32)
        m = self.model
        self._body = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("cursor", "part_a", "part_b")}
        self._eq = {
            n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, n)
            for n in ("grasp_a", "grasp_b", "lock_a", "connect_b")
        }
        self._qadr = {p: int(m.jnt_qposadr[m.body_jntadr[self._body[p]]]) for p in ("part_a", "part_b")}
        self._vadr = {p: int(m.jnt_dofadr[m.body_jntadr[self._body[p]]]) for p in ("part_a", "part_b")}
        self._mocap = int(m.body_mocapid[self._body["cursor"]])
        self._phase = 1
        self._pending_switch = False
        self._held = False
        self._assembled = False
        self._steps = 0

    # -- state helpers ---------------------------------------------------------------------------
    @property
    def _part(self) -> str:
        return "part_a" if self._phase == 1 else "part_b"

    def part_pose(self, part: str) -> FloatArray:
        """World pose (7,) of "part_a" or "part_b": xyz (m) + quaternion w-x-y-z with w >= 0."""
        a = self._qadr[part]
        return np.concatenate([self.data.qpos[a : a + 3], lay.canonical_quat(self.data.qpos[a + 3 : a + 7])])

    def cursor_pos(self) -> FloatArray:
        return np.array(self.data.mocap_pos[self._mocap])

    def _set_part_pose(self, part: str, pose: FloatArray) -> None:
        a, v = self._qadr[part], self._vadr[part]
        self.data.qpos[a : a + 7] = pose
        self.data.qvel[v : v + 6] = 0.0

    def _goal_pose(self) -> FloatArray:
        if self._phase == 1:
            return lay.A_TARGET_POSE.copy()
        return lay.b_target_pose(self.part_pose("part_a"))

    def _activate_weld(self, eq: str, body1: str, body2: str) -> None:
        """Turn on weld `eq` holding body2 at its current pose relative to body1."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        b1, b2 = (self._body.get(b, 0) for b in (body1, body2))
        q1_inv = lay.quat_conj(d.xquat[b1])
        rel = np.empty(3)
        mujoco.mju_rotVecQuat(rel, d.xpos[b2] - d.xpos[b1], q1_inv)
        i = self._eq[eq]
        m.eq_data[i, :3] = 0.0
        m.eq_data[i, 3:6] = rel
        m.eq_data[i, 6:10] = lay.quat_mul(q1_inv, d.xquat[b2])
        d.eq_active[i] = 1

    def _grasp(self) -> None:
        self._activate_weld("grasp_a" if self._phase == 1 else "grasp_b", "cursor", self._part)
        self.model.body_gravcomp[self._body[self._part]] = 1.0
        self._held = True

    def _release(self) -> None:
        for eq in ("grasp_a", "grasp_b"):
            self.data.eq_active[self._eq[eq]] = 0
        for part in ("part_a", "part_b"):
            self.model.body_gravcomp[self._body[part]] = 0.0
        if self._held:
            v = self._vadr[self._part]
            self.data.qvel[v : v + 6] = 0.0
        self._held = False

    def _finish_phase(self) -> None:
        """Snap the current part onto its goal and weld it there (A to the table, B to A)."""
        goal = self._goal_pose()
        self._release()
        self._set_part_pose(self._part, goal)
        if self._phase == 1:
            self._activate_weld("lock_a", "world", "part_a")
            self._pending_switch = True
        else:
            self._activate_weld("connect_b", "part_a", "part_b")
            self._assembled = True
        mujoco.mj_forward(self.model, self.data)

    def _observe(self) -> FloatArray:
        return np.concatenate([self.part_pose(self._part), self.cursor_pos()]).astype(np.float32)

    def _info(self) -> dict[str, Any]:
        achieved = lay.keypoints(self.part_pose(self._part))
        return {
            "achieved_goal": achieved,
            "phase": self._phase,
            "grasped": self._held,
            "phase_done": self._pending_switch or self._assembled,
            "assembled": self._assembled,
            "cursor_pos": self.cursor_pos(),
            "goal_distance_m": float(np.linalg.norm(achieved - lay.keypoints(self._goal_pose()))),
        }

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.eq_active[:] = 0
        m.body_gravcomp[:] = 0.0
        self._phase, self._pending_switch, self._held, self._assembled, self._steps = 1, False, False, False, 0
        start_a, start_b = lay.sample_start_poses(self.np_random)
        self._set_part_pose("part_a", np.asarray(options.get("part_a_pose", start_a), dtype=float))
        self._set_part_pose("part_b", np.asarray(options.get("part_b_pose", start_b), dtype=float))
        d.mocap_quat[self._mocap] = [1.0, 0.0, 0.0, 0.0]
        phase = int(options.get("phase", 1))
        if phase not in (1, 2):
            raise ValueError(f"{self.task_id}: options['phase'] must be 1 or 2, got {phase}")
        if phase == 2:
            self._finish_phase()
            self._phase, self._pending_switch = 2, False
        start = self.part_pose(self._part)[:3] if self.cursor_at_part else lay.CURSOR_START
        d.mocap_pos[self._mocap] = np.asarray(options.get("cursor_pos", start), dtype=float)
        mujoco.mj_forward(m, d)
        return self._observe(), self._info()

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=float)
        if action.shape != self.action_space.shape:
            raise ValueError(f"{self.task_id}: action shape {action.shape}, expected {self.action_space.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"{self.task_id}: action has non-finite values: {action}")
        action = np.clip(action, -1.0, 1.0)
        m, d = self.model, self.data
        if self._pending_switch:
            self._phase, self._pending_switch = 2, False
            if self.cursor_at_part:  # hand the cursor to part B
                d.mocap_pos[self._mocap] = self.part_pose("part_b")[:3]
        cursor = self.cursor_pos()
        if action[6] > 0 and not self._held and not self._assembled:
            if np.linalg.norm(cursor - self.part_pose(self._part)[:3]) <= lay.GRASP_RADIUS_M:
                self._grasp()
        elif action[6] <= 0 and self._held:
            self._release()
        target = np.clip(cursor + action[:3] * lay.MOVE_SCALE_M, lay.REACH_LOW, lay.REACH_HIGH)
        turn = lay.quat_from_rotvec(action[3:6] * lay.ROTATE_SCALE_RAD / SUBSTEPS)
        quat = np.array(d.mocap_quat[self._mocap])
        for k in range(1, SUBSTEPS + 1):  # the cursor moves and turns evenly over the substeps
            d.mocap_pos[self._mocap] = cursor + (target - cursor) * (k / SUBSTEPS)
            mujoco.mju_mulQuat(quat, turn, quat.copy())
            mujoco.mju_normalize4(quat)
            d.mocap_quat[self._mocap] = quat
            mujoco.mj_step(m, d)
        self._steps += 1
        if not self._assembled and not self._pending_switch:
            pose = self.part_pose(self._part)
            if np.linalg.norm(lay.keypoints(pose) - lay.keypoints(self._goal_pose())) < lay.SUBGOAL_THRESHOLD_M:
                self._finish_phase()
        obs = self._observe()
        lowest = min(self.part_pose(p)[2] for p in ("part_a", "part_b"))
        terminated = bool(lowest < lay.TABLE_TOP_Z - 0.05)
        truncated = self._steps >= self.max_episode_steps and not terminated
        return obs, 0.0, terminated, truncated, self._info()

    # -- for the learning code and analysis --------------------------------------------------------
    @staticmethod
    def embed_frames(frames: FloatArray) -> FloatArray:
        """Sub-goals (T, 9) float32 of demonstration frames (T, 7): the same map as `achieved_goal`."""
        return lay.keypoints(np.asarray(frames, dtype=float)).astype(np.float32)

    def reach_box(self) -> tuple[FloatArray, FloatArray]:
        """(low xyz, high xyz) in world metres that the cursor is held inside."""
        return lay.REACH_LOW.copy(), lay.REACH_HIGH.copy()

    def obstacle_box(self) -> tuple[FloatArray, FloatArray] | None:
        return None

    def close(self) -> None:
        pass
