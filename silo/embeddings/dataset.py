"""Frames of the table paired with the block's true world position, for the position predictor.

`collect` drives a task env (`silo.envs.make_task`) with scripted waypoint motions and renders a
`IMAGE_SIZE` RGB frame from one fixed camera (`CameraSpec`) after every `STEPS_PER_FRAME`
control steps. To cover every block position the sub-goal check can meet, and not only where
the arm happens to push it, most frames first *place* the block (upright, random yaw): anywhere
in the task's `BLOCK_REGIONS` box, or near the gripper, and for Pick-and-place also in the air
or in the gripper. Placing is kinematic only (`mj_forward`); the saved physics state is put
back right after the render, so the rollout itself is never disturbed.

Rendering uses `mujoco.Renderer` on the scene's own MuJoCo model (no robosuite renderer, so the
task envs stay as they are). It needs an OpenGL backend: `MUJOCO_GL=egl` is set here if unset,
which only takes effect if MuJoCo was not imported yet (robosuite sets egl on Linux too).

A data file is a compressed `.npz` with no pickles: `images` (N, H, W, 3) uint8, `positions`
(N, 3) float32 world metres, `episodes` (N,) int32 (frames of one rollout share an id, so the
held-out split can keep whole rollouts apart), `task` and `camera` (a JSON `CameraSpec`) as
0-d unicode arrays. `load_frames` checks all of it and names the file and field on error.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from silo.arrays import AnyArray, FloatArray, ImageArray, IntArray

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco

IMAGE_SIZE = 128
"""Frames are IMAGE_SIZE x IMAGE_SIZE x 3 (paper App. B.4)."""
STEPS_PER_FRAME = 2
"""Control steps between two rendered frames (a step costs ~1/8 of a render)."""
EPISODE_FRAMES = 20
"""Frames per rollout before the env is reset (so the held-out split has many rollouts)."""
BLOCK_REGIONS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "obstacle-push": ((-0.20, -0.25, 0.0), (0.38, 0.25, 0.0)),
    "pick-and-place": ((-0.20, -0.20, 0.0), (0.20, 0.20, 0.15)),
}
"""Per task, (low, high) of the placed block's centre: x, y in world metres and height above
its resting height. It covers the demonstrations' block paths (obstacle push: start disc to goals
at x <= 0.30, around the obstacle; pick-and-place: lifts of 6-7 cm, lateral milestones |y| <= 0.18)."""
MODE_PROBS = {"natural": 0.3, "region": 0.35, "near_gripper": 0.35}
"""How a frame's block position is chosen: where physics left it, placed in the region, or placed
within `NEAR_GRIPPER_M` of the gripper (occlusion by the fingers is the hard case)."""
NEAR_GRIPPER_M = 0.06
CARRY_GRASP_STEPS = 6
"""Control steps a carry rollout first spends closing the gripper on the block without moving
(the fingers need about 5 to hold it); none of them is rendered, so that carry rollouts do not
all begin with the same frame."""


@dataclass(frozen=True)
class CameraSpec:
    """A fixed free camera (MuJoCo `mjCAMERA_FREE`): looks at `lookat` (world m) from `distance_m`.

    Azimuth 180 looks along -x, from in front of the table toward the robot; the elevation tilts
    it down. The vertical field of view is the model's (45 degrees for robosuite scenes).
    Shadows (no light of these scenes casts any) and the floor's reflection are never drawn;
    without `antialias` neither is multisampling: on a software GL (llvmpipe) the three make
    a frame ~4x slower to render for a barely different image.
    """

    name: str = "table-front-oblique"
    lookat: tuple[float, float, float] = (0.12, 0.0, 0.82)
    distance_m: float = 0.95
    azimuth_deg: float = 180.0
    elevation_deg: float = -50.0
    antialias: bool = False

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> CameraSpec:
        d = json.loads(text)
        return cls(
            name=str(d["name"]),
            lookat=tuple(float(v) for v in d["lookat"]),  # type: ignore[arg-type]
            distance_m=float(d["distance_m"]),
            azimuth_deg=float(d["azimuth_deg"]),
            elevation_deg=float(d["elevation_deg"]),
            antialias=bool(d.get("antialias", False)),
        )


class SceneCamera:
    """Renders (size, size, 3) uint8 RGB frames of a robosuite scene from a `CameraSpec`.

    Reads the current kinematics (`data.geom_xpos` ...) as they are: the caller makes them
    current (`mj_forward`) where needed. Call `close` to free the GL context.
    """

    def __init__(self, scene: Any, camera: CameraSpec | None = None, size: int = IMAGE_SIZE) -> None:
        self.model, self.data = scene.sim.model._model, scene.sim.data._data
        self.spec = camera or CameraSpec()
        self.size = size
        self._renderer: mujoco.Renderer | None = None
        samples = self.model.vis.quality.offsamples
        try:
            if not self.spec.antialias:  # read once, when the offscreen buffer is made
                self.model.vis.quality.offsamples = 0
            self._renderer = mujoco.Renderer(self.model, size, size)
        except Exception as exc:
            backend = getattr(getattr(mujoco, "gl_context", None), "GLContext", type(None)).__module__
            raise RuntimeError(
                f"cannot render offscreen with MuJoCo's GL backend {backend} ({exc}); set MUJOCO_GL=egl "
                "(or osmesa) in the environment before anything imports mujoco"
            ) from exc
        finally:
            self.model.vis.quality.offsamples = samples
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._cam.lookat[:] = self.spec.lookat
        self._cam.distance = self.spec.distance_m
        self._cam.azimuth = self.spec.azimuth_deg
        self._cam.elevation = self.spec.elevation_deg

    def render(self) -> ImageArray:
        if self._renderer is None:
            raise RuntimeError("SceneCamera.render after close")
        self._renderer.update_scene(self.data, camera=self._cam)
        return np.array(self._renderer.render(), dtype=np.uint8)

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


@dataclass
class Frames:
    """A data set: images (N, H, W, 3) uint8, positions (N, 3) float32 m, episodes (N,) int32."""

    images: ImageArray
    positions: FloatArray
    episodes: IntArray
    task: str
    camera: CameraSpec

    def __len__(self) -> int:
        return int(self.positions.shape[0])


# -- collection -------------------------------------------------------------------------------
def _yaw_quat(yaw: float) -> FloatArray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _sample_placement(task: Any, mode: str, rng: np.random.Generator, eef: FloatArray) -> FloatArray:
    """A block centre (3,) for `mode` ("region" or "near_gripper") clear of any obstacle."""
    from silo.envs.geometry import BLOCK_REST_Z

    low, high = (np.asarray(b, dtype=float) for b in BLOCK_REGIONS[task.task_id])
    obstacle = task.obstacle_box()
    for _ in range(100):
        if mode == "region":
            xyz = rng.uniform(low, high)
            xyz[2] = BLOCK_REST_Z + (xyz[2] if rng.uniform() < 0.5 else 0.0)  # half on the table
        else:
            xyz = eef + rng.uniform(-NEAR_GRIPPER_M, NEAR_GRIPPER_M, size=3)
            xyz = np.clip(xyz, low + [0, 0, BLOCK_REST_Z], high + [0, 0, BLOCK_REST_Z])
            if high[2] == 0.0 or rng.uniform() < 0.3:
                xyz[2] = BLOCK_REST_Z
        clear = obstacle is None or bool(np.any(np.abs(xyz - obstacle[0]) > obstacle[1] + 0.02))
        # The push gripper sweeps 1 cm above the table: a block cannot be inside its fingers.
        if task.task_id == "obstacle-push" and np.linalg.norm(xyz[:2] - eef[:2]) < 0.035:
            clear = False
        if clear:
            return xyz
    raise RuntimeError(f"{task.task_id}: no block placement clear of the obstacle")  # pragma: no cover


def _waypoint_action(task: Any, eef: FloatArray, target: FloatArray, grip: float, rng: np.random.Generator) -> Any:
    """The task action moving the gripper toward `target` (world m), with some noise."""
    move = np.clip((target - eef) / 0.05 + rng.normal(0.0, 0.3, size=3), -1.0, 1.0)
    if task.task_id == "obstacle-push":
        return move[:2].astype(np.float32)
    return np.concatenate([move, [grip]]).astype(np.float32)


def collect(
    task: str,
    num_frames: int,
    seed: int,
    out_path: str | Path | None = None,
    camera: CameraSpec | None = None,
    progress: Callable[[int, int], None] | None = None,
    carry: float = 0.0,
) -> Frames:
    """Render `num_frames` frames of `task` with the block's true xyz; save them if `out_path`.

    Deterministic for a given seed. Each rollout resets the env (seeded from `seed`), then moves
    the gripper to a new random waypoint in the task's reach box every 5 frames (pick-and-place
    opens or closes the gripper at random per waypoint). `progress(done, total)` is called after
    every frame.

    `carry` (Pick-and-place only, in [0, 1]) is the fraction of rollouts that are *carries*: the
    gripper closes on the block it starts around and keeps it closed at every waypoint, and no
    frame of the rollout is placed, so they show the block really held and lifted in the
    fingers -- what a policy meets in the loop (docs/analysis.md). With
    `carry=0` (the default) the frames are those of earlier releases for the same seed.
    """
    if task not in BLOCK_REGIONS:
        raise ValueError(f"collect: task must be one of {sorted(BLOCK_REGIONS)}, got {task!r}")
    if num_frames < 2:
        raise ValueError(f"collect: num_frames must be >= 2, got {num_frames}")
    if not 0.0 <= carry <= 1.0:
        raise ValueError(f"collect: carry must be in [0, 1], got {carry}")
    if carry > 0.0 and task != "pick-and-place":
        raise ValueError(f"collect: carry is for pick-and-place (the gripper holds the block), not {task!r}")
    carry_rng = np.random.default_rng([seed, 1])  # its own stream: carry=0 leaves `rng` as before
    from silo.envs import make_task

    rng = np.random.default_rng(seed)
    env = make_task(task)
    scene = env.scene
    cam = SceneCamera(scene, camera)
    model, data = cam.model, cam.data
    joint = scene.block.joints[0]
    images = np.empty((num_frames, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8)
    positions = np.empty((num_frames, 3), dtype=np.float32)
    episodes = np.empty(num_frames, dtype=np.int32)
    modes, probs = list(MODE_PROBS), np.array(list(MODE_PROBS.values()))
    reach_low, reach_high = env.reach_box()
    try:
        episode, info = -1, {}
        target, grip, carrying = np.zeros(3), 1.0, False
        for i in range(num_frames):
            if i % EPISODE_FRAMES == 0:
                episode += 1
                _, info = env.reset(seed=int(rng.integers(2**31)))
                carrying = carry > 0.0 and bool(carry_rng.uniform() < carry)
                for _ in range(CARRY_GRASP_STEPS if carrying else 0):
                    _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32))
            if i % 5 == 0:
                target, grip = rng.uniform(reach_low, reach_high), float(rng.choice([-1.0, 1.0]))
                if carrying:
                    grip = 1.0
            for _ in range(STEPS_PER_FRAME):
                _, _, terminated, _, info = env.step(_waypoint_action(env, info["eef_pos"], target, grip, rng))
                if terminated:  # the block fell off the table: start a new rollout
                    episode += 1
                    _, info = env.reset(seed=int(rng.integers(2**31)))
                    carrying = False
            mode = str(rng.choice(modes, p=probs))
            if carrying:
                mode = "natural"
            saved = (data.qpos.copy(), data.qvel.copy())
            if mode != "natural":
                xyz = _sample_placement(env, mode, rng, np.asarray(info["eef_pos"]))
                scene.sim.data.set_joint_qpos(joint, np.concatenate([xyz, _yaw_quat(rng.uniform(0, 2 * np.pi))]))
                mujoco.mj_forward(model, data)
            images[i] = cam.render()
            positions[i] = data.xpos[scene.block_body_id]
            episodes[i] = episode
            if mode != "natural":
                data.qpos[:], data.qvel[:] = saved
                mujoco.mj_forward(model, data)
            if progress is not None:
                progress(i + 1, num_frames)
    finally:
        cam.close()
        env.close()
    frames = Frames(images, positions, episodes, task, cam.spec)
    if out_path is not None:
        save_frames(frames, out_path)
    return frames


def measure_render_fps(task: str = "obstacle-push", num: int = 20) -> float:
    """Frames per second of `SceneCamera.render` alone on this machine (for sizing collections)."""
    from silo.envs import make_task

    env = make_task(task)
    env.reset(seed=0)
    cam = SceneCamera(env.scene)
    try:
        cam.render()
        start = time.perf_counter()
        for _ in range(num):
            cam.render()
        return num / (time.perf_counter() - start)
    finally:
        cam.close()
        env.close()


# -- files ------------------------------------------------------------------------------------
def atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Call `write(file)` on a temporary file beside `path`, then rename it onto `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o644)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_frames(frames: Frames, path: str | Path) -> None:
    """Write `frames` to a compressed `.npz` at `path` atomically (validated first)."""
    path = Path(path)
    _validate(path, frames.images, frames.positions, frames.episodes)
    arrays: dict[str, AnyArray] = {
        "images": frames.images,
        "positions": frames.positions.astype(np.float32),
        "episodes": frames.episodes.astype(np.int32),
        "task": np.array(frames.task),
        "camera": np.array(frames.camera.to_json()),
    }
    atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def load_frames(path: str | Path) -> Frames:
    """Read and check a file written by `save_frames`; errors name the file and the field."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such frames file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path}: not a readable .npz file without pickles ({exc})") from exc
    missing = sorted({"images", "positions", "episodes", "task", "camera"} - set(arrays))
    if missing:
        raise ValueError(f"{path}: missing field(s) {', '.join(missing)}")
    images, positions, episodes = arrays["images"], arrays["positions"], arrays["episodes"]
    task, camera_json = str(arrays["task"]), str(arrays["camera"])
    _validate(path, images, positions, episodes)
    try:
        camera = CameraSpec.from_json(camera_json)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{path}: field 'camera' is not a camera spec ({exc})") from exc
    return Frames(images, positions.astype(np.float32), episodes.astype(np.int32), task, camera)


def load_many(paths: Sequence[str | Path]) -> Frames:
    """`load_frames` of each path, concatenated (e.g. shards collected in parallel with distinct seeds).

    Episode ids are renumbered so that rollouts of different files stay distinct; every file must
    be of the same task and camera.
    """
    if not paths:
        raise ValueError("no frames files given")
    parts = [load_frames(p) for p in paths]
    for p, part in zip(paths[1:], parts[1:], strict=True):
        if (part.task, part.camera) != (parts[0].task, parts[0].camera):
            raise ValueError(f"{p}: task/camera {part.task}/{part.camera.name} differ from {paths[0]}'s")
    offsets = np.cumsum([0] + [int(part.episodes.max()) + 1 for part in parts[:-1]])
    return Frames(
        np.concatenate([part.images for part in parts]),
        np.concatenate([part.positions for part in parts]),
        np.concatenate([part.episodes + off for part, off in zip(parts, offsets, strict=True)]).astype(np.int32),
        parts[0].task,
        parts[0].camera,
    )


def _validate(path: Path, images: AnyArray, positions: AnyArray, episodes: AnyArray) -> None:
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[3] != 3:
        raise ValueError(f"{path}: field 'images' must be (N, H, W, 3) uint8, got {images.shape} {images.dtype}")
    if images.shape[1:3] != (IMAGE_SIZE, IMAGE_SIZE):
        raise ValueError(f"{path}: field 'images' must be {IMAGE_SIZE}x{IMAGE_SIZE}, got {images.shape[1:3]}")
    n = images.shape[0]
    if positions.shape != (n, 3) or not np.issubdtype(positions.dtype, np.floating):
        raise ValueError(f"{path}: field 'positions' must be ({n}, 3) float, got {positions.shape} {positions.dtype}")
    if not np.all(np.isfinite(positions)):
        bad = int(np.flatnonzero(~np.isfinite(positions).all(axis=1))[0])
        raise ValueError(f"{path}: field 'positions' has non-finite values (first at row {bad})")
    if episodes.shape != (n,) or not np.issubdtype(episodes.dtype, np.integer):
        raise ValueError(f"{path}: field 'episodes' must be ({n},) integers, got {episodes.shape} {episodes.dtype}")
    if n < 2:
        raise ValueError(f"{path}: needs at least 2 frames, got {n}")
