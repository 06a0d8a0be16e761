"""One robosuite control step without the bookkeeping SILO's tasks never read.

robosuite's `MujocoEnv.step` runs, for each physics substep (25 at 20 Hz), `sim.step1()`,
`_pre_action` (the robot's composite controller computes torques and writes `data.ctrl`),
`sim.step2()` and an update of every observable; then it builds the observation dict.
`LeanStep.step` makes the same MuJoCo calls in the same order and computes the same controls
with the same floating-point operations on the same values, so the MuJoCo state after each step
is bit for bit robosuite's (`tests/test_env_lean_step.py` compares the whole integration state,
derived positions and the tasks' observations with `np.array_equal`). What it leaves out:

* the observables' per-substep updates and the observation dict. Their sensors only read the
  simulation (no corrupters or delays are configured), and SILO's tasks read the simulation
  themselves (`silo.envs.tasks._SawyerTask._observe`); after `LeanStep.step` robosuite's
  observation caches are stale (`_get_observations(force_update=True)` refreshes them);
* the robot's proprioception history (`recent_qpos`, `recent_ee_pose`, ... pushed once per
  control step), which only observables and robosuite's Wipe reward read;
* recomputing `robot.action_dim` three times per substep (each a concatenation of the
  controllers' limits): it is read once, when the `LeanStep` is built;
* the composite controller's second `update_state` per substep (it reads the arms' base frames
  again from unchanged simulation data);
* per-substep name look-ups, the separate Jacobian calls for each velocity and the array copies
  in the OSC arm controller's update and control law (`_update_osc`, `_osc_torques`: one
  `mj_jacSite` per site, robosuite's own compiled `opspace_matrices`, `orientation_error` and
  `nullspace_torques`), and the ctrl-range arithmetic of the simple gripper controller
  (`_grip_vels`, computed once from limits fixed when the controller is built).

`done`, `timestep` and `cur_time` are kept as robosuite keeps them, and the controllers' state
(goals, `torques`, `new_update`, ...) is left as robosuite leaves it, so robosuite's `step` can
take over at any point. A `LeanStep` holds the controllers of one reset (robosuite builds new
ones on every reset): `TableScene` builds it anew after each. `LeanStep.unsupported` names what
it cannot run (anything but fixed-base robots under the BASIC composite controller, lite physics,
OSC arms with one reference site and no interpolators); other part controllers run their own
`run_controller`.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

import silo._robosuite  # noqa: F401  (first: it silences robosuite's import-time notices)
from silo.arrays import FloatArray

# isort: split
from robosuite.controllers.composite.composite_controller import CompositeController
from robosuite.controllers.parts.arm.osc import OperationalSpaceController
from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController
from robosuite.robots.fixed_base_robot import FixedBaseRobot
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error


class _Part:
    """One part controller of a robot and where its output goes (actuator indexes, ctrl range)."""

    def __init__(self, name: str, controller: Any, actuators: list[int], ctrlrange: FloatArray) -> None:
        self.name = name
        self.controller = controller
        self.actuators = np.asarray(actuators, dtype=np.intp)
        self.low = np.array(ctrlrange[actuators, 0])
        self.high = np.array(ctrlrange[actuators, 1])
        self.qpos_index = np.asarray(controller.qpos_index, dtype=np.intp)
        self.qvel_index = np.asarray(controller.qvel_index, dtype=np.intp)
        self.osc_site = -1
        self.grip_scaling: tuple[FloatArray, FloatArray] | None = None
        if type(controller) is SimpleGripController and controller.interpolator is None:
            # SimpleGripController.run_controller's bias and weight, from limits fixed at its construction.
            ctrl_range = np.stack([controller.actuator_min, controller.actuator_max], axis=-1)
            bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
            weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
            self.grip_scaling = bias, weight
        if type(controller) is OperationalSpaceController:
            self.osc_site = int(controller.sim.model.site_name2id(controller.ref_name))
            self.base_site = int(controller.sim.model.site_name2id(_base_site_of(controller)))


class _Robot:
    """One robot's controllers, action size and the arms' base-frame sites, fixed for one reset."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self.composite = robot.composite_controller
        self.action_dim = int(robot.action_dim)
        model = robot.sim.model
        ctrlrange = np.asarray(model.actuator_ctrlrange)
        self.parts = [
            _Part(name, controller, list(robot._ref_actuators_indexes_dict[name]), ctrlrange)
            for name, controller in self.composite.part_controllers.items()
        ]
        self.arm_bases = [
            (self.composite.part_controllers[arm], model.site_name2id(_base_site(self.composite, arm)))
            for arm in self.composite.arms
        ]


def _base_site(composite: Any, arm: str) -> str:
    """The site `CompositeController.get_controller_base_pose` reads an arm's origin from."""
    return _base_site_of(composite.part_controllers[arm])


def _base_site_of(controller: Any) -> str:
    """The site at the base of a part controller's arm (its origin, and the velocity OSC subtracts)."""
    return f"{controller.naming_prefix}{controller.part_name}_center"


class LeanStep:
    """Runs control steps of one robosuite `ManipulationEnv` (see the module docstring).

    Build it after `env.reset()`; it is valid until the next reset.
    """

    def __init__(self, env: Any) -> None:
        reason = self.unsupported(env)
        if reason:
            raise ValueError(f"LeanStep: {reason}")
        self.env = env
        self.sim = env.sim
        self.model = env.sim.model._model
        self.data = env.sim.data._data
        # Views of MjData's arrays (its buffers stay put while it lives), looked up once.
        d = self.data
        self._qpos, self._qvel, self._qM, self._qfrc_bias = d.qpos, d.qvel, d.qM, d.qfrc_bias
        self._site_xpos, self._site_xmat, self._ctrl = d.site_xpos, d.site_xmat, d.ctrl
        self.substeps = int(env.control_timestep / env.model_timestep)
        self.robots = [_Robot(robot) for robot in env.robots]

    @staticmethod
    def unsupported(env: Any) -> str:
        """Why `env` cannot be stepped by `LeanStep` ("" if it can)."""
        if not env.lite_physics:
            return "needs lite_physics (robosuite's step1/step2 substeps)"
        if env.has_renderer or env.viewer is not None:
            return "an on-screen renderer needs robosuite's own step"
        for robot in env.robots:
            if not isinstance(robot, FixedBaseRobot):
                return f"robot {robot.name} is not a fixed-base robot"
            if type(robot.composite_controller) is not CompositeController:
                return f"composite controller {type(robot.composite_controller).__name__} is not BASIC"
            for controller in robot.composite_controller.part_controllers.values():
                if type(controller) is OperationalSpaceController:
                    if controller.num_ref_sites != 1:
                        return "an OSC controller with several reference sites"
                    if not controller.lite_physics:
                        return "an OSC controller that calls sim.forward in its update"
                    if controller.interpolator_pos is not None or controller.interpolator_ori is not None:
                        return "an OSC controller with interpolators"
                    if controller.input_ref_frame not in ("base", "world"):
                        return f"an OSC controller with input_ref_frame {controller.input_ref_frame!r}"
        return ""

    @classmethod
    def supports(cls, env: Any) -> bool:
        return not cls.unsupported(env)

    def step(self, action: FloatArray) -> None:
        """One control step with `action` (the robots' concatenated controller actions).

        Raises what robosuite's `step` raises: ValueError after the episode is done, and the
        AssertionError of `_pre_action` for an action of the wrong length (here before the
        simulation is touched; robosuite raises it after the first substep's `step1`).
        """
        env = self.env
        if env.done:
            raise ValueError("executing action in terminated episode")
        if len(action) != env.action_dim:
            raise AssertionError(
                f"environment got invalid action dimension -- expected {env.action_dim}, got {len(action)}"
            )
        env.timestep += 1
        model, data = self.model, self.data
        policy_step = True
        for _ in range(self.substeps):
            mujoco.mj_step1(model, data)
            self._control(action, policy_step)
            mujoco.mj_step2(model, data)
            policy_step = False
        env.cur_time += env.control_timestep
        env._post_action(action)

    def _control(self, action: FloatArray, policy_step: bool) -> None:
        """`RobotEnv._pre_action` and `FixedBaseRobot.control`, less the proprioception history."""
        cutoff = 0
        for r in self.robots:
            robot_action = action[cutoff : cutoff + r.action_dim]
            cutoff += r.action_dim
            if len(robot_action) != r.action_dim:
                raise AssertionError(
                    f"environment got invalid action dimension -- expected {r.action_dim}, got {len(robot_action)}"
                )
            self._update_origins(r)
            for part in r.parts:
                if part.osc_site >= 0 and part.controller.new_update:
                    self._update_osc(part)
            if policy_step:
                r.composite.set_goal(robot_action)
            enabled = r.robot._enabled_parts
            applied = [(part, self._run(part)) for part in r.parts if enabled.get(part.name, False)]
            ctrl = self._ctrl
            for part, torques in applied:
                ctrl[part.actuators] = np.clip(torques, part.low, part.high)

    def _update_origins(self, r: _Robot) -> None:
        """`CompositeController.update_state`: each arm's base frame from its `_center` site."""
        xpos, xmat = self._site_xpos, self._site_xmat
        for controller, site in r.arm_bases:
            controller.update_origin(np.array(xpos[site]), np.array(xmat[site].reshape([3, 3])))

    def _update_osc(self, part: _Part) -> None:
        """`Controller.update` (lite physics, one reference site) with one Jacobian call.

        Fills the fields robosuite's update fills, with the same operations on the same values,
        then clears `new_update` so that the controller's own `update` does nothing until its
        `run_controller` has run.
        """
        c, data = part.controller, self.data
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, data, jacp, jacr, part.osc_site)
        qvel = self._qvel
        c.ref_pos[:] = np.array(self._site_xpos[part.osc_site])
        c.ref_ori_mat[:, :] = np.array(self._site_xmat[part.osc_site].reshape([3, 3]))
        c.ref_pos_vel[:] = np.dot(jacp, qvel)
        c.ref_ori_vel[:] = np.dot(jacr, qvel)
        c.J_pos[:, :] = jacp[:, part.qvel_index]
        c.J_ori[:, :] = jacr[:, part.qvel_index]
        c.J_full[:3] = c.J_pos  # robosuite: J_full[:, :] = np.vstack([J_pos, J_ori])
        c.J_full[3:] = c.J_ori
        c.joint_pos = np.array(self._qpos[part.qpos_index])
        c.joint_vel = np.array(qvel[part.qvel_index])
        mass: FloatArray = np.ndarray(shape=(self.model.nv, self.model.nv), dtype=np.float64, order="C")
        mujoco.mj_fullM(self.model, mass, self._qM)
        c.mass_matrix = mass[part.qvel_index, :][:, part.qvel_index]
        c.new_update = False

    def _run(self, part: _Part) -> FloatArray:
        """The part controller's `run_controller`, or its lean equivalent where there is one."""
        if part.osc_site >= 0:
            return self._osc_torques(part)
        if part.grip_scaling is not None:
            return self._grip_vels(part, *part.grip_scaling)
        out: FloatArray = part.controller.run_controller()
        return out

    def _grip_vels(self, part: _Part, bias: FloatArray, weight: FloatArray) -> FloatArray:
        """`SimpleGripController.run_controller` (no interpolator), with its bias and weight cached."""
        c = part.controller
        if c.goal_qvel is None:
            c.set_goal(np.zeros(c.control_dim))
        if c.new_update:  # GripperController.update
            c.joint_pos = np.array(self._qpos[part.qpos_index])
            c.joint_vel = np.array(self._qvel[part.qvel_index])
            c.new_update = False
        desired_qvel = np.array(c.goal_qvel)
        c.vels = bias + weight * desired_qvel if c.use_action_scaling else desired_qvel
        c.new_update = True
        vels: FloatArray = c.vels
        return vels

    def _osc_torques(self, part: _Part) -> FloatArray:
        """`OperationalSpaceController.run_controller` without interpolators, after `_update_osc`.

        The same operations in the same order on the same values, robosuite's own compiled
        `orientation_error`, `opspace_matrices` and `nullspace_torques` included; it differs in
        looking the base site up by a cached id and reading its two velocities from one
        `mj_jacSite` call. Sets `torques` and `new_update` as robosuite does.
        """
        c, data = part.controller, self.data
        if c.new_update:
            self._update_osc(part)
        if c.input_ref_frame == "base":
            desired_world_pos = c.origin_pos + np.dot(c.origin_ori, c.goal_pos)
            desired_world_ori = np.dot(c.origin_ori, c.goal_ori)
        else:
            desired_world_pos, desired_world_ori = c.goal_pos, c.goal_ori
        ori_error = orientation_error(desired_world_ori, c.ref_ori_mat)
        position_error = desired_world_pos - c.ref_pos
        jacp, jacr = np.zeros((3, self.model.nv)), np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, data, jacp, jacr, part.base_site)
        vel_pos_error = -(c.ref_pos_vel - np.dot(jacp, self._qvel))
        desired_force = np.multiply(position_error, c.kp[0:3]) + np.multiply(vel_pos_error, c.kd[0:3])
        vel_ori_error = -(c.ref_ori_vel - np.dot(jacr, self._qvel))
        desired_torque = np.multiply(ori_error, c.kp[3:6]) + np.multiply(vel_ori_error, c.kd[3:6])
        lambda_full, lambda_pos, lambda_ori, nullspace_matrix = opspace_matrices(
            c.mass_matrix, c.J_full, c.J_pos, c.J_ori
        )
        if c.uncoupling:
            decoupled_wrench = np.concatenate([np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)])
        else:
            decoupled_wrench = np.dot(lambda_full, np.concatenate([desired_force, desired_torque]))
        torques: FloatArray = np.dot(c.J_full.T, decoupled_wrench) + self._qfrc_bias[part.qvel_index]
        torques += nullspace_torques(c.mass_matrix, nullspace_matrix, c.initial_joint, c.joint_pos, c.joint_vel)
        c.torques = torques
        c.new_update = True
        return torques
