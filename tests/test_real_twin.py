"""The simulated twin of Obstacle push (Real) (paper App. A.3-A.4) and its hand-made demonstrations.

Real robosuite/MuJoCo, no fakes: the env's API and limits, that the obstacle really stops the
block, the out-of-boundary termination and its App. A.4 penalty in SILO's replay, the
demonstration splits (32 train, 20 test, 10-15 frames, all through the obstacle) and a scripted,
closed-loop push around the obstacle that reaches goals within 2.5 cm in 30 steps. About 8 s of CPU:
25 s wall on 2 cores next to two training runs, 65 s when the machine was fully loaded.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import silo.envs  # registers the tasks
from silo.demos import real_twin_script as demo_script
from silo.demos.format import load_demos, read_header, save_demos, split_spec
from silo.demos.splits import generate_split
from silo.envs import geometry as geo
from silo.envs import make_task
from silo.envs import real_twin as rt
from silo.evaluate import EVAL_SEED_BASE
from silo.replay import EpisodeReplay, LowEpisode
from silo.testing.twin_pusher import MOTION_PER_UNIT_M, TwinPusher

ENV_ID = "silo/ObstaclePushReal-v1"
TASK = "obstacle-push-real"


@pytest.fixture(scope="module")
def env() -> Iterator[Any]:
    e = gym.make(ENV_ID)
    yield e
    e.close()


@pytest.fixture(scope="module")
def splits() -> dict[str, list[Any]]:
    return {split: generate_split(TASK, split) for split in ("train", "test")}


# -- scripted closed-loop pusher (silo.testing.twin_pusher) -------------------------------


def _overlaps_obstacle(block_xy: np.ndarray, yaw: float, tol_m: float = 0.001) -> bool:
    """Whether the block's (turned) square footprint overlaps the obstacle's by more than `tol_m`
    (separating axes)."""
    center, half = rt.obstacle_center()[:2], rt.OBSTACLE_HALF_SIZE - tol_m
    c, s = np.cos(yaw), np.sin(yaw)
    block_axes = np.array([[c, s], [-s, c]])
    d = block_xy - center
    b = float(geo.BLOCK_HALF_SIZE[0])
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), *block_axes):
        block_r = b * (abs(axis @ block_axes[0]) + abs(axis @ block_axes[1]))
        if abs(d @ axis) >= block_r + half[0] * abs(axis[0]) + half[1] * abs(axis[1]):
            return False
    return True


# -- API ------------------------------------------------------------------------------------


def test_passes_gymnasium_env_checker(env: Any) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is")
        check_env(env.unwrapped)


def test_spaces_attributes_and_registration(env: Any) -> None:
    task = env.unwrapped
    assert isinstance(task, rt.ObstaclePushRealEnv)
    assert silo.envs.TASK_IDS[TASK] == ENV_ID
    assert env.observation_space.shape == (7,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (3,)
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert (task.goal_dim, task.subgoal_threshold_m, task.max_episode_steps) == (3, 0.025, 30)
    obs, info = env.reset(seed=0)
    assert obs.shape == (7,) and obs.dtype == np.float32
    assert info["achieved_goal"].shape == (3,) and info["t_max"] == 30
    np.testing.assert_allclose(info["achieved_goal"][:2], obs[:2], atol=1e-6)
    np.testing.assert_allclose(info["achieved_goal"][2], geo.BLOCK_REST_Z, atol=1e-3)
    np.testing.assert_allclose(obs[2] ** 2 + obs[3] ** 2, 1.0, atol=1e-5)  # sin, cos of the block yaw
    # Box on its mark, gripper 3 cm behind it (2 cm of sideways noise), pointing down.
    assert np.linalg.norm(obs[:2] - rt.BLOCK_START_XY) <= rt.BLOCK_START_NOISE_M + 1e-4
    gap = obs[0] - obs[4] - rt.GRIPPER_CONTACT_M
    assert gap == pytest.approx(rt.GRIPPER_BEHIND_M, abs=rt.BLOCK_START_NOISE_M + 1e-3)
    starts_y = np.array([env.reset(seed=s)[0][5] for s in range(8)])
    assert np.all(np.abs(starts_y) <= rt.GRIPPER_TANGENT_NOISE_M + 1e-4) and np.ptp(starts_y) > 0.01
    assert abs(obs[6]) < 1e-3
    assert isinstance(make_task(TASK), rt.ObstaclePushRealEnv)


def test_same_seed_and_actions_give_identical_observations() -> None:
    envs = [gym.make(ENV_ID), gym.make(ENV_ID)]
    try:
        actions = np.random.default_rng(7).uniform(-1, 1, size=(15, 3)).astype(np.float32)
        runs = []
        for e in envs:
            trace = [e.reset(seed=123)[0]]
            trace += [e.step(a)[0] for a in actions]
            runs.append(np.stack(trace))
        np.testing.assert_array_equal(runs[0], runs[1])
    finally:
        for e in envs:
            e.close()


def test_episode_truncates_after_30_steps(env: Any) -> None:
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for t in range(1, 31):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-0.3, 0.3, size=3).astype(np.float32))
        assert reward == 0.0 and not terminated
        assert truncated == (t == 30), f"step {t}"
        assert np.all(np.isfinite(obs)) and "early_termination_penalty" not in info


def test_gripper_rotation_is_clamped_at_30_degrees(env: Any) -> None:
    env.reset(seed=0)
    limit = np.rad2deg(rt.MAX_YAW_RAD)
    for sign in (1.0, -1.0):
        yaws = np.rad2deg([env.step(np.array([0.0, 0.0, sign], np.float32))[0][6] for _ in range(16)])
        assert np.max(sign * yaws) <= limit + 0.5  # never past 30 degrees
        assert sign * yaws[-1] == pytest.approx(limit, abs=1.0)  # but out to it
        held = np.rad2deg([env.step(np.zeros(3, np.float32))[0][6] for _ in range(3)])
        np.testing.assert_allclose(held, yaws[-1], atol=0.5)  # dtheta = 0 holds the yaw


def test_gripper_moves_straight_and_holds_its_height(env: Any) -> None:
    for move in ([0.0, 1.0], [1.0, 1.0]):
        obs, _ = env.reset(seed=0)
        start = obs[4:6].copy()
        heights = []
        for _ in range(4):
            obs, *_ = env.step(np.array([*move, 0.0], np.float32))
            heights.append(env.unwrapped._eef_pos()[2])
        travel = obs[4:6] - start
        cosine = travel @ np.array(move) / np.linalg.norm(travel) / np.linalg.norm(move)
        assert np.linalg.norm(travel) > 0.09 and cosine > 0.99  # ~2.9 cm a step, along the command
        assert np.max(np.abs(np.array(heights) - rt.PUSH_Z)) < 0.005


# -- obstacle and termination ---------------------------------------------------------------


def test_obstacle_and_reach_boxes(env: Any) -> None:
    center, half = env.unwrapped.obstacle_box()
    np.testing.assert_allclose(center[:2], [rt.BLOCK_START_XY[0] + 0.15, rt.BLOCK_START_XY[1]])
    np.testing.assert_allclose(half, [0.02, 0.025, 0.025])
    low, high = env.unwrapped.reach_box()
    np.testing.assert_allclose([low[2], high[2]], rt.PUSH_Z)


def test_obstacle_stops_a_block_pushed_straight_at_it(env: Any) -> None:
    obs, _ = env.reset(seed=0)
    fronts, heights = [], []
    for _ in range(25):
        want = obs[:2] + np.array([0.03 - rt.GRIPPER_CONTACT_M, 0.0])  # behind its centre, 3 cm on
        move = np.clip((want - obs[4:6]) / MOTION_PER_UNIT_M, -1, 1)
        obs, _, terminated, _, info = env.step(np.array([*move, 0.0], np.float32))
        assert not terminated
        yaw = float(np.arctan2(obs[2], obs[3]))
        fronts.append(obs[0] + geo.BLOCK_HALF_SIZE[0] * (abs(np.cos(yaw)) + abs(np.sin(yaw))))  # block's +x extent
        heights.append(info["achieved_goal"][2])
        assert abs(obs[1]) < 0.02  # still square in front of the obstacle
    face = rt.obstacle_center()[0] - rt.OBSTACLE_HALF_SIZE[0]
    assert max(fronts) <= face + 0.001, f"the block reached x={max(fronts):.4f}, the obstacle's face is at {face:.4f}"
    assert fronts[-1] > face - 0.003  # it was pushed all the way up to it
    assert max(heights) < geo.BLOCK_REST_Z + 0.003  # and not over it


def _teleport_block(task: Any, xyz: tuple[float, float, float]) -> None:
    qpos = task.scene.sim.model.get_joint_qpos_addr(task.scene.block.joints[0])[0]
    task.scene.sim.data.qpos[qpos : qpos + 7] = [*xyz, 1.0, 0.0, 0.0, 0.0]
    task.scene.sim.forward()


@pytest.mark.parametrize(
    "xyz", [(0.0, 0.23, geo.BLOCK_REST_Z), (0.31, 0.0, geo.BLOCK_REST_Z), (0.0, 0.0, geo.TABLE_TOP_Z - 0.05)]
)
def test_leaving_the_workspace_terminates_with_the_penalty(env: Any, xyz: tuple[float, float, float]) -> None:
    env.reset(seed=0)
    steps = 4
    for _ in range(steps - 1):
        env.step(np.zeros(3, np.float32))
    _teleport_block(env.unwrapped, xyz)
    _, _, terminated, truncated, info = env.step(np.zeros(3, np.float32))
    assert terminated and not truncated
    assert info["early_termination_penalty"] == info["t_max"] - steps == 26


def test_pushing_the_block_out_sideways_terminates(env: Any) -> None:
    obs, _ = env.reset(seed=0)
    block = obs[:2].copy()
    route = [block + [-0.05, -0.055], block + [0.0, -0.055]]  # round to the block's -y face
    terminated = truncated = False
    t = 0
    while not (terminated or truncated):
        if route and np.linalg.norm(route[0] - obs[4:6]) < 0.01:
            route.pop(0)
        want = route[0] if route else obs[:2] + [0.0, -0.043 + 0.03]  # then push it toward +y
        move = np.clip((want - obs[4:6]) / MOTION_PER_UNIT_M, -1, 1)
        obs, _, terminated, truncated, info = env.step(np.array([*move, 0.0], np.float32))
        t += 1
    assert terminated, f"block still at {obs[:2]} after {t} steps"
    assert obs[1] > rt.WORKSPACE_Y_RANGE[1] and info["early_termination_penalty"] == 30 - t


def test_terminated_episode_gets_the_app_a4_penalty_in_replay(env: Any) -> None:
    """The replay charges -(t_max - t_alive) - 1 on a terminated episode's last step."""
    obs, info = env.reset(seed=0)
    observations, achieved, actions = [obs], [info["achieved_goal"]], []
    for t in range(1, 6):
        if t == 5:
            _teleport_block(env.unwrapped, (0.0, 0.25, geo.BLOCK_REST_Z))
        action = np.zeros(3, np.float32)
        obs, _, terminated, _, info = env.step(action)
        observations.append(obs)
        achieved.append(info["achieved_goal"])
        actions.append(action)
    assert terminated
    goal = np.array([0.18, 0.0, geo.BLOCK_REST_Z], np.float32)
    episode = LowEpisode(
        obs=np.asarray(observations, np.float32),
        achieved=np.asarray(achieved, np.float32),
        goals=np.tile(goal, (5, 1)),
        actions=np.asarray(actions, np.float32),
        terminated=True,
    )
    task = env.unwrapped
    replay = EpisodeReplay(10, task.max_episode_steps, task.obs_dim, task.goal_dim, 3, task.subgoal_threshold_m)
    replay.add(episode)
    batch = replay.sample(400, her_p=0.0, rng=np.random.default_rng(0))
    last = batch.rewards[batch.dones > 0]
    assert last.size > 0 and np.all(last == -info["early_termination_penalty"] - 1.0)


# -- demonstrations -------------------------------------------------------------------------


def test_demo_splits_have_the_papers_sizes(splits: dict[str, list[Any]]) -> None:
    assert (split_spec(TASK, "train").num, split_spec(TASK, "train").seed) == (32, 0)
    assert (split_spec(TASK, "test").num, split_spec(TASK, "test").seed) == (20, 1)
    assert [len(splits["train"]), len(splits["test"])] == [32, 20]
    for demo in splits["train"] + splits["test"]:
        assert 10 <= len(demo) <= 15
        assert demo.frames.dtype == np.float32 and demo.frames.shape[1] == 7


def test_every_demo_crosses_the_obstacle(splits: dict[str, list[Any]]) -> None:
    center, half = demo_script.obstacle_footprint()
    for demo in splits["train"] + splits["test"]:
        assert demo_script.path_crosses_box(demo.positions, center, half)
        assert np.any(np.all(np.abs(demo.positions[:, :2] - center) < half, axis=1))  # a frame inside it
    assert not demo_script.path_crosses_box(np.array([[0.0, 0.1, 0.8], [0.2, 0.1, 0.8]]), center, half)


def test_demos_look_hand_made(splits: dict[str, list[Any]]) -> None:
    """Start on the mark, end 30 cm ahead, uneven pace, millimetre jitter, the box on the table."""
    gaps_cv = []
    for demo in splits["train"]:
        p = demo.positions
        goal = np.asarray(demo.meta["goal_xy"])
        assert np.linalg.norm(p[0, :2] - rt.BLOCK_START_XY) <= demo_script.JITTER_MAX_M + 1e-6
        assert np.linalg.norm(p[-1, :2] - goal) <= demo_script.JITTER_MAX_M + 1e-6
        assert goal[0] - rt.BLOCK_START_XY[0] == pytest.approx(rt.GOAL_AHEAD_M, abs=rt.GOAL_AHEAD_JITTER_M)
        assert rt.GOAL_LATERAL_RANGE_M[0] <= goal[1] - rt.BLOCK_START_XY[1] <= rt.GOAL_LATERAL_RANGE_M[1]
        np.testing.assert_allclose(p[:, 2], geo.BLOCK_REST_Z, atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(demo.quaternions, axis=1), 1.0, atol=1e-5)
        gaps = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
        assert gaps.min() > 0.005 and np.all(np.diff(p[:, 0]) > -0.01)  # moving on, never far back
        gaps_cv.append(gaps.std() / gaps.mean())
    assert np.mean(gaps_cv) > 0.15  # the pace is irregular
    lateral = np.array([d.meta["goal_xy"][1] for d in splits["train"]])
    assert np.ptp(lateral) > 0.1  # goals spread across the push


def test_demos_are_deterministic_by_seed(splits: dict[str, list[Any]]) -> None:
    again = generate_split(TASK, "train", num=3)
    for a, b in zip(again, splits["train"][:3], strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
    frames, _ = demo_script.record_demo(splits["test"][0].meta["seed"])
    np.testing.assert_array_equal(frames, splits["test"][0].frames)
    train_goals = {tuple(d.meta["goal_xy"]) for d in splits["train"]}
    assert not any(tuple(d.meta["goal_xy"]) in train_goals for d in splits["test"])


def test_demo_files_validate_with_the_loader(splits: dict[str, list[Any]], tmp_path: Path) -> None:
    for split, demos in splits.items():
        path = save_demos(tmp_path / f"{split}.h5", demos, TASK, split, split_spec(TASK, split).seed)
        header = read_header(path)
        assert (header["task"], header["split"], header["demonstrator"]) == (TASK, split, "human-kinematic")
        loaded = load_demos(path)
        assert len(loaded) == len(demos)
        for a, b in zip(loaded, demos, strict=True):
            np.testing.assert_array_equal(a.frames, b.frames)
            np.testing.assert_allclose(a.meta["cross_xy"], b.meta["cross_xy"])


def test_cli_generates_the_test_split(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from silo.cli import main

    out = tmp_path / "test.h5"
    assert main(["demos", "generate", "--task", TASK, "--split", "test", "--out", str(out), "--quiet"]) == 0
    assert "wrote 20 obstacle-push-real test demonstrations (seed 1)" in capsys.readouterr().out
    assert len(load_demos(out)) == 20


# -- feasible in 30 steps ---------------------------------------------------------------------


@pytest.mark.parametrize("goal", [(0.18, 0.09), (0.18, 0.0), (0.18, -0.05)], ids=["left", "behind", "right"])
def test_scripted_push_goes_around_the_obstacle_to_the_goal(env: Any, goal: tuple[float, float]) -> None:
    obs, _ = env.reset(seed=0)
    target = np.array(goal)
    pusher = TwinPusher(obs[:2], target)
    reached_at = None
    for t in range(1, 31):
        obs, _, terminated, truncated, info = env.step(pusher(obs))
        assert not terminated
        assert not _overlaps_obstacle(obs[:2], float(np.arctan2(obs[2], obs[3])))
        if np.linalg.norm(info["achieved_goal"] - [*target, geo.BLOCK_REST_Z]) < env.unwrapped.subgoal_threshold_m:
            reached_at = t
            break
        if truncated:
            break
    assert reached_at is not None, f"block ended at {obs[:2]}, goal {goal}"


def test_scripted_push_reaches_held_out_demos_final_frames(env: Any, splits: dict[str, list[Any]]) -> None:
    """The held-out demonstrations' goals are within the twin's 30 steps: the scripted pusher,
    from the evaluation's start seeds, reaches the final frame of at least 4 of the first 6
    (5 when measured; 19 of all 20, `results/analysis/twin_scripted_pusher-final.json`)."""
    reached = 0
    for i, demo in enumerate(splits["test"][:6]):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + i)
        target = demo.positions[-1, :2].astype(float)
        pusher = TwinPusher(obs[:2], target)
        for _ in range(30):
            obs, _, terminated, truncated, info = env.step(pusher(obs))
            if np.linalg.norm(info["achieved_goal"][:2] - target) < env.unwrapped.subgoal_threshold_m:
                reached += 1
                break
            assert not terminated
            if truncated:
                break
    assert reached >= 4, f"reached {reached} of 6 held-out final frames"
