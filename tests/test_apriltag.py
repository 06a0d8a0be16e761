"""`silo demos record-video`: AprilTag frames of a MuJoCo-rendered block back into its true path.

A plain MuJoCo scene (`tests/apriltag_scene.py`) films a 5 cm block carrying tag36h11 id 5
from a tilted camera (320x240, fovy 40 degrees); the block slides and turns along a known path.
The frames go to a folder (and to an MJPG video), the CLI tracks them, and the recovered block
centres must match the true ones within 5 mm. Then: occluded / out-of-view frames are reported
and dropped, too few detections fail without leaving a file, and bad arguments are named.
About 15 s on 2 cores (rendering is EGL on the CPU).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from apriltag_scene import BLOCK_HALF_SIZE_M, TagBlockScene, tag_family, tag_image

from silo.cli import main
from silo.demos.format import Demonstration, load_demos, read_header
from silo.demos.video import (
    CameraIntrinsics,
    TagDetector,
    TagPose,
    format_indices,
    mat_to_quat,
    new_detector,
    object_frame,
    parse_camera_pose,
    quat_to_mat,
    release_detector,
    track_video,
)

REPO = Path(__file__).resolve().parents[1]
TAG_ID = 5
NUM_FRAMES = 20
TOL_M = 0.005


def true_path(n: int = NUM_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """Block centres (n, 3) m and yaws (n,) rad: an arc 12 cm long, 4 cm high, turning 0.6 rad."""
    s = np.linspace(0.0, 1.0, n)
    xyz = np.stack([-0.06 + 0.12 * s, 0.04 * np.sin(np.pi * s), np.full(n, BLOCK_HALF_SIZE_M)], axis=1)
    return xyz, 0.6 * s


@pytest.fixture(scope="module")
def scene() -> Iterator[TagBlockScene]:
    with TagBlockScene(tag_id=TAG_ID) as sc:
        yield sc


def _write(folder: Path, frames: list[np.ndarray]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{i}.png"), frame)  # unpadded: natural order must still hold
    return folder


@pytest.fixture(scope="module")
def clean_frames(scene: TagBlockScene) -> list[np.ndarray]:
    xyz, yaw = true_path()
    return [scene.render((p[0], p[1]), a) for p, a in zip(xyz, yaw, strict=True)]


@pytest.fixture(scope="module")
def clean_folder(clean_frames: list[np.ndarray], tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _write(tmp_path_factory.mktemp("clean") / "frames", clean_frames)


def _cli_args(scene: TagBlockScene, out: Path, *extra: str, pose: str | None = None) -> list[str]:
    if pose is None:
        pose = ",".join(f"{v:.9f}" for v in scene.camera_pose().ravel())
    return [
        "--tag-family", "tag36h11",
        "--tag-size-m", f"{scene.tag_size_m}",
        "--intrinsics", ",".join(f"{v:.6f}" for v in scene.intrinsics()),
        "--tag-offset-m", f"0,0,{scene.tag_face_above_centre_m}",
        "--camera-pose", pose,
        "--out", str(out),
        *extra,
    ]  # fmt: skip


def _run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "silo", "demos", "record-video", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env, timeout=120)


def _errors(demo: Demonstration, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(demo.positions.astype(np.float64) - truth, axis=1)


def _yaws(demo: Demonstration) -> np.ndarray:
    """Yaw of each frame's quaternion (rad), checking the block stays upright."""
    rots = np.array([quat_to_mat(q) for q in demo.quaternions.astype(np.float64)])
    assert np.all(rots[:, 2, 2] > np.cos(np.deg2rad(5.0))), "recovered block is tilted by > 5 degrees"
    return np.arctan2(rots[:, 1, 0], rots[:, 0, 0])


# --- the tag images ---------------------------------------------------------------------------


@pytest.mark.parametrize("tag_id", [0, 1, TAG_ID, 42, 586])
def test_tag_image_is_the_family_code(tag_id: int) -> None:
    fam = tag_family("tag36h11")
    assert len(fam.codes) == 587 and fam.total_width == 10
    image = tag_image(tag_id, fam, pixels_per_cell=8)
    # OpenCV's aruco copy of tag36h11 is an independent source of the same bits (black border +
    # data), stored turned by 180 degrees; the detector below and the yaw checks pin the orientation.
    aruco = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), tag_id, 8)
    assert np.array_equal(np.rot90(image[8:-8:8, 8:-8:8] > 0, 2), aruco > 0)
    found = new_detector("tag36h11").detect(np.pad(image, 16, constant_values=255))
    assert [(d.tag_id, d.hamming) for d in found] == [(tag_id, 0)]


def test_pose_conversion() -> None:
    rot = quat_to_mat(np.array([0.9, 0.1, -0.3, 0.2]))
    assert np.allclose(rot.T @ rot, np.eye(3)) and np.isclose(np.linalg.det(rot), 1.0)
    assert np.allclose(quat_to_mat(mat_to_quat(rot)), rot)
    pose7 = parse_camera_pose("0.1,0.2,0.3,0.9,0.1,-0.3,0.2")
    assert np.allclose(parse_camera_pose(",".join(map(str, pose7.ravel()))), pose7)
    # A tag facing the camera 0.5 m ahead, with the object 2 cm behind it, camera 1 m above the
    # origin looking straight down (optical frame: x = world x, y = -world y, z = -world z).
    tag = TagPose(TAG_ID, np.eye(3), np.array([0.01, 0.02, 0.5]), 100.0, 0)
    camera = np.eye(4)
    camera[:3, :3], camera[:3, 3] = np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0]
    frame = object_frame(tag, camera, np.array([0.0, 0.0, 0.02]))
    assert np.allclose(frame[:3], [0.01, -0.02, 0.48])
    assert np.allclose(frame[3:], [1.0, 0.0, 0.0, 0.0])  # the object frame is the world's
    assert format_indices([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"


# --- recovering the path --------------------------------------------------------------------------


def test_record_video_recovers_block_path(scene: TagBlockScene, clean_folder: Path, tmp_path: Path) -> None:
    out = tmp_path / "video-demos.h5"
    proc = _run_cli(str(clean_folder), *_cli_args(scene, out, "--frame-spacing-m", "0"))
    assert proc.returncode == 0, proc.stderr
    assert "tag lost" not in proc.stdout
    header = read_header(out)
    assert header["task"] == "obstacle-push" and header["split"] == "train" and header["frame_spacing_m"] == 0.0
    (demo,) = load_demos(out)
    xyz, yaw = true_path()
    err = _errors(demo, xyz)
    yaw_err = np.degrees(np.abs(_yaws(demo) - yaw))
    print(
        f"recovered {len(demo)} frames: position error max {1000 * err.max():.2f} mm, mean "
        f"{1000 * err.mean():.2f} mm; yaw error max {yaw_err.max():.2f} deg"
    )
    assert len(demo) == NUM_FRAMES and err.max() < TOL_M
    assert yaw_err.max() < 2.0
    assert list(demo.meta["frame_indices"]) == list(range(NUM_FRAMES))
    assert demo.meta["source"] == "apriltag-video" and demo.meta["num_lost_frames"] == 0
    assert np.allclose(demo.meta["goal_xy"], demo.positions[-1, :2])


def test_default_thinning_and_quaternion_camera_pose(scene: TagBlockScene, clean_folder: Path, tmp_path: Path) -> None:
    """In-process, default --frame-spacing-m (2.5 cm) and the camera pose as x,y,z,qw,qx,qy,qz."""
    camera = scene.camera_pose()
    pose = ",".join(f"{v:.9f}" for v in [*camera[:3, 3], *mat_to_quat(camera[:3, :3])])
    out = tmp_path / "thinned.h5"
    assert main(["demos", "record-video", str(clean_folder), *_cli_args(scene, out, pose=pose)]) == 0
    (demo,) = load_demos(out)
    kept = np.asarray(demo.meta["frame_indices"])
    xyz, _ = true_path()
    assert kept[0] == 0 and kept[-1] == NUM_FRAMES - 1 and 3 <= len(kept) < NUM_FRAMES
    assert _errors(demo, xyz[kept]).max() < TOL_M
    steps = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1)
    assert np.all(steps[:-1] >= 0.025 - 1e-6)


def test_video_file_input(scene: TagBlockScene, clean_frames: list[np.ndarray], tmp_path: Path) -> None:
    video = tmp_path / "push.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (scene.width, scene.height))
    assert writer.isOpened()
    for frame in clean_frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()
    detector = TagDetector("tag36h11", scene.tag_size_m, CameraIntrinsics(*scene.intrinsics()), TAG_ID)
    track = track_video(video, detector, scene.camera_pose(), (0.0, 0.0, scene.tag_face_above_centre_m))
    xyz, _ = true_path()
    err = np.linalg.norm(track.frames[:, :3] - xyz, axis=1)
    print(f"MJPG video: position error max {1000 * err.max():.2f} mm, mean {1000 * err.mean():.2f} mm")
    assert track.num_read == NUM_FRAMES and not track.lost and err.max() < TOL_M


def test_lost_frames_are_reported_and_dropped(scene: TagBlockScene, tmp_path: Path) -> None:
    xyz, yaw = true_path()
    occluded, out_of_view = {6, 7, 15}, {11, 12}
    frames = []
    for i, (p, a) in enumerate(zip(xyz, yaw, strict=True)):
        if i in out_of_view:
            frames.append(scene.render((0.6, 0.0), a))
        else:
            frames.append(scene.render((p[0], p[1]), a, occluder_xy=(p[0], p[1]) if i in occluded else None))
    folder = _write(tmp_path / "frames", frames)
    out = tmp_path / "lost.h5"
    proc = _run_cli(str(folder), *_cli_args(scene, out, "--frame-spacing-m", "0", "--tag-id", str(TAG_ID)))
    assert proc.returncode == 0, proc.stderr
    assert "tag lost in 5 of 20 frames, dropped: 6-7, 11-12, 15" in proc.stdout
    (demo,) = load_demos(out)
    kept = [i for i in range(NUM_FRAMES) if i not in occluded | out_of_view]
    assert list(demo.meta["frame_indices"]) == kept and demo.meta["num_lost_frames"] == 5
    assert _errors(demo, xyz[kept]).max() < TOL_M


def test_too_few_detections_fail_and_leave_no_file(scene: TagBlockScene, tmp_path: Path) -> None:
    frames = [scene.render((0.0, 0.0))] + [scene.render((0.6, 0.0)) for _ in range(4)]
    folder = _write(tmp_path / "frames", frames)
    out = tmp_path / "out" / "demo.h5"
    out.parent.mkdir()
    out.write_bytes(b"previous file")
    proc = _run_cli(str(folder), *_cli_args(scene, out, "--min-frames", "3"))
    assert proc.returncode == 1
    assert "detected in only 1 of 5 frames, at least 3 needed" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert out.read_bytes() == b"previous file" and sorted(out.parent.iterdir()) == [out]


# --- bad inputs ----------------------------------------------------------------------------------


def _main_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        rc = main(["demos", "record-video", *argv])
    except SystemExit as exc:  # argparse refusing an argument
        rc = int(exc.code or 0)
    return rc, capsys.readouterr().err


GOOD = {"--tag-size-m": "0.04", "--intrinsics": "300,300,160,120"}


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--intrinsics", "300,300,160", "must be 4 numbers"),
        ("--intrinsics", "a,b,c,d", "comma-separated numbers"),
        ("--intrinsics", "0,300,160,120", "must be positive"),
        ("--tag-size-m", "0", "positive length"),
        ("--tag-size-m", "-0.04", "positive length"),
        ("--tag-size-m", "nan", "positive length"),
        ("--tag-offset-m", "0,0", "3 numbers"),
        ("--camera-pose", "1,2,3", "16 or 7 numbers"),
        ("--camera-pose", ",".join(["2"] * 12 + ["0", "0", "0", "1"]), "does not hold a rotation"),
        ("--camera-pose", "0,0,0,0,0,0,0", "quaternion is zero"),
    ],
)
def test_bad_arguments_are_named(
    flag: str, value: str, message: str, clean_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = {**GOOD, flag: value, "--out": str(tmp_path / "x.h5")}
    rc, err = _main_error([str(clean_folder), *[t for kv in args.items() for t in kv]], capsys)
    assert rc == 2 and f"argument {flag}" in err and message in err, err
    assert not (tmp_path / "x.h5").exists()


def test_bad_inputs_are_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    flags = [t for kv in {**GOOD, "--out": str(tmp_path / "x.h5")}.items() for t in kv]
    rc, err = _main_error([str(tmp_path / "missing.mp4"), *flags], capsys)
    assert rc == 2 and "INPUT" in err and "missing.mp4: no such file or folder" in err
    (tmp_path / "empty").mkdir()
    rc, err = _main_error([str(tmp_path / "empty"), *flags], capsys)
    assert rc == 2 and "folder holds no image files" in err
    (tmp_path / "notes.mp4").write_text("not a video")
    rc, err = _main_error([str(tmp_path / "notes.mp4"), *flags], capsys)
    assert rc == 2 and "cannot open it as a video" in err
    rc, err = _main_error([str(tmp_path / "empty"), *flags, "--tag-family", "tag99h1"], capsys)
    assert rc == 2 and "--tag-family 'tag99h1'" in err
    rc, err = _main_error([str(tmp_path / "empty"), *flags, "--min-frames", "1"], capsys)
    assert rc == 2 and "--min-frames must be >= 2" in err
    assert not (tmp_path / "x.h5").exists()


def test_release_detector_frees_in_order_and_disarms_del() -> None:
    """pupil_apriltags' own __del__ frees the tag families before the detector that still reads
    them (an intermittent segfault seen in this suite); release_detector must leave __del__ nothing,
    and new_detector's detectors (TagDetector's too) must free themselves safely when collected."""
    image = np.pad(tag_image(TAG_ID, tag_family("tag36h11"), pixels_per_cell=8), 16, constant_values=255)
    for _ in range(30):
        detector = new_detector("tag36h11")
        assert [d.tag_id for d in detector.detect(image)] == [TAG_ID]
        release_detector(detector)
        assert detector.tag_detector_ptr is None and detector.tag_families == {}
        release_detector(detector)  # twice is a no-op
        del detector  # __del__ now does nothing
    for _ in range(30):  # no explicit release: __del__ frees in order
        assert [d.tag_id for d in new_detector("tag36h11").detect(image)] == [TAG_ID]
        TagDetector("tag36h11", 0.05, CameraIntrinsics(500.0, 500.0, 64.0, 64.0))
