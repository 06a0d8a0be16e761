"""Demonstrations from video: the block's AprilTag, frame by frame, into a demonstration file.

    silo demos record-video INPUT [INPUT ...] --tag-size-m S --intrinsics fx,fy,cx,cy --out FILE
        [--tag-family tag36h11] [--tag-id N] [--task obstacle-push] [--split train]
        [--tag-offset-m dx,dy,dz] [--camera-pose 16 numbers | x,y,z,qw,qx,qy,qz]
        [--frame-spacing-m M] [--min-frames N] [--quad-decimate D]

This is how the paper records its real-world demonstrations (App. A.3): a person moves the block,
a camera films the AprilTag stuck on it. Each INPUT (a video file OpenCV can decode, or a folder
of image files taken in natural name order) becomes one demonstration. Frames conventions, all
lengths in metres:

- camera frame: the OpenCV / AprilTag optical frame, x right, y down, z along the optical axis;
  the intrinsics fx, fy, cx, cy are in pixels of the frames as read.
- tag frame (AprilTag 3): origin at the tag centre, x toward the tag's right edge, y toward its
  bottom edge, z into the tag face. `--tag-offset-m` is the object centre in this frame, so a tag
  centred on the top of a 5 cm cube has offset ``0,0,0.025``.
- object frame: the tag frame turned 180 degrees about its x axis (x right, y toward the tag's
  top edge, z out of the face): for a tag lying face up with its top edge toward the block's +y,
  that is the block's own frame.
- `--camera-pose` is T_world_camera (p_world = R p_camera + t); default identity, i.e. the frames
  are written in the camera frame.

Frames where the wanted tag is not detected are reported (their 0-based indices) and dropped; an
INPUT with fewer than `--min-frames` detections fails the command and nothing is written (the file
is written once, atomically, by `save_demos`). Detected frames are thinned like the scripted
demonstrations (one per `--frame-spacing-m` of block travel; 0 keeps every frame).
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from silo.arrays import FloatArray, ImageArray, IntArray
from silo.demos.format import SPLITS, TASKS, Demonstration, save_demos

__all__ = [
    "IMAGE_SUFFIXES",
    "R_TAG_OBJECT",
    "CameraIntrinsics",
    "RecordVideoError",
    "TagDetector",
    "TagPose",
    "TooFewDetectionsError",
    "VideoTrack",
    "add_record_video_parser",
    "cmd_record_video",
    "format_indices",
    "mat_to_quat",
    "new_detector",
    "object_frame",
    "parse_camera_pose",
    "parse_intrinsics",
    "parse_vector",
    "quat_to_mat",
    "read_frames",
    "release_detector",
    "thin_by_spacing",
    "track_video",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
"""Files of an image folder that are read as frames (case-insensitive); others are ignored."""

R_TAG_OBJECT = np.diag([1.0, -1.0, -1.0])
"""The object frame's axes in the tag frame: the tag frame turned 180 degrees about x."""

ROTATION_TOL = 1e-4
"""A `--camera-pose` rotation must satisfy |R^T R - I| and |det R - 1| below this."""


class RecordVideoError(ValueError):
    """An input that cannot become a demonstration; the message names the input and the problem."""


class TooFewDetectionsError(RecordVideoError):
    """The input decoded, but the tag was detected in too few of its frames."""


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels: focal lengths fx, fy and principal point cx, cy."""

    fx: float
    fy: float
    cx: float
    cy: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.fx, self.fy, self.cx, self.cy)


@dataclass(frozen=True)
class TagPose:
    """One detection: the tag's pose in the camera frame (R (3, 3), t (3,) m) and its quality."""

    tag_id: int
    rotation: FloatArray
    translation: FloatArray
    decision_margin: float
    hamming: int


@dataclass
class VideoTrack:
    """The object's frames recovered from one input.

    `frames` (T, 7) float32 are the kept object poses (world xyz m + quaternion w-x-y-z);
    `frame_indices` (T,) the input frames they come from; `lost` the input frames without a
    detection of the tag; `num_read` how many frames the input had.
    """

    source: str
    frames: FloatArray
    frame_indices: IntArray
    lost: list[int] = field(default_factory=list)
    num_read: int = 0
    num_detected: int = 0


def parse_vector(text: str, n: int | Sequence[int], what: str = "value") -> FloatArray:
    """`text` as comma- (or space-) separated finite floats; `n` is the allowed count(s)."""
    counts = (n,) if isinstance(n, int) else tuple(n)
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise ValueError(
            f"{what} must be {' or '.join(map(str, counts))} comma-separated numbers, got {text!r}"
        ) from None
    if len(values) not in counts:
        raise ValueError(f"{what} must be {' or '.join(map(str, counts))} numbers, got {len(values)} in {text!r}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{what} must be finite, got {text!r}")
    return values


def parse_intrinsics(text: str) -> CameraIntrinsics:
    """``fx,fy,cx,cy`` in pixels; focal lengths must be positive, the principal point >= 0."""
    fx, fy, cx, cy = (float(v) for v in parse_vector(text, 4, "intrinsics fx,fy,cx,cy"))
    if fx <= 0 or fy <= 0:
        raise ValueError(f"focal lengths fx, fy must be positive, got {text!r}")
    if cx < 0 or cy < 0:
        raise ValueError(f"principal point cx, cy must be >= 0 pixels, got {text!r}")
    return CameraIntrinsics(fx, fy, cx, cy)


def quat_to_mat(q: FloatArray) -> FloatArray:
    """Rotation matrix of the quaternion w-x-y-z `q` (normalised first; must be non-zero)."""
    norm = float(np.linalg.norm(q))
    if norm < 1e-9:
        raise ValueError("quaternion is zero")
    w, x, y, z = np.asarray(q, dtype=np.float64) / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def mat_to_quat(rot: FloatArray) -> FloatArray:
    """Unit quaternion w-x-y-z (w >= 0) of the rotation matrix `rot` (3, 3)."""
    m = np.asarray(rot, dtype=np.float64)
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    quat: FloatArray = np.array(q) / np.linalg.norm(q)
    return quat if quat[0] >= 0 else -quat


def parse_camera_pose(text: str) -> FloatArray:
    """T_world_camera (4, 4) from 16 numbers (row-major) or ``x,y,z,qw,qx,qy,qz`` (m, quaternion).

    A 4x4 must have a proper rotation (orthonormal, det +1, within `ROTATION_TOL`) and last row
    0 0 0 1; a quaternion is normalised but must be non-zero.
    """
    values = parse_vector(text, (16, 7), "camera pose")
    if len(values) == 7:
        pose = np.eye(4)
        pose[:3, :3] = quat_to_mat(values[3:])
        pose[:3, 3] = values[:3]
        return pose
    pose = values.reshape(4, 4)
    rot = pose[:3, :3]
    if not np.allclose(pose[3], [0, 0, 0, 1], atol=1e-9):
        raise ValueError(f"camera pose 4x4 must end with the row 0,0,0,1, got {pose[3].tolist()}")
    if np.max(np.abs(rot.T @ rot - np.eye(3))) > ROTATION_TOL or abs(np.linalg.det(rot) - 1.0) > ROTATION_TOL:
        raise ValueError("camera pose 4x4 does not hold a rotation (orthonormal, determinant +1)")
    return pose


def object_frame(tag: TagPose, camera_pose: FloatArray, tag_offset_m: FloatArray) -> FloatArray:
    """The object's frame (7,): world xyz (m) of tag pose + offset, quaternion w-x-y-z of the object.

    position = T_world_camera (t + R offset); orientation = R_world_camera R R_TAG_OBJECT.
    """
    centre_cam = tag.translation + tag.rotation @ np.asarray(tag_offset_m, dtype=np.float64)
    position = camera_pose[:3, :3] @ centre_cam + camera_pose[:3, 3]
    quat = mat_to_quat(camera_pose[:3, :3] @ tag.rotation @ R_TAG_OBJECT)
    return np.concatenate([position, quat])


def release_detector(detector: Any) -> None:
    """Free a `pupil_apriltags.Detector`'s C objects: the detector first, then its tag families.

    The bindings' own `__del__` frees the families first, and the C detector's destroy then reads
    them: an intermittent segfault (pupil-labs/apriltags issues #46 and #34; the fix, pull request
    #65, is not released). This frees them in the C library's order and disarms `__del__`
    (`tag_detector_ptr` None). Safe to call twice. Detectors made by `new_detector` call it from
    their `__del__`, so they need no explicit release.
    """
    ptr = getattr(detector, "tag_detector_ptr", None)
    if ptr is None:
        return
    detector.tag_detector_ptr = None
    lib = detector.libc
    lib.apriltag_detector_destroy.restype = None
    lib.apriltag_detector_destroy(ptr)
    for family, handle in detector.tag_families.items():
        destroy = getattr(lib, f"{family}_destroy")
        destroy.restype = None
        destroy(handle)
    detector.tag_families = {}


@functools.cache
def _detector_class() -> type:
    import pupil_apriltags

    class _Detector(pupil_apriltags.Detector):  # type: ignore[misc]  # pupil_apriltags ships no types: its classes are Any
        def __del__(self) -> None:
            release_detector(self)

    return _Detector


def new_detector(families: str, **kwargs: Any) -> Any:
    """A `pupil_apriltags.Detector(families, **kwargs)` that frees its C objects safely when it is
    garbage collected (`release_detector`). Use it instead of the bare class everywhere."""
    return _detector_class()(families=families, **kwargs)


class TagDetector:
    """A `pupil_apriltags.Detector` for one family that returns the wanted tag's pose per frame.

    `tag_id` None accepts a frame with exactly one tag of the family and refuses (RecordVideoError)
    a frame with several, which would make the track ambiguous.
    """

    def __init__(
        self,
        family: str,
        tag_size_m: float,
        intrinsics: CameraIntrinsics,
        tag_id: int | None = None,
        quad_decimate: float = 1.0,
    ) -> None:
        try:
            self._detector = new_detector(family, quad_decimate=quad_decimate)
        except ImportError as exc:  # a declared dependency; say how to get it rather than fail obscurely
            raise RecordVideoError(f"pupil-apriltags is not installed ({exc}); pip install pupil-apriltags") from None
        except Exception as exc:  # the bindings raise a bare Exception for an unknown family
            raise RecordVideoError(f"--tag-family {family!r}: {exc}") from None
        self.family, self.tag_size_m, self.intrinsics, self.tag_id = family, tag_size_m, intrinsics, tag_id

    def detect(self, gray: ImageArray) -> TagPose | None:
        """The wanted tag's pose in `gray` (H, W) uint8, or None if it is not (reliably) seen."""
        found = self._detector.detect(
            np.ascontiguousarray(gray, dtype=np.uint8),
            estimate_tag_pose=True,
            camera_params=self.intrinsics.as_tuple(),
            tag_size=self.tag_size_m,
        )
        if self.tag_id is not None:
            found = [d for d in found if d.tag_id == self.tag_id]
        elif len({d.tag_id for d in found}) > 1:
            ids = sorted({int(d.tag_id) for d in found})
            raise RecordVideoError(f"several tags (ids {ids}) in one frame: pass --tag-id")
        if not found:
            return None
        best = max(found, key=lambda d: float(d.decision_margin))
        return TagPose(
            tag_id=int(best.tag_id),
            rotation=np.asarray(best.pose_R, dtype=np.float64),
            translation=np.asarray(best.pose_t, dtype=np.float64).reshape(3),
            decision_margin=float(best.decision_margin),
            hamming=int(best.hamming),
        )


def _natural_key(path: Path) -> list[Any]:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", path.name)]


def read_frames(path: str | Path) -> Iterator[ImageArray]:
    """Grayscale uint8 frames (H, W) of a video file or of the images in a folder, in order.

    Raises RecordVideoError for a missing path, a folder without image files, an unreadable
    image, or a file OpenCV cannot open as a video.
    """
    import cv2

    p = Path(path)
    if not p.exists():
        raise RecordVideoError(f"INPUT {p}: no such file or folder")
    if p.is_dir():
        images = sorted(
            (f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file()), key=_natural_key
        )
        if not images:
            raise RecordVideoError(f"INPUT {p}: folder holds no image files ({', '.join(IMAGE_SUFFIXES)})")
        for image in images:
            gray = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
            if gray is None:
                raise RecordVideoError(f"INPUT {p}: cannot read image {image.name}")
            yield cast(ImageArray, gray)  # IMREAD_GRAYSCALE reads 8 bits per pixel
        return
    capture = cv2.VideoCapture(str(p))
    try:
        if not capture.isOpened():
            raise RecordVideoError(f"INPUT {p}: OpenCV cannot open it as a video")
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            gray = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            yield cast(ImageArray, gray)  # OpenCV decodes video frames to 8 bits per channel
    finally:
        capture.release()


def thin_by_spacing(positions: FloatArray, spacing_m: float, final_min_m: float = 0.01) -> IntArray:
    """Indices into `positions` (T, 3) keeping one frame per `spacing_m` of block travel.

    Keeps the first frame, each frame >= `spacing_m` (straight line, so detection jitter of a
    resting block does not add up to travel) from the last kept one, and the last frame, which
    replaces the last kept one if within `final_min_m` of it. `spacing_m` 0 keeps every frame.
    """
    n = len(positions)
    if spacing_m <= 0 or n <= 2:
        return np.arange(n)
    kept = [0]
    for i in range(1, n):
        if np.linalg.norm(positions[i] - positions[kept[-1]]) >= spacing_m:
            kept.append(i)
    if kept[-1] != n - 1:
        if len(kept) > 1 and np.linalg.norm(positions[-1] - positions[kept[-1]]) < final_min_m:
            kept[-1] = n - 1
        else:
            kept.append(n - 1)
    return np.array(kept)


def track_video(
    path: str | Path,
    detector: TagDetector,
    camera_pose: FloatArray | None = None,
    tag_offset_m: Sequence[float] = (0.0, 0.0, 0.0),
    min_frames: int = 2,
    frame_spacing_m: float = 0.0,
) -> VideoTrack:
    """Detect the tag in every frame of `path` and turn the detections into object frames.

    Raises RecordVideoError (nothing is returned) if fewer than max(2, `min_frames`) frames have
    a detection.
    """
    pose = np.eye(4) if camera_pose is None else np.asarray(camera_pose, dtype=np.float64)
    offset = np.asarray(tag_offset_m, dtype=np.float64)
    frames, indices, lost = [], [], []
    num_read = 0
    for i, gray in enumerate(read_frames(path)):
        num_read = i + 1
        try:
            tag = detector.detect(gray)
        except RecordVideoError as exc:
            raise RecordVideoError(f"INPUT {path}, frame {i}: {exc}") from None
        if tag is None:
            lost.append(i)
            continue
        frames.append(object_frame(tag, pose, offset))
        indices.append(i)
    needed = max(2, min_frames)
    if len(frames) < needed:
        what = f"tag id {detector.tag_id}" if detector.tag_id is not None else f"a {detector.family} tag"
        raise TooFewDetectionsError(
            f"INPUT {path}: {what} was detected in only {len(frames)} of {num_read} frames, "
            f"at least {needed} needed (check --tag-family, --tag-id, focus and lighting)"
        )
    all_frames = np.array(frames)
    keep = thin_by_spacing(all_frames[:, :3], frame_spacing_m)
    return VideoTrack(
        source=str(path),
        frames=all_frames[keep].astype(np.float32),
        frame_indices=np.array(indices)[keep],
        lost=lost,
        num_read=num_read,
        num_detected=len(frames),
    )


def format_indices(indices: Sequence[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` as ``0-2, 5, 7-8``."""
    runs: list[str] = []
    start = prev = None
    for i in [*indices, None]:
        if i is not None and prev is not None and i == prev + 1:
            prev = i
            continue
        if start is not None:
            runs.append(str(start) if start == prev else f"{start}-{prev}")
        start = prev = i
    return ", ".join(runs)


def _arg(parse: Any, what: str) -> Any:
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = what  # argparse names it in "invalid <name> value" messages
    return convert


def _positive(text: str) -> float:
    value = float(text)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"must be a positive length in metres, got {text!r}")
    return value


def _spacing(text: str) -> float:
    value = float(text)
    if not np.isfinite(value) or value < 0:
        raise ValueError(f"must be >= 0 metres, got {text!r}")
    return value


def add_record_video_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add `record-video` to the `silo demos` subparsers (see the module docstring)."""
    rec: argparse.ArgumentParser = subparsers.add_parser(
        "record-video", help="record demonstrations from videos of an AprilTag on the block (paper App. A.3)"
    )
    rec.add_argument("inputs", nargs="+", metavar="INPUT", help="video file or folder of images; one demo each")
    rec.add_argument("--tag-family", default="tag36h11", help="AprilTag family (default: tag36h11)")
    rec.add_argument("--tag-id", type=int, default=None, help="follow this tag id (default: the only tag seen)")
    rec.add_argument(
        "--tag-size-m", required=True, type=_arg(_positive, "tag size"), help="edge of the tag's black square (m)"
    )
    rec.add_argument(
        "--intrinsics", required=True, type=_arg(parse_intrinsics, "intrinsics"), help="fx,fy,cx,cy in pixels"
    )
    rec.add_argument(
        "--tag-offset-m",
        type=_arg(lambda t: parse_vector(t, 3, "tag offset dx,dy,dz"), "offset"),
        default=np.zeros(3),
        help="object centre in the tag frame (x right, y down, z into the tag), m (default: 0,0,0)",
    )
    rec.add_argument(
        "--camera-pose",
        type=_arg(parse_camera_pose, "camera pose"),
        default=None,
        help="T_world_camera: 16 numbers row-major or x,y,z,qw,qx,qy,qz (default: identity, camera frame)",
    )
    rec.add_argument("--task", choices=TASKS, default="obstacle-push", help="task recorded in the file")
    rec.add_argument("--split", choices=SPLITS, default="train", help="split recorded in the file (default: train)")
    rec.add_argument(
        "--frame-spacing-m",
        type=_arg(_spacing, "spacing"),
        default=None,
        help="keep one frame per this much block travel; 0 keeps every detected frame (default: as generated demos)",
    )
    rec.add_argument("--min-frames", type=int, default=2, help="fewest detected frames per input (default: 2)")
    rec.add_argument("--quad-decimate", type=float, default=1.0, help="detector decimation; >1 is faster, less exact")
    rec.add_argument("--out", required=True, help="HDF5 demonstration file to write (atomically)")
    rec.set_defaults(func=cmd_record_video)
    return rec


def cmd_record_video(args: argparse.Namespace) -> int:
    """Track every input, then write them all as one file; exit 2 on bad input, 1 on too few detections."""
    if args.min_frames < 2:
        print(
            f"error: --min-frames must be >= 2 (a demonstration has at least 2 frames), got {args.min_frames}",
            file=sys.stderr,
        )
        return 2
    missing = [p for p in args.inputs if not Path(p).exists()]
    if missing:
        print(f"error: INPUT {missing[0]}: no such file or folder", file=sys.stderr)
        return 2
    spacing = args.frame_spacing_m
    if spacing is None:
        from silo.envs.geometry import DEMO_FRAME_SPACING_M

        spacing = DEMO_FRAME_SPACING_M
    try:
        detector = TagDetector(args.tag_family, args.tag_size_m, args.intrinsics, args.tag_id, args.quad_decimate)
        demos = []
        for n, source in enumerate(args.inputs):
            track = track_video(source, detector, args.camera_pose, args.tag_offset_m, args.min_frames, spacing)
            if track.lost:
                print(
                    f"{source}: tag lost in {len(track.lost)} of {track.num_read} frames, dropped: "
                    f"{format_indices(track.lost)}"
                )
            end = track.frames[-1, :3]
            print(
                f"{source}: {track.num_detected} of {track.num_read} frames detected, {len(track.frames)} kept, "
                f"ends at ({end[0]:+.3f}, {end[1]:+.3f}, {end[2]:.3f}) m",
                flush=True,
            )
            meta: dict[str, Any] = {
                "seed": -1,  # not re-creatable from a seed
                "source": "apriltag-video",
                "input": str(source),
                "tag_family": args.tag_family,
                "tag_size_m": float(args.tag_size_m),
                "frame_indices": track.frame_indices.astype(np.int64),
                "num_input_frames": track.num_read,
                "num_lost_frames": len(track.lost),
            }
            if args.task == "obstacle-push":  # the task the demo shows: where the block ends
                meta["goal_xy"] = end[:2].astype(np.float64)
            else:
                meta["target_xyz"] = end.astype(np.float64)
            demos.append(Demonstration(track.frames, args.task, n, meta))
    except RecordVideoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1 if isinstance(exc, TooFewDetectionsError) else 2
    path = save_demos(args.out, demos, args.task, args.split, seed=0, frame_spacing_m=spacing)
    print(f"wrote {len(demos)} {args.task} {args.split} demonstrations from video to {path}")
    return 0
