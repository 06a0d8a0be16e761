"""Furniture assembly on plain MuJoCo (no fakes): API, reach bound, grasping, solvability, demos.

Two scripted closed-loop controllers show the task is feasible: `assemble` does both phases
from the env's own start, and `follow_demo` plays SILO's part with a window of 5 (farthest
frame in the window that a top grasp can hold) and reaches every train demonstration's final
frame within the 150 steps, while a frame-by-frame follower is stuck at the first infeasible
frame. About 10 s on 2 busy cores; the env's speed is measured by `bench/furniture_speed.py`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import silo.envs  # noqa: F401  (registers the tasks)
from silo.demos import furniture_script as fs
from silo.demos.format import load_demos, read_header, save_demos
from silo.demos.splits import generate_split
from silo.envs import furniture_layout as lay
from silo.envs import make_task
from silo.envs.furniture import FurnitureAssemblyEnv

REPO = Path(__file__).resolve().parents[1]
ENV_ID = "silo/FurnitureAssembly-v2"
WINDOW = 5


@pytest.fixture(scope="module")
def env() -> Iterator[FurnitureAssemblyEnv]:
    e = FurnitureAssemblyEnv()
    yield e
    e.close()


@pytest.fixture(scope="module")
def train() -> list[Any]:
    return generate_split("furniture-assembly", "train")


def act(move: Any = (0, 0, 0), rot: Any = (0, 0, 0), grip: float = 1.0) -> np.ndarray:
    return np.concatenate([move, rot, [grip]]).astype(np.float32)


def track(obs: np.ndarray, info: dict[str, Any], target: np.ndarray, carry_z: float = 0.0) -> np.ndarray:
    """Grasp the current part at its centre, then drive it to pose `target` (7,) with the cursor.

    `carry_z` > 0 keeps the part that much above the target until it is over it and turned.
    """
    pose, cursor = obs[:7].astype(float), obs[7:10].astype(float)
    if not info["grasped"]:
        return act(np.clip((pose[:3] - cursor) / lay.MOVE_SCALE_M, -1, 1))
    rot = lay.rotvec_from_quat(lay.quat_mul(target[3:], lay.quat_conj(pose[3:])))
    desired = target[:3] + lay.quat_to_mat(target[3:]) @ lay.quat_to_mat(pose[3:]).T @ (cursor - pose[:3])
    if np.linalg.norm(pose[:2] - target[:2]) > 0.01 or np.linalg.norm(rot) > 0.1:
        desired[2] += carry_z
    return act(np.clip((desired - cursor) / lay.MOVE_SCALE_M, -1, 1), np.clip(rot / lay.ROTATE_SCALE_RAD, -1, 1))


def assemble(env: FurnitureAssemblyEnv, seed: int) -> tuple[dict[int, int], dict[str, Any], list[Any]]:
    """Both phases by `track` with an 8 cm carry height: (step each phase finished at, last info, steps)."""
    obs, info = env.reset(seed=seed)
    done_at: dict[int, int] = {}
    history = []
    for t in range(env.max_episode_steps):
        goal = lay.A_TARGET_POSE if info["phase"] == 1 else lay.b_target_pose(env.part_pose("part_a"))
        obs, _, terminated, truncated, info = env.step(track(obs, info, goal, carry_z=0.08))
        history.append((obs, info, env.part_pose("part_b")))
        if info["phase_done"] and info["phase"] not in done_at:
            done_at[info["phase"]] = t + 1
        if info["assembled"] or terminated or truncated:
            break
    return done_at, info, history


def follow_demo(env: FurnitureAssemblyEnv, demo: Any, seed: int, window: int) -> tuple[bool, int, list[int]]:
    """SILO with an oracle meta policy: (final frame reached, env steps, frames reached).

    The meta choice is the farthest frame of the window, in the env's current phase, whose
    centre is at most `CARRIED_Z_MAX` high; the low level is `track`. As in `silo.rollout`, an
    unreached sub-goal ends the episode when time runs out.
    """
    frames, phase2_start = demo.frames, int(demo.meta["phase2_start"])
    emb = FurnitureAssemblyEnv.embed_frames(frames)
    obs, info = env.reset(seed=seed)
    last, steps = -1, 0
    reached: list[int] = []
    while True:
        hi = min(last + window, len(frames) - 1)
        if info["phase"] == 1 and not info["phase_done"]:
            hi = min(hi, phase2_start - 1)
        cands = [j for j in range(last + 1, hi + 1) if frames[j, 2] <= lay.CARRIED_Z_MAX] or [last + 1]
        goal = cands[-1]
        while np.linalg.norm(info["achieved_goal"] - emb[goal]) >= FurnitureAssemblyEnv.subgoal_threshold_m:
            obs, _, terminated, truncated, info = env.step(track(obs, info, frames[goal].astype(float)))
            steps += 1
            if terminated or truncated:
                return False, steps, reached
        reached.append(goal)
        last = goal
        if goal == len(frames) - 1:
            return True, steps, reached


# --- API ---------------------------------------------------------------------------------------
def test_spaces_attributes_and_registration(env: FurnitureAssemblyEnv) -> None:
    assert env.observation_space.shape == (10,) and env.observation_space.dtype == np.float32
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, shape=(7,), dtype=np.float32)
    assert (env.max_episode_steps, env.goal_dim, env.subgoal_threshold_m) == (150, 9, 0.02)
    obs, info = env.reset(seed=0)
    assert obs.shape == (10,) and obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert info["achieved_goal"].shape == (9,) and info["phase"] == 1 and not info["grasped"]
    np.testing.assert_allclose(obs[7:], obs[:3])  # v2: the cursor starts at part A's centre
    obs1, _ = FurnitureAssemblyEnv(cursor_at_part=False).reset(seed=0)  # v1's fixed start
    np.testing.assert_allclose(obs1[7:], lay.CURSOR_START)
    np.testing.assert_allclose(np.linalg.norm(obs[3:7]), 1.0, atol=1e-6)
    made = gym.make(ENV_ID)
    assert isinstance(made.unwrapped, FurnitureAssemblyEnv)
    made.close()
    assert isinstance(make_task("furniture-assembly"), FurnitureAssemblyEnv)
    with pytest.raises(ValueError):
        env.step(np.zeros(6))
    with pytest.raises(ValueError):
        env.step(np.full(7, np.nan))


def test_gymnasium_check_env() -> None:
    check_env(FurnitureAssemblyEnv(), skip_render_check=True)


def test_truncates_at_150_steps_and_is_deterministic(env: FurnitureAssemblyEnv) -> None:
    actions = np.random.default_rng(3).uniform(-1, 1, (150, 7)).astype(np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=11)
        trace = [obs]
        for t, a in enumerate(actions):
            obs, reward, terminated, truncated, _ = env.step(a)
            trace.append(obs)
            assert reward == 0.0 and not terminated
            assert truncated == (t == 149)
        runs.append(np.array(trace))
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize(
    ("rotvec", "translation", "expected_m"),
    [
        ((0, 0, 0), (0.02 / np.sqrt(3), 0, 0), 0.02),  # pure translation: 11.5 mm
        ((0.4, 0, 0), (0, 0, 0), 0.02 * np.sin(0.2) / 0.2),  # about the part's x: chord of 0.40 rad
        ((0, 0, 0.02 / (np.sqrt(2) * 0.05)), (0, 0, 0), None),  # about z: 0.28 rad
    ],
)
def test_keypoint_threshold_figures(rotvec: Any, translation: Any, expected_m: float | None) -> None:
    pose = np.array([0.05, -0.02, 0.1, *lay.yaw_quat(0.3)])
    moved = np.concatenate([pose[:3] + translation, lay.quat_mul(pose[3:], lay.quat_from_rotvec(rotvec))])
    dist = float(np.linalg.norm(lay.keypoints(moved) - lay.keypoints(pose)))
    angle = float(np.linalg.norm(rotvec))
    assert dist == pytest.approx(expected_m if expected_m is not None else 0.02 * np.sin(angle / 2) / (angle / 2))


# --- reach and grasp -----------------------------------------------------------------------------
def test_reach_box_bounds_cursor_and_carried_part(env: FurnitureAssemblyEnv) -> None:
    low, high = env.reach_box()
    env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(act((1, 1, 1), grip=-1))
    np.testing.assert_allclose(obs[7:], high)
    for _ in range(40):
        obs, *_ = env.step(act((-1, -1, -1), grip=-1))
    np.testing.assert_allclose(obs[7:], low)
    obs, info = env.reset(seed=0)
    highest = 0.0
    for _ in range(40):  # grasp A, then pull it up as far as the cursor goes (no overshoot either)
        obs, _, _, _, info = env.step(track(obs, info, np.array([*obs[:2], 1.0, 1, 0, 0, 0])))
        highest = max(highest, float(obs[2]))
    assert info["grasped"] and obs[9] == pytest.approx(high[2])
    assert highest <= lay.REACH_HIGH[2] + lay.GRASP_RADIUS_M < lay.MAX_FEASIBLE_Z


def test_grasp_attach_carry_release(env: FurnitureAssemblyEnv) -> None:
    obs, info = env.reset(seed=0, options={"cursor_pos": np.array([0.0, 0.0, 0.1])})
    a_start, b_start = env.part_pose("part_a"), env.part_pose("part_b")
    obs, _, _, _, info = env.step(act())  # grip far from A: nothing attaches
    assert not info["grasped"]
    obs, info = env.reset(seed=0, options={"cursor_pos": b_start[:3] + [0, 0, 0.01]})
    for _ in range(10):  # B is not the current part in phase 1: it cannot be picked up
        obs, _, _, _, info = env.step(act((0, 0, 1)))
    assert not info["grasped"]
    np.testing.assert_allclose(env.part_pose("part_b")[:3], b_start[:3], atol=1e-3)
    obs, info = env.reset(seed=0, options={"cursor_pos": a_start[:3] + [0, 0, 0.01]})
    obs, _, _, _, info = env.step(act())
    assert info["grasped"]
    for _ in range(8):
        obs, _, _, _, info = env.step(act((0.5, 0, 1)))
    for _ in range(3):
        obs, _, _, _, info = env.step(act())
    lifted = env.part_pose("part_a")
    assert lifted[2] > a_start[2] + 0.12 and lifted[0] > a_start[0] + 0.06
    assert np.linalg.norm(obs[7:] - lifted[:3]) == pytest.approx(0.01, abs=2e-3)  # the offset it was grasped at
    for _ in range(30):
        obs, _, _, _, info = env.step(act(grip=-1))
    assert not info["grasped"]
    assert env.part_pose("part_a")[2] == pytest.approx(a_start[2], abs=2e-3)  # back on the table


# --- feasibility ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_scripted_controller_assembles_both_phases(env: FurnitureAssemblyEnv, seed: int) -> None:
    done_at, info, history = assemble(env, seed)
    assert info["assembled"] and set(done_at) == {1, 2} and done_at[2] <= 150
    t1 = done_at[1] - 1
    _, info1, _ = history[t1]  # the step phase 1 finished still shows A, snapped onto its goal
    assert info1["phase"] == 1 and info1["phase_done"]
    np.testing.assert_allclose(info1["achieved_goal"], lay.keypoints(lay.A_TARGET_POSE), atol=1e-6)
    obs2, info2, b_pose = history[t1 + 1]  # the next one shows B
    assert info2["phase"] == 2 and not info2["phase_done"]
    # the cursor was handed to B at the switch, so it held B from its first phase-2 step
    assert np.linalg.norm(obs2[7:] - obs2[:3]) < lay.GRASP_RADIUS_M
    np.testing.assert_allclose(obs2[:7], b_pose, atol=1e-6)
    np.testing.assert_allclose(env.part_pose("part_a"), lay.A_TARGET_POSE, atol=1e-3)  # A stayed locked
    np.testing.assert_allclose(env.part_pose("part_b"), lay.b_target_pose(lay.A_TARGET_POSE), atol=1e-3)


def test_demos_are_followable_with_window_5_but_not_frame_by_frame(env: FurnitureAssemblyEnv, train: list[Any]) -> None:
    steps = []
    for i, demo in enumerate(train):
        ok, n, reached = follow_demo(env, demo, seed=100 + i, window=WINDOW)
        assert ok, f"train demo {i}: stuck after frames {reached}"
        steps.append(n)
    print(f"\nwindow-5 oracle: final frame reached in all {len(train)} train demos, {min(steps)}-{max(steps)} steps")
    for i, demo in enumerate(train[:3]):
        ok, _, reached = follow_demo(env, demo, seed=100 + i, window=1)
        first_infeasible = int(np.argmax(lay.infeasible_frames(demo.frames)))
        assert not ok and max(reached) < first_infeasible


# --- demonstrations ----------------------------------------------------------------------------
def test_demo_splits_counts_determinism_and_infeasible_frames(train: list[Any]) -> None:
    test = generate_split("furniture-assembly", "test")
    assert len(train) == 20 and len(test) == 100
    again = generate_split("furniture-assembly", "train", num=3)
    for a, b in zip(train[:3], again, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
    assert not any(np.array_equal(a.frames, b.frames) for a in train for b in test[:20])
    for demo in train + test:
        phase, split = demo.meta["phase"], demo.meta["phase2_start"]
        assert phase.shape == (len(demo),) and set(phase[:split]) == {1} and set(phase[split:]) == {2}
        high = demo.frames[:, 2] > lay.CARRIED_Z_MAX
        for part in (slice(0, split), slice(split, None)):  # an excursion in each phase, short enough to skip
            assert lay.infeasible_frames(demo.frames[part]).any()
            assert fs.longest_run(high[part]) <= WINDOW - 1
        np.testing.assert_allclose(demo.frames[split - 1], lay.A_TARGET_POSE, atol=1e-6)
        np.testing.assert_allclose(demo.frames[-1], lay.b_target_pose(lay.A_TARGET_POSE), atol=1e-6)
        np.testing.assert_allclose(demo.frames[split], demo.meta["part_b_start"], atol=1e-6)


def test_demo_file_round_trip(tmp_path: Path, train: list[Any]) -> None:
    path = save_demos(tmp_path / "furniture-train.h5", train, "furniture-assembly", "train", seed=0)
    loaded = load_demos(path)
    assert read_header(path)["task"] == "furniture-assembly" and len(loaded) == 20
    for a, b in zip(train, loaded, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_array_equal(a.meta["phase"], b.meta["phase"])
        assert b.meta["phase2_start"] == a.meta["phase2_start"] and b.meta["seed"] == a.meta["seed"]


def test_cli_generates_a_furniture_file(tmp_path: Path) -> None:
    from silo.cli import main

    out = tmp_path / "f.h5"
    args = ["demos", "generate", "--task", "furniture-assembly", "--split", "test", "--num", "2", "--quiet"]
    assert main([*args, "--out", str(out)]) == 0
    assert len(load_demos(out)) == 2


def test_frame_embedding_matches_env_achieved_goal(env: FurnitureAssemblyEnv, train: list[Any]) -> None:
    demo = train[0]
    emb = FurnitureAssemblyEnv.embed_frames(demo.frames)
    split = demo.meta["phase2_start"]
    assert emb.shape == (len(demo), 9)
    for i in (0, 5, split // 2, split - 1):  # phase 1 frames: A's pose
        _, info = env.reset(seed=0, options={"part_a_pose": demo.frames[i].astype(float)})
        np.testing.assert_allclose(info["achieved_goal"], emb[i], atol=1e-6)
    for i in (split, split + 5, len(demo) - 1):  # phase 2 frames: B's pose
        _, info = env.reset(seed=0, options={"phase": 2, "part_b_pose": demo.frames[i].astype(float)})
        assert info["phase"] == 2
        np.testing.assert_allclose(info["achieved_goal"], emb[i], atol=1e-6)


def test_speed_bench_reports_steps_per_cpu_second(tmp_path: Path) -> None:
    """The env's speed target (> 300 steps per CPU second) is checked by `bench/furniture_speed.py`;
    here a short run of it shows it measures and records the figure."""
    out = tmp_path / "furniture_speed.json"
    done = subprocess.run(
        [sys.executable, str(REPO / "bench" / "furniture_speed.py"), "--steps", "300", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode in (0, 1), done.stderr  # 1: ran, but missed the target on this machine
    result = json.loads(out.read_text())
    assert result["steps"] == 300 and result["steps_per_cpu_s"] > 0 and result["steps_per_wall_s"] > 0
    assert result["meets_target"] == (result["steps_per_cpu_s"] > 300) == (done.returncode == 0)
    assert "env steps per CPU second" in done.stdout
