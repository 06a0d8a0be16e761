"""Baxter demonstrations on real robosuite/MuJoCo, their HDF5 format, and `silo demos`.

Three demonstrations per task are recorded once (module fixtures) and checked for what SILO
needs of them: the push goes through the obstacle's square and ends at its goal, the
pick-and-place leaves the Sawyer's reach box and ends inside it. Then: determinism, keyframe
thinning, save/load, every bad-file case `load_demos` must refuse, atomic writes, and the CLI.
About 25 s on 2 cores.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from silo.demos import baxter, pick_script, push_script
from silo.demos import format as fmt
from silo.demos.format import DEFAULT_SPLITS, DemoFileError, Demonstration, load_demos, save_demos
from silo.demos.splits import demo_seeds, generate_split
from silo.envs import geometry as geo

REPO = Path(__file__).resolve().parents[1]
N = 3


@pytest.fixture(scope="module")
def push_demos() -> list[Demonstration]:
    return generate_split("obstacle-push", "train", num=N)


@pytest.fixture(scope="module")
def pick_demos() -> list[Demonstration]:
    return generate_split("pick-and-place", "train", num=N)


@pytest.fixture
def good_file(tmp_path: Path, pick_demos: list[Demonstration]) -> Path:
    return save_demos(tmp_path / "good.h5", pick_demos, "pick-and-place", "train", 0)


def _write_raw(path: Path, frames: np.ndarray, **attrs: Any) -> Path:
    """A hand-made file: valid header unless overridden, one demo with `frames`."""
    header = {"schema_version": 1, "task": "obstacle-push", "split": "train", "units": "m"}
    header.update(attrs)
    with h5py.File(path, "w") as f:
        for key, value in header.items():
            if value is not None:
                f.attrs[key] = value
        f.create_group("demos/0000").create_dataset("frames", data=frames)
    return path


def _frames(t: int = 4) -> np.ndarray:
    frames = np.zeros((t, 7), dtype=np.float32)
    frames[:, 0] = np.linspace(0.0, 0.1, t)
    frames[:, 3] = 1.0
    return frames


# -- the demonstrations themselves -----------------------------------------------------------
def _check_frames(demo: Demonstration) -> None:
    assert demo.frames.dtype == np.float32 and demo.frames.ndim == 2 and demo.frames.shape[1] == 7
    assert len(demo) >= 4
    assert fmt.frames_problem(demo.frames) is None
    steps = np.linalg.norm(np.diff(demo.positions, axis=0), axis=1)
    assert steps.max() < 0.06  # thinned, but no teleports


def test_push_demos_cross_the_obstacle_and_reach_the_goal(push_demos: list[Demonstration]) -> None:
    centre = geo.push_obstacle_center()[:2]
    reach = geo.BLOCK_HALF_SIZE[:2] + geo.OBSTACLE_HALF_SIZE[:2]
    for demo in push_demos:
        _check_frames(demo)
        overlap = np.all(np.abs(demo.positions[:, :2] - centre) < reach, axis=1)
        assert overlap.any(), "the block's square never overlaps the obstacle's square"
        assert push_script.longest_run(overlap) <= push_script.MAX_HIDDEN_RUN
        start = demo.positions[0]
        assert np.linalg.norm(start[:2]) <= geo.PUSH_START_RADIUS_M + 1e-6
        goal = np.asarray(demo.meta["goal_xy"])
        assert geo.PUSH_GOAL_X_RANGE[0] <= goal[0] <= geo.PUSH_GOAL_X_RANGE[1]
        assert geo.PUSH_GOAL_Y_RANGE[0] <= goal[1] <= geo.PUSH_GOAL_Y_RANGE[1]
        assert np.linalg.norm(demo.positions[-1, :2] - goal) < 0.015
        assert np.all(np.abs(demo.positions[:, 2] - geo.BLOCK_REST_Z) < 0.01)  # pushed, never lifted


def test_pick_demos_leave_the_reach_box_and_end_inside(pick_demos: list[Demonstration]) -> None:
    low, high = geo.pick_reach_box()
    for demo in pick_demos:
        _check_frames(demo)
        inside = np.all((demo.positions >= low) & (demo.positions <= high), axis=1)
        assert not inside.all(), "no frame outside the Sawyer's reach"
        assert inside[-1], "the last frame is outside the Sawyer's reach"
        np.testing.assert_allclose(demo.positions[0], [0.0, 0.0, geo.BLOCK_REST_Z], atol=2e-3)
        milestone, target = np.asarray(demo.meta["milestone_xyz"]), np.asarray(demo.meta["target_xyz"])
        assert geo.PICK_MILESTONE_ABS_Y_RANGE[0] <= abs(milestone[1]) <= geo.PICK_MILESTONE_ABS_Y_RANGE[1]
        assert np.min(np.linalg.norm(demo.positions - milestone, axis=1)) < 0.015
        assert np.linalg.norm(demo.positions[-1] - target) < 0.015
        heights = demo.positions[-1, 2] - geo.TABLE_TOP_Z
        assert geo.PICK_HEIGHT_RANGE[0] - 0.01 <= heights <= geo.PICK_HEIGHT_RANGE[1] + 0.01
        # Infeasible (> 2 cm beyond any reachable block centre) frames exist, and every window of
        # 5 after a feasible frame holds a frame within 1 cm of the reach box (paper: skip 1-4).
        assert np.any(np.abs(demo.positions[:, 1]) > high[1] + 0.03)
        out = np.abs(demo.positions[:, 1]) > high[1] + pick_script.OUT_OF_REACH_MARGIN_M
        runs = np.diff(np.flatnonzero(np.concatenate([[True], ~out, [True]]))) - 1
        assert runs.max() <= pick_script.MAX_SKIP


@pytest.mark.parametrize(
    ("ys", "problem"),
    [
        ([0.0, 0.05, 0.09, 0.12, 0.14, 0.13, 0.115, 0.08, 0.0], None),
        ([0.0, 0.05, 0.09, 0.12, 0.14, 0.145, 0.13, 0.115, 0.08, 0.0], "5 consecutive frames out of reach"),
    ],
)
def test_pick_check_bounds_the_out_of_reach_run(ys: list[float], problem: str | None) -> None:
    z = geo.TABLE_TOP_Z + 0.065
    frames = np.zeros((len(ys), 7), dtype=np.float32)
    frames[:, 1], frames[:, 2], frames[:, 3] = ys, z, 1.0
    frames[0, 2] = geo.BLOCK_REST_Z
    meta = {"milestone_xyz": np.array([0.0, 0.14, z]), "target_xyz": np.array([0.0, 0.0, z])}
    got = pick_script.check(frames, meta)
    assert got == problem if problem is None else problem in str(got)


def test_same_seed_same_frames(push_demos: list[Demonstration], pick_demos: list[Demonstration]) -> None:
    # Re-recorded after other episodes ran in the same scene: order must not matter.
    again = baxter.record_push_demo(push_demos[1].meta["seed"])
    np.testing.assert_array_equal(again, push_demos[1].frames)
    again = baxter.record_pick_place_demo(pick_demos[0].meta["seed"])
    np.testing.assert_array_equal(again, pick_demos[0].frames)


def test_train_and_test_splits_differ(push_demos: list[Demonstration]) -> None:
    train = demo_seeds(DEFAULT_SPLITS["train"].seed, DEFAULT_SPLITS["train"].num)
    test = demo_seeds(DEFAULT_SPLITS["test"].seed, DEFAULT_SPLITS["test"].num)
    assert not set(train) & set(test)
    assert [d.meta["seed"] for d in push_demos] == train[:N]  # a prefix does not depend on num
    first_test = generate_split("obstacle-push", "test", num=1)[0]
    for demo in push_demos:
        assert demo.frames.shape != first_test.frames.shape or not np.allclose(demo.frames, first_test.frames)


@pytest.mark.parametrize(
    ("trace", "expected"),
    [
        # at rest, then 1 cm steps: keep the first, each one 2.5 cm of travel on, the last
        ([0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9.5], [0, 5, 8, 11]),
        # the end 0.5 cm after a kept frame replaces it
        ([0, 1, 2, 3, 3.5], [0, 4]),
        # a single resting pose still gives first and last
        ([0, 0], [0, 1]),
    ],
)
def test_keyframes_thin_by_path_length(trace: list[float], expected: list[int]) -> None:
    poses = np.zeros((len(trace), 7))
    poses[:, 0] = np.array(trace) * 0.01
    poses[:, 3] = 1.0
    poses[:, 6] = np.arange(len(trace))  # tag each pose with its index
    kept = baxter.keyframes(poses, spacing_m=0.025)
    assert kept[:, 6].astype(int).tolist() == expected


def test_keyframes_keep_anchors() -> None:
    poses = np.zeros((8, 7))
    poses[:, 0] = np.arange(8) * 0.01
    poses[:, 3] = 1.0
    poses[:, 6] = np.arange(8)
    assert baxter.keyframes(poses, spacing_m=0.025, anchors=[1])[:, 6].astype(int).tolist() == [0, 1, 4, 7]


# -- the file format -------------------------------------------------------------------------
def test_save_load_roundtrip(tmp_path: Path, push_demos: list[Demonstration]) -> None:
    path = save_demos(tmp_path / "push.h5", push_demos, "obstacle-push", "train", 0)
    loaded = load_demos(path)
    assert [d.index for d in loaded] == list(range(N))
    for a, b in zip(push_demos, loaded, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.positions, b.positions)
        assert b.task == "obstacle-push"
        assert b.meta["seed"] == a.meta["seed"] and b.meta["num_frames"] == len(a)
        np.testing.assert_array_equal(b.meta["goal_xy"], a.meta["goal_xy"])
        assert b.meta["arm"] in ("right", "left")
    header = fmt.read_header(path)
    assert header["schema_version"] == 1 and header["split"] == "train" and header["generator_seed"] == 0
    assert header["demonstrator"] == "baxter" and header["units"] == "m"
    assert header["frame_spacing_m"] == pytest.approx(geo.DEMO_FRAME_SPACING_M)


def test_truncated_file(tmp_path: Path, good_file: Path) -> None:
    data = good_file.read_bytes()
    for size in (len(data) // 2, 3000, 100):
        cut = tmp_path / f"cut{size}.h5"
        cut.write_bytes(data[:size])
        with pytest.raises(DemoFileError, match=str(cut)):
            load_demos(cut)


def test_random_bytes(tmp_path: Path) -> None:
    path = tmp_path / "noise.h5"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    with pytest.raises(DemoFileError, match="not an HDF5 file") as err:
        load_demos(path)
    assert str(path) in str(err.value) and isinstance(err.value, ValueError)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DemoFileError, match="no such file"):
        load_demos(tmp_path / "absent.h5")


@pytest.mark.parametrize(
    ("attrs", "problem"),
    [
        ({"schema_version": 2}, "schema_version"),
        ({"schema_version": None}, "missing schema_version"),
        ({"task": "juggling"}, "unknown task"),
    ],
)
def test_bad_header(tmp_path: Path, attrs: dict[str, Any], problem: str) -> None:
    path = _write_raw(tmp_path / "bad.h5", _frames(), **attrs)
    with pytest.raises(DemoFileError, match=problem) as err:
        load_demos(path)
    assert str(path) in str(err.value)


def test_wrong_schema_version_in_a_written_file(good_file: Path) -> None:
    with h5py.File(good_file, "r+") as f:
        f.attrs["schema_version"] = 7
    with pytest.raises(DemoFileError, match=rf"{good_file}: unsupported schema_version 7"):
        load_demos(good_file)


def _nan_frames() -> np.ndarray:
    frames = _frames()
    frames[2, 1] = np.nan
    return frames


def _long_quaternion() -> np.ndarray:
    frames = _frames()
    frames[1, 3:] = [1.0, 0.1, 0.0, 0.0]
    return frames


@pytest.mark.parametrize(
    ("frames", "problem"),
    [
        (np.zeros((5, 6), dtype=np.float32), r"shape \(5, 6\)"),
        (np.zeros((5, 7, 1), dtype=np.float32), "shape"),
        (_frames(1), "at least 2"),
        (_nan_frames(), "NaN"),
        (_long_quaternion(), "quaternion"),
    ],
)
def test_bad_frames(tmp_path: Path, frames: np.ndarray, problem: str) -> None:
    path = _write_raw(tmp_path / "frames.h5", frames)
    with pytest.raises(DemoFileError, match=problem) as err:
        load_demos(path)
    assert str(path) in str(err.value)


def test_missing_demos_group(tmp_path: Path) -> None:
    path = tmp_path / "empty.h5"
    with h5py.File(path, "w") as f:
        f.attrs["schema_version"] = 1
        f.attrs["task"] = "pick-and-place"
    with pytest.raises(DemoFileError, match="missing 'demos' group"):
        load_demos(path)


def test_save_refuses_invalid_frames(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="NaN"):
        save_demos(tmp_path / "x.h5", [_nan_frames()], "obstacle-push", "train", 0)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("exc", [RuntimeError("disk on fire"), KeyboardInterrupt()])
def test_atomic_write_leaves_old_file_and_no_temp(
    tmp_path: Path,
    good_file: Path,
    push_demos: list[Demonstration],
    monkeypatch: pytest.MonkeyPatch,
    exc: BaseException,
) -> None:
    before = good_file.read_bytes()

    def fail(fd: int) -> None:
        raise exc

    monkeypatch.setattr(fmt.os, "fsync", fail)  # after the data is written, before the rename
    with pytest.raises(type(exc)):
        save_demos(good_file, push_demos, "obstacle-push", "train", 0)
    assert good_file.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.h5"]


def test_atomic_write_fails_midway(tmp_path: Path, push_demos: list[Demonstration]) -> None:
    broken = Demonstration(push_demos[0].frames, "obstacle-push", 1, {"unstorable": object()})
    with pytest.raises(TypeError):
        save_demos(tmp_path / "new.h5", [push_demos[0], broken], "obstacle-push", "train", 0)
    assert list(tmp_path.iterdir()) == []


def test_frames_digest_tracks_frames_not_file_layout(tmp_path: Path, pick_demos: list[Demonstration]) -> None:
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    save_demos(a, pick_demos, "pick-and-place", "train", 0)
    save_demos(b, pick_demos, "pick-and-place", "train", 7)  # other header, same frames
    digest = fmt.frames_digest(load_demos(a))
    assert digest == fmt.frames_digest(load_demos(b)) == fmt.frames_digest(pick_demos)
    assert len(digest) == 64
    moved = [Demonstration(d.frames.copy(), d.task, d.index) for d in pick_demos]
    moved[-1].frames[-1, 0] += 1e-6  # one coordinate of one frame
    first_two = pick_demos[:2]
    split = [  # the same frames, the boundary between demos moved by one frame
        Demonstration(first_two[0].frames[:-1], "pick-and-place", 0),
        Demonstration(np.concatenate([first_two[0].frames[-1:], first_two[1].frames]), "pick-and-place", 1),
    ]
    cases = {  # name: (changed demos, the demos they must be told apart from)
        "one coordinate": (moved, pick_demos),
        "order": (pick_demos[::-1], pick_demos),
        "one demo fewer": (pick_demos[:-1], pick_demos),
        "frame moved across demos": (split, first_two),
    }
    for case, (changed, reference) in cases.items():
        assert fmt.frames_digest(changed) != fmt.frames_digest(reference), case


# -- the command line ------------------------------------------------------------------------
def test_cli_generate_and_inspect(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from silo.cli import main

    out = tmp_path / "pp.h5"
    assert (
        main(["demos", "generate", "--task", "pick-and-place", "--split", "test", "--num", "1", "--out", str(out)]) == 0
    )
    assert "[1/1]" in capsys.readouterr().out
    assert main(["demos", "inspect", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["task"] == "pick-and-place" and info["split"] == "test" and info["num_demos"] == 1
    assert info["generator_seed"] == DEFAULT_SPLITS["test"].seed
    assert info["frames_per_demo"]["min"] >= 4 and info["path_length_m"]["min"] > 0.2
    assert info["frames_sha256"] == fmt.frames_digest(load_demos(out))
    assert main(["demos", "inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames per demo" in text and info["frames_sha256"] in text


def test_cli_inspect_corrupt_file_exits_2(tmp_path: Path, good_file: Path) -> None:
    bad = tmp_path / "corrupt.h5"
    bad.write_bytes(good_file.read_bytes()[:2000])
    if (REPO / "silo" / "__main__.py").exists():
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.run(
            [sys.executable, "-m", "silo", "demos", "inspect", str(bad)],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
            cwd=REPO,
        )
        code, stderr = proc.returncode, proc.stderr
    else:  # pragma: no cover - the package always ships __main__
        from silo.cli import main

        code, stderr = main(["demos", "inspect", str(bad)]), ""
    assert code == 2
    assert f"error: {bad}: " in stderr
    assert "Traceback" not in stderr


# -- retries (no simulation: a fake driver and script) ----------------------------------------
class _FakeDriver:
    arm = "right"

    def __init__(self) -> None:
        self.trace: list[np.ndarray] = []
        self.anchors: list[int] = []


def test_failed_attempts_retry_with_the_next_sub_seed(monkeypatch: pytest.MonkeyPatch) -> None:
    driver = _FakeDriver()
    monkeypatch.setattr(baxter, "_driver", lambda: driver)
    draws: list[float] = []

    def script(d: Any, rng: np.random.Generator) -> dict[str, Any]:
        draws.append(float(rng.uniform()))
        d.trace = [np.array([0.01 * i, 0, 0, 1, 0, 0, 0]) for i in range(10)]
        return {"draw": draws[-1]}

    def fail_twice(frames: np.ndarray, meta: dict[str, Any]) -> str | None:
        return "scripted failure" if len(draws) <= 2 else None

    _, meta = baxter._record(5, script, fail_twice)
    assert meta["attempt"] == 2 and meta["draw"] == draws[2] and len(set(draws)) == 3
    first = list(draws)
    draws.clear()
    baxter._record(np.random.SeedSequence(5), script, fail_twice)
    assert draws == first  # deterministic, and a SeedSequence acts like its int seed
    with pytest.raises(baxter.DemoScriptError, match=f"{baxter.MAX_ATTEMPTS} attempts for seed 5: scripted failure"):
        baxter._record(5, script, lambda frames, meta: "scripted failure")
