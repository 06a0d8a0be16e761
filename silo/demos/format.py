"""The demonstration file format: observation-only demonstrations in HDF5.

One file holds one split (train or test) of one task::

    /                      attrs: schema_version (int, 1), task ("obstacle-push" |
                                  "pick-and-place"), split ("train" | "test"),
                                  generator_seed (int), demonstrator ("baxter" | "human-kinematic"), units ("m"),
                                  frame_spacing_m (float), num_demos (int)
    /demos/0000/frames     (T, 7) float32: block world xyz (m) + unit quaternion w-x-y-z, T >= 2
    /demos/0000            attrs: seed (int, re-creates the demo), num_frames (int), and the
                                  sampled task: goal_xy (2,) or milestone_xyz/target_xyz (3,), ...
    /demos/0001 ...

`save_demos` writes atomically (a temporary file in the same folder, fsynced, then renamed over
the target), so a reader sees either the old file or the complete new one. `load_demos`
validates everything before returning and raises `DemoFileError` (naming the file and the
problem) rather than return partial data; given the run's task, it also refuses a file of
another task or in other units. Reading imports no simulator; generating demonstrations lives
in `silo.demos.splits`. Task facts (names, default splits, demonstrator) come from `silo.tasks`.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from silo.arrays import FloatArray
from silo.tasks import DEFAULT_SPLITS, TASK_NAMES, SplitSpec, task_spec
from silo.tasks import TASKS as TASK_SPECS

__all__ = [
    "DEFAULT_SPLITS",
    "DEMONSTRATOR",
    "SCHEMA_VERSION",
    "SPLITS",
    "TASKS",
    "TASK_SPLITS",
    "DemoFileError",
    "Demonstration",
    "SplitSpec",
    "frames_digest",
    "frames_problem",
    "load_demos",
    "read_header",
    "save_demos",
    "split_spec",
]

SCHEMA_VERSION = 1
TASKS = TASK_NAMES
SPLITS = ("train", "test")
DEMONSTRATOR = "baxter"
TASK_SPLITS: dict[str, dict[str, SplitSpec]] = {
    name: spec.splits for name, spec in TASK_SPECS.items() if spec.splits != DEFAULT_SPLITS
}
"""Tasks whose default splits are not `DEFAULT_SPLITS` (from `silo.tasks`)."""
QUAT_NORM_TOL = 1e-3
"""Quaternions must have |q| within this of 1."""


def split_spec(task: str, split: str) -> SplitSpec:
    """The default generator seed and size of `split` for `task` (`silo.tasks.TaskSpec.splits`)."""
    return task_spec(task).splits[split]


@dataclass(frozen=True)
class Demonstration:
    """One observation-only demonstration: the block's keyframes and how they were made.

    `frames` is (T, 7) float32: world xyz in metres, then a unit quaternion w-x-y-z. `index` is
    its position in its file; `meta` holds the per-demo attributes (seed, sampled goal, ...).
    """

    frames: FloatArray
    task: str
    index: int
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def positions(self) -> FloatArray:
        """Block positions (T, 3), world metres: the embedding SILO's sub-goals use."""
        return self.frames[:, :3]

    @property
    def quaternions(self) -> FloatArray:
        """Block orientations (T, 4), unit quaternions w-x-y-z."""
        return self.frames[:, 3:]

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def frames_digest(demos: Sequence[Demonstration]) -> str:
    """SHA-256 (hex) of the demonstrations' frames, in file order: each demo's (T, 7) shape as two
    little-endian int64 and its frames as little-endian float32. Two files with the same digest
    hold the same frames, whatever their HDF5 layout or timestamps: `silo demos inspect` and
    `silo eval` print it so a re-made `data/` can be checked against a published one."""
    h = hashlib.sha256()
    for d in demos:
        arr = np.ascontiguousarray(d.frames, dtype="<f4")
        h.update(np.asarray(arr.shape, dtype="<i8").tobytes())
        h.update(arr.tobytes())
    return h.hexdigest()


class DemoFileError(ValueError):
    """A demonstration file that cannot be used; the message names the file and the problem."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


def frames_problem(frames: Any) -> str | None:
    """None if `frames` is a valid (T, 7) frame array, else what is wrong with it."""
    arr = np.asarray(frames)
    if arr.ndim != 2 or arr.shape[1] != 7:
        return f"frames have shape {arr.shape}, expected (T, 7)"
    if arr.shape[0] < 2:
        return f"only {arr.shape[0]} frame(s), expected at least 2"
    if not np.issubdtype(arr.dtype, np.floating):
        return f"frames have dtype {arr.dtype}, expected floating point"
    if not np.all(np.isfinite(arr)):
        return "frames contain NaN or infinite values"
    norms = np.linalg.norm(arr[:, 3:].astype(np.float64), axis=1)
    worst = float(np.max(np.abs(norms - 1.0)))
    if worst > QUAT_NORM_TOL:
        return f"quaternion norms deviate from 1 by up to {worst:.3g} (tolerance {QUAT_NORM_TOL})"
    return None


def _to_attr(value: Any) -> Any:
    if isinstance(value, np.ndarray) and value.dtype.kind in "US":
        return str(value)
    return value


def _from_attr(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    return value


def save_demos(
    path: str | os.PathLike[str],
    demos: Sequence[Demonstration | FloatArray],
    task: str,
    split: str,
    seed: int,
    frame_spacing_m: float | None = None,
) -> Path:
    """Write `demos` (Demonstrations or bare (T, 7) arrays) to `path` atomically; returns it.

    Raises ValueError for an unknown task/split or invalid frames (nothing is written), and
    leaves no temporary file behind if anything fails, KeyboardInterrupt included.
    """
    from silo.envs.geometry import DEMO_FRAME_SPACING_M

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r} (expected one of {', '.join(TASKS)})")
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r} (expected one of {', '.join(SPLITS)})")
    items = [d if isinstance(d, Demonstration) else Demonstration(np.asarray(d), task, i) for i, d in enumerate(demos)]
    for i, demo in enumerate(items):
        problem = frames_problem(demo.frames)
        if problem is not None:
            raise ValueError(f"demonstration {i}: {problem}")
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["task"] = task
            f.attrs["split"] = split
            f.attrs["generator_seed"] = int(seed)
            f.attrs["demonstrator"] = task_spec(task).demonstrator
            f.attrs["units"] = "m"
            f.attrs["frame_spacing_m"] = float(DEMO_FRAME_SPACING_M if frame_spacing_m is None else frame_spacing_m)
            f.attrs["num_demos"] = len(items)
            group = f.create_group("demos")
            for i, demo in enumerate(items):
                g = group.create_group(f"{i:04d}")
                g.create_dataset("frames", data=np.asarray(demo.frames, dtype=np.float32))
                g.attrs["num_frames"] = len(demo)
                for key, value in demo.meta.items():
                    if key != "num_frames":
                        g.attrs[key] = _to_attr(value)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; a demo file is ordinary data
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    with contextlib.suppress(OSError):  # make the rename itself durable
        dir_fd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)
    return target


def _open(path: Path) -> h5py.File:
    if not path.exists():
        raise DemoFileError(path, "no such file")
    if not path.is_file():
        raise DemoFileError(path, "not a regular file")
    try:
        if not h5py.is_hdf5(path):
            raise DemoFileError(path, "not an HDF5 file")
        return h5py.File(path, "r")
    except DemoFileError:
        raise
    except (OSError, RuntimeError, ValueError) as exc:
        raise DemoFileError(path, f"corrupt or truncated HDF5 file ({exc})") from None


def _header(path: Path, f: h5py.File, task: str | None = None) -> dict[str, Any]:
    attrs = {k: _from_attr(v) for k, v in f.attrs.items()}
    if "schema_version" not in attrs:
        raise DemoFileError(path, "missing schema_version attribute")
    version = attrs["schema_version"]
    if not isinstance(version, int) or isinstance(version, bool) or version != SCHEMA_VERSION:
        raise DemoFileError(path, f"unsupported schema_version {version!r} (expected {SCHEMA_VERSION})")
    if attrs.get("task") not in TASKS:
        raise DemoFileError(path, f"unknown task {attrs.get('task')!r} (expected one of {', '.join(TASKS)})")
    if "split" in attrs and attrs["split"] not in SPLITS:
        raise DemoFileError(path, f"unknown split {attrs['split']!r}")
    units = task_spec(str(attrs["task"])).units
    if "units" in attrs and attrs["units"] != units:
        raise DemoFileError(path, f"units are {attrs['units']!r}, expected {units!r}")
    if task is not None and attrs["task"] != task_spec(task).demo_task:
        expected = task_spec(task).demo_task
        uses = "" if expected == task else f" (it uses the demonstrations of {expected!r})"
        raise DemoFileError(path, f"demonstrations of task {attrs['task']!r}, but the run's task is {task!r}{uses}")
    return attrs


def read_header(path: str | os.PathLike[str], task: str | None = None) -> dict[str, Any]:
    """The validated root attributes of a demonstration file (see the module docstring); with
    `task`, `DemoFileError` if the file holds another task's demonstrations."""
    p = Path(path)
    with _open(p) as f:
        try:
            return _header(p, f, task)
        except DemoFileError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise DemoFileError(p, f"corrupt or truncated HDF5 file ({exc})") from None


def load_demos(path: str | os.PathLike[str], task: str | None = None) -> list[Demonstration]:
    """Every demonstration in `path`, fully validated, in file order.

    Raises `DemoFileError` for a missing, non-HDF5, corrupt or truncated file, a wrong or
    missing schema_version, an unknown task (or, given the run's `task`, another one than it),
    units other than the task's, a missing or empty `demos` group, or any frames that are not
    (T >= 2, 7), not finite, or whose quaternions are not unit norm.
    """
    p = Path(path)
    with _open(p) as f:
        try:
            attrs = _header(p, f, task)
            task = str(attrs["task"])
            if "demos" not in f or not isinstance(f["demos"], h5py.Group):
                raise DemoFileError(p, "missing 'demos' group")
            group = f["demos"]
            names = list(group.keys())
            if not names:
                raise DemoFileError(p, "the 'demos' group is empty")
            if any(not n.isdigit() for n in names) or sorted(int(n) for n in names) != list(range(len(names))):
                raise DemoFileError(p, "demonstrations are not numbered 0000, 0001, ... without gaps")
            demos = []
            for name in sorted(names, key=int):
                item = group[name]
                if not isinstance(item, h5py.Group) or "frames" not in item:
                    raise DemoFileError(p, f"demos/{name} has no 'frames' dataset")
                frames = item["frames"][()]
                problem = frames_problem(frames)
                if problem is not None:
                    raise DemoFileError(p, f"demos/{name}: {problem}")
                meta = {k: _from_attr(v) for k, v in item.attrs.items()}
                demos.append(Demonstration(np.asarray(frames, dtype=np.float32), task, int(name), meta))
        except DemoFileError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError, TypeError) as exc:
            raise DemoFileError(p, f"corrupt or truncated HDF5 file ({exc})") from None
    if "num_demos" in attrs and attrs["num_demos"] != len(demos):
        raise DemoFileError(p, f"holds {len(demos)} demonstrations, its header says {attrs['num_demos']}")
    return demos
