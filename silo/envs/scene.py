"""The robosuite scene shared by the Obstacle push and Pick-and-place tasks.

`TableScene` is a `ManipulationEnv` holding one block on a table, optionally a fixed obstacle,
and any one robosuite robot (a Sawyer learner, or a Baxter demonstrator). It knows nothing of
goals or sub-goals: the Gymnasium tasks in `silo.envs.tasks` drive it through `advance`, the
demonstrators in `silo.demos.baxter` through robosuite's `step`, with the robot's controller action.

All positions are world metres. The table top is at `TABLE_TOP_Z`; the table centre is at
(0, 0). +x points away from the robot base ("ahead"), +y to the robot's left.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, cast

import numpy as np

import silo._robosuite  # noqa: F401  (first: it silences robosuite's import-time notices)
from silo.arrays import FloatArray
from silo.envs.lean_step import LeanStep

# isort: split
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.objects import BoxObject
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.mjcf_utils import CustomMaterial
from robosuite.utils.observables import Observable, sensor
from robosuite.utils.transform_utils import convert_quat

TABLE_OFFSET = np.array([0.0, 0.0, 0.8])
TABLE_TOP_Z = float(TABLE_OFFSET[2])
TABLE_FULL_SIZE = (0.8, 0.8, 0.05)
BLOCK_HALF_SIZE = np.array([0.02, 0.02, 0.02])
"""The block is a 4 cm cube (half-sizes in metres)."""
OBSTACLE_HALF_SIZE = np.array([0.02, 0.02, 0.025])
"""The obstacle is 0.04 x 0.04 m (paper App. A.1) but 5 cm tall, not the paper's 2 cm: in this
MuJoCo scene the 4 cm block is pushed up and over a 2 cm obstacle (16 of 20 held-out episodes of
the first learned policy did so), which would let step-by-step imitation through. Taller than the
block, it blocks every demonstration as the paper intends."""

DOWNWARD_GRIPPER_MAT = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""World orientation the Sawyer's gripper is held at: pointing straight down, fingers symmetric
about the x axis (robosuite's default Sawyer pose is within 10 degrees of it)."""


OBSTACLE_SOLREF = (0.004, 1.0)
OBSTACLE_SOLIMP = (0.99, 0.999, 0.001)
"""Stiff contacts for the obstacle (its geoms take priority in every pair it is in): with MuJoCo's
soft defaults the arm squeezed the block up to 2.8 cm into the obstacle; with these it stops
within about 0.3 mm of the face."""


def osc_position_config(robot: str, kp: float = 300.0, orientation: bool = False) -> dict[str, Any]:
    """Composite controller config driving every arm of `robot` with operational-space control.

    Position deltas of 5 cm per unit action. kp=300 moves the gripper about 1.4 cm per 20 Hz
    control step at full action (kp=150 moves only 0.1-0.9 cm, too slow for a 50-step episode).
    With `orientation` the arm runs OSC_POSE in the world frame and the arm action is 6-d
    (position delta, then an axis-angle delta of 0.5 rad per unit); without it, OSC_POSITION
    (3-d), which leaves the gripper's orientation uncontrolled: it rolls up to ~30 degrees.
    """
    config: dict[str, Any] = load_composite_controller_config(robot=robot)
    for part in config["body_parts"].values():
        if isinstance(part, dict) and part.get("type") == "OSC_POSE":
            if orientation:
                part.update(
                    output_max=[0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
                    output_min=[-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
                    kp=kp,
                    input_ref_frame="base",
                    uncouple_pos_ori=False,
                )
            else:
                part.update(
                    type="OSC_POSITION",
                    output_max=[0.05, 0.05, 0.05],
                    output_min=[-0.05, -0.05, -0.05],
                    kp=kp,
                )
    return config


_Sensor = Callable[[dict[str, Any]], FloatArray]


def _sensor(modality: str) -> Callable[[_Sensor], _Sensor]:
    """robosuite's `sensor` decorator with its type spelled out (robosuite ships no types)."""
    return cast(Callable[[_Sensor], _Sensor], sensor(modality=modality))


class TableScene(ManipulationEnv):  # type: ignore[misc]  # robosuite ships no types: its classes are Any
    """A block (and optionally an obstacle) on a table in front of one robot.

    The block pose is set by `place_block`, never sampled by robosuite, so that the caller's
    seeded generator alone decides every episode (`deterministic_reset` is on).
    """

    def __init__(
        self,
        robot: str = "Sawyer",
        obstacle_center_xy: tuple[float, float] | None = None,
        kp: float = 300.0,
        control_orientation: bool = False,
        learner_physics: bool = False,
        control_freq: int = 20,
        horizon: int = 10_000,
        **kwargs: Any,
    ) -> None:
        self.obstacle_center_xy = obstacle_center_xy
        self.control_orientation = control_orientation
        self.learner_physics = learner_physics
        self._block_init = np.concatenate([TABLE_OFFSET + [0, 0, BLOCK_HALF_SIZE[2]], [1, 0, 0, 0]])
        super().__init__(
            robots=robot,
            controller_configs=osc_position_config(robot, kp, control_orientation),
            initialization_noise=None,
            use_camera_obs=False,
            has_renderer=False,
            has_offscreen_renderer=kwargs.pop("has_offscreen_renderer", False),
            control_freq=control_freq,
            horizon=horizon,
            ignore_done=True,
            hard_reset=False,
            **kwargs,
        )
        self.deterministic_reset = False
        self.lean_step = LeanStep.supports(self)
        """Whether `advance` runs `silo.envs.lean_step.LeanStep` (the same physics, none of
        robosuite's observation bookkeeping) rather than robosuite's `step`; on wherever supported."""
        self._lean: LeanStep | None = None

    # -- robosuite hooks -------------------------------------------------------------------
    def reward(self, action: Any = None) -> float:
        return 0.0

    def _load_model(self) -> None:
        super()._load_model()
        robot_model = self.robots[0].robot_model
        robot_model.set_base_xpos(robot_model.base_xpos_offset["table"](TABLE_FULL_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_FULL_SIZE, table_friction=(1.0, 5e-3, 1e-4), table_offset=TABLE_OFFSET)
        arena.set_origin([0, 0, 0])
        wood = CustomMaterial(
            texture="WoodRed",
            tex_name="redwood",
            mat_name="redwood_mat",
            tex_attrib={"type": "cube"},
            mat_attrib={"texrepeat": "1 1", "specular": "0.4", "shininess": "0.1"},
        )
        self.block = BoxObject(
            name="block",
            size=BLOCK_HALF_SIZE.tolist(),
            rgba=[1, 0, 0, 1],
            material=wood,
            density=200.0,
            friction=(1.0, 5e-3, 1e-4),
        )
        objects = [self.block]
        if self.obstacle_center_xy is not None:
            self.obstacle = BoxObject(
                name="obstacle",
                size=OBSTACLE_HALF_SIZE.tolist(),
                rgba=[0.2, 0.2, 0.8, 1],
                joints=None,
            )
            objects.append(self.obstacle)
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot.robot_model for robot in self.robots],
            mujoco_objects=objects,
        )
        if self.obstacle_center_xy is not None:
            x, y = self.obstacle_center_xy
            body = self.model.worldbody.find(f"./body[@name='{self.obstacle.root_body}']")
            body.set("pos", f"{x} {y} {TABLE_TOP_Z + OBSTACLE_HALF_SIZE[2]}")
            if self.learner_physics:
                for geom in body.iter("geom"):
                    geom.set("solref", " ".join(f"{v:g}" for v in OBSTACLE_SOLREF))
                    geom.set("solimp", " ".join(f"{v:g}" for v in OBSTACLE_SOLIMP))
                    geom.set("priority", "1")
        if self.learner_physics and self.robots[0].name == "Sawyer":
            # The base link is welded to the world, so MuJoCo's parent filter keeps its contact
            # with the first arm link; that contact's friction held joint 0 still (81 N m against
            # the 80 N m motor), making sideways moves 3-5x slower than forward ones, and curved.
            prefix = self.robots[0].robot_model.naming_prefix
            exclude = ET.SubElement(self.model.contact, "exclude")
            exclude.set("body1", f"{prefix}right_arm_base_link")
            exclude.set("body2", f"{prefix}right_l0")

    def _setup_references(self) -> None:
        super()._setup_references()
        self.block_body_id = self.sim.model.body_name2id(self.block.root_body)

    def _setup_observables(self) -> OrderedDict[str, Observable]:
        observables: OrderedDict[str, Observable] = super()._setup_observables()

        @_sensor("object")
        def block_pos(obs_cache: dict[str, Any]) -> FloatArray:
            return np.array(self.sim.data.body_xpos[self.block_body_id])

        @_sensor("object")
        def block_quat(obs_cache: dict[str, Any]) -> FloatArray:
            quat: FloatArray = convert_quat(np.array(self.sim.data.body_xquat[self.block_body_id]), to="xyzw")
            return quat

        for s in (block_pos, block_quat):
            observables[s.__name__] = Observable(name=s.__name__, sensor=s, sampling_rate=self.control_freq)
        return observables

    def _reset_internal(self) -> None:
        super()._reset_internal()
        self.sim.data.set_joint_qpos(self.block.joints[0], self._block_init)
        self._lean = None  # robosuite has built new controllers: `advance` binds to them anew

    # -- API used by tasks and demonstrators ---------------------------------------------------
    def advance(self, action: FloatArray) -> None:
        """One control step with the robot's controller `action`; returns nothing.

        The MuJoCo state afterwards is bit for bit what robosuite's `step(action)` leaves. With
        `lean_step` on it skips robosuite's observables and observation dict, which are then
        stale: read the simulation (as `block_pose` does), not `_get_observations()`.
        """
        if not self.lean_step:
            self.step(action)
            return
        if self._lean is None:
            self._lean = LeanStep(self)
        self._lean.step(action)

    def set_block_init(self, xyz: FloatArray) -> None:
        """Set where the block is placed (upright) by the next `reset`."""
        self._block_init = np.concatenate([np.asarray(xyz, dtype=float), [1.0, 0.0, 0.0, 0.0]])

    def block_pose(self) -> FloatArray:
        """The block's world position (3, metres) and quaternion (4, w-x-y-z): shape (7,)."""
        pos = np.array(self.sim.data.body_xpos[self.block_body_id])
        quat = np.array(self.sim.data.body_xquat[self.block_body_id])
        return np.concatenate([pos, quat])
