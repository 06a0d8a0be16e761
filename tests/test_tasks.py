"""The Gymnasium tasks on real robosuite/MuJoCo (no fakes): API, geometry, limits, solvability.

Obstacle push and Pick-and-place (paper App. A.1-A.2) are built through `gymnasium.make`. The
scripted controllers of `tests/scripted.py` show that the learner's tasks can be done: the
push goes around the obstacle to a goal, and the pick-and-place reaches a target inside the
Sawyer's reach but not a demonstration's lateral milestone outside it. About 10 s on 2 cores.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scripted import GRASP_CLOSE_STEPS, block_yaw, pick_and_place_script, plan_push, push_around_obstacle

import silo.envs  # noqa: F401  (registers the tasks)
from silo.envs import geometry as geo
from silo.envs.tasks import ObstaclePushEnv, PickAndPlaceEnv

PUSH_ID = "silo/ObstaclePush-v2"
PICK_ID = "silo/PickAndPlace-v3"


@pytest.fixture(scope="module")
def push_env() -> Iterator[Any]:
    env = gym.make(PUSH_ID)
    yield env
    env.close()


@pytest.fixture(scope="module")
def pick_env() -> Iterator[Any]:
    env = gym.make(PICK_ID)
    yield env
    env.close()


def _random_actions(env: Any, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    return [rng.uniform(low, high).astype(np.float32) for _ in range(n)]


# -- API ---------------------------------------------------------------------------------


@pytest.mark.parametrize("env_id", [PUSH_ID, PICK_ID])
def test_passes_gymnasium_env_checker(env_id: str) -> None:
    env = gym.make(env_id)
    try:
        with warnings.catch_warnings():
            # The observation space is unbounded on purpose (positions, velocities).
            warnings.filterwarnings("ignore", message=".*observation space (minimum|maximum) value is")
            check_env(env.unwrapped)
    finally:
        env.close()


def test_spaces(push_env: Any, pick_env: Any) -> None:
    for env, act_dim, cls in ((push_env, 2, ObstaclePushEnv), (pick_env, 4, PickAndPlaceEnv)):
        assert isinstance(env.unwrapped, cls)
        assert env.observation_space.shape == (21,)
        assert env.observation_space.dtype == np.float32
        assert env.action_space.shape == (act_dim,)
        np.testing.assert_array_equal(env.action_space.low, -1.0)
        np.testing.assert_array_equal(env.action_space.high, 1.0)
        obs, info = env.reset(seed=0)
        assert obs.shape == (21,) and obs.dtype == np.float32
        np.testing.assert_allclose(info["achieved_goal"], obs[:3], atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(obs[3:7]), 1.0, atol=1e-5)  # block quaternion
        np.testing.assert_allclose(np.linalg.norm(obs[10:14]), 1.0, atol=1e-5)  # gripper quaternion


@pytest.mark.parametrize("fixture", ["push_env", "pick_env"])
def test_episode_truncates_after_50_steps(fixture: str, request: pytest.FixtureRequest) -> None:
    env = request.getfixturevalue(fixture)
    env.reset(seed=1)
    for t, action in enumerate(_random_actions(env, 50, seed=1), start=1):
        obs, reward, terminated, truncated, _ = env.step(action)
        assert reward == 0.0
        assert not terminated
        assert truncated == (t == 50), f"step {t}: truncated={truncated}"
        assert np.all(np.isfinite(obs))


@pytest.mark.parametrize("env_id", [PUSH_ID, PICK_ID])
def test_same_seed_and_actions_give_identical_observations(env_id: str) -> None:
    envs = [gym.make(env_id), gym.make(env_id)]
    try:
        actions = _random_actions(envs[0], 20, seed=7)
        runs = []
        for env in envs:
            obs, _ = env.reset(seed=123)
            trace = [obs]
            for action in actions:
                trace.append(env.step(action)[0])
            runs.append(np.stack(trace))
        np.testing.assert_array_equal(runs[0], runs[1])
        if env_id == PUSH_ID:  # the push block's start is seeded (pick-and-place's is fixed)
            other, _ = envs[0].reset(seed=124)
            assert not np.array_equal(other[:3], runs[0][0, :3])
    finally:
        for env in envs:
            env.close()


@pytest.mark.parametrize("fixture", ["push_env", "pick_env"])
def test_invalid_actions_raise_clear_errors(fixture: str, request: pytest.FixtureRequest) -> None:
    env = request.getfixturevalue(fixture)
    env.reset(seed=0)
    n = env.action_space.shape[0]
    with pytest.raises(ValueError, match=rf"action shape \(3,\), expected \({n},\)"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="action shape"):
        env.step(np.zeros((1, n), dtype=np.float32))
    bad = np.zeros(n, dtype=np.float32)
    bad[0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.step(bad)
    bad[0] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        env.step(bad)


# -- geometry ----------------------------------------------------------------------------


def test_block_starts_near_the_table_centre(push_env: Any, pick_env: Any) -> None:
    starts = np.stack([push_env.reset(seed=seed)[0][:3] for seed in range(20)])
    assert np.all(np.linalg.norm(starts[:, :2], axis=1) <= geo.PUSH_START_RADIUS_M + 1e-3)
    assert np.ptp(starts[:, :2], axis=0).min() > 0.01  # it is randomised
    np.testing.assert_allclose(starts[:, 2], geo.BLOCK_REST_Z, atol=2e-3)
    block = pick_env.reset(seed=3)[0][:3]
    np.testing.assert_allclose(block, [0.0, 0.0, geo.BLOCK_REST_Z], atol=2e-3)


def test_push_gripper_stays_at_push_height(push_env: Any) -> None:
    task = push_env.unwrapped
    for seed in range(2):
        obs, _ = push_env.reset(seed=seed)
        heights = [obs[9]]
        for action in _random_actions(push_env, 50, seed=seed):
            heights.append(push_env.step(np.sign(action))[0][9])  # full-speed moves
        # Held to within 1 cm (7 mm seen at full speed): fingertips stay off the table.
        assert np.max(np.abs(np.array(heights) - task.PUSH_Z)) < 0.01


def test_obstacle_and_reach_boxes(push_env: Any, pick_env: Any) -> None:
    center, half = push_env.unwrapped.obstacle_box()
    np.testing.assert_allclose(center, [0.16, 0.0, geo.TABLE_TOP_Z + 0.025])
    np.testing.assert_allclose(half, [0.02, 0.02, 0.025])
    assert pick_env.unwrapped.obstacle_box() is None
    low, high = pick_env.unwrapped.reach_box()
    np.testing.assert_allclose(low, [-0.20, -0.10, geo.TABLE_TOP_Z])
    np.testing.assert_allclose(high, [0.20, 0.10, geo.TABLE_TOP_Z + 0.25])
    low, high = push_env.unwrapped.reach_box()
    np.testing.assert_allclose([low[2], high[2]], push_env.unwrapped.PUSH_Z)
    assert PickAndPlaceEnv(reach_y=0.05).reach_box()[1][1] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="reach_y"):
        PickAndPlaceEnv(reach_y=0.5)


def test_pick_gripper_cannot_leave_the_reach_box(pick_env: Any) -> None:
    high_y = pick_env.unwrapped.reach_box()[1][1]
    for direction in (1.0, -1.0):
        obs, _ = pick_env.reset(seed=0)
        ys = []
        for _ in range(30):
            obs = pick_env.step(np.array([0.0, direction, 0.0, -1.0], dtype=np.float32))[0]
            ys.append(obs[8])
        assert direction * max(ys, key=lambda y: direction * y) <= high_y + 0.005
        assert direction * ys[-1] > high_y - 0.02  # it did go out to the wall


def test_pick_starts_with_open_fingers_around_the_block(pick_env: Any) -> None:
    """v3: closing the gripper where the episode starts grasps the block; v2 started 6 cm above it."""
    obs, _ = pick_env.reset(seed=0)
    assert np.linalg.norm(obs[7:10] - obs[:3]) < 0.005 and obs[20] > 0.03  # site at the block, fingers open
    for _ in range(GRASP_CLOSE_STEPS):
        obs = pick_env.step(np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32))[0]
    for _ in range(6):
        obs = pick_env.step(np.array([0.0, 0.0, 1.0, 1.0], dtype=np.float32))[0]
    assert obs[2] > geo.BLOCK_REST_Z + 0.04  # lifted with the gripper
    old = gym.make("silo/PickAndPlace-v2").unwrapped
    try:
        obs, _ = old.reset(seed=0)
        assert obs[9] - obs[2] == pytest.approx(0.06, abs=0.005)
    finally:
        old.close()
    with pytest.raises(ValueError, match="start_above_block_m"):
        PickAndPlaceEnv(start_above_block_m=-0.01)


# -- solvable by a scripted Sawyer ---------------------------------------------------------


def _overlaps_obstacle(block_xy: np.ndarray, yaw: float, center: np.ndarray, half: np.ndarray) -> bool:
    """Whether the block's (turned) square footprint overlaps the obstacle's (separating axes)."""
    c, s = np.cos(yaw), np.sin(yaw)
    block_axes = np.array([[c, s], [-s, c]])
    d = block_xy - center[:2]
    b = float(geo.BLOCK_HALF_SIZE[0])
    for axis in (np.array([1.0, 0.0]), np.array([0.0, 1.0]), *block_axes):
        block_r = b * (abs(axis @ block_axes[0]) + abs(axis @ block_axes[1]))
        obstacle_r = half[0] * abs(axis[0]) + half[1] * abs(axis[1])
        if abs(d @ axis) >= block_r + obstacle_r:
            return False
    return True


# From seed 0's start, (-0.002, +0.016), each goal takes different pushes (the faces pushed, in
# order): "beside" one forward push past the obstacle's +y side; "behind-obstacle" that, then a
# sideways push back behind the obstacle; "sideways-first" a sideways push toward -y first, then a
# forward push past the -y side (which the pre-v1 gripper, rolled ~16 degrees, could hardly do).
@pytest.mark.parametrize(
    ("goal", "faces"),
    [((0.27, 0.08), ["-x"]), ((0.26, 0.0), ["-x", "+y"]), ((0.25, -0.07), ["+y", "-x"])],
    ids=["beside", "behind-obstacle", "sideways-first"],
)
def test_scripted_pusher_goes_around_the_obstacle_to_the_goal(
    push_env: Any, goal: tuple[float, float], faces: list[str]
) -> None:
    task = push_env.unwrapped
    center, half = task.obstacle_box()
    obs, _ = push_env.reset(seed=0)
    assert [leg.face for leg in plan_push(obs[:2], np.array(goal))] == faces  # the case it is meant to be
    observations = push_around_obstacle(push_env, np.array(goal))
    assert len(observations) == task.max_episode_steps + 1
    blocks = np.stack(observations)[:, :7].astype(float)
    final_error = float(np.linalg.norm(blocks[-1, :2] - goal))
    assert final_error < geo.SUBGOAL_THRESHOLD_M, f"block ends {final_error * 100:.1f} cm from the goal"
    for pose in blocks:
        assert not _overlaps_obstacle(pose[:2], block_yaw(pose[3:7]), center, half), f"block at {pose[:2]}"
        assert abs(pose[2] - geo.BLOCK_REST_Z) < 0.005  # on the table, not tipped onto an edge
        tilt = 2 * np.arcsin(min(1.0, float(np.linalg.norm(pose[4:6]))))  # from the quaternion's x, y
        assert tilt < np.deg2rad(10)
    # Around, not through: where the block is level with the obstacle, it is off to one side.
    level = np.abs(blocks[:, 0] - center[0]) < half[0] + geo.BLOCK_HALF_SIZE[0]
    assert level.any() and np.all(np.abs(blocks[level, 1]) > half[1] + geo.BLOCK_HALF_SIZE[1])


def test_scripted_pick_and_place_reaches_a_target_inside_the_reach_box(pick_env: Any) -> None:
    pick_env.reset(seed=0)
    target = np.array([0.08, 0.03, geo.BLOCK_REST_Z + 0.065])
    trace: list[np.ndarray] = []
    assert pick_and_place_script(pick_env, target, trace=trace)
    assert len(trace) == pick_env.unwrapped.max_episode_steps
    assert np.linalg.norm(trace[-1] - target) < 0.015  # held there until the episode ends


def test_scripted_pick_and_place_cannot_reach_the_lateral_milestone(pick_env: Any) -> None:
    high_y = pick_env.unwrapped.reach_box()[1][1]
    for side in (1.0, -1.0):
        pick_env.reset(seed=0)
        milestone = np.array([0.02, side * 0.16, geo.BLOCK_REST_Z + 0.065])
        trace: list[np.ndarray] = []
        assert not pick_and_place_script(pick_env, milestone, trace=trace)
        blocks = np.stack(trace)
        assert blocks[-1, 2] > geo.BLOCK_REST_Z + 0.04  # still carried, pressed against the reach limit
        assert side * blocks[-1, 1] > high_y - 0.02
        assert np.min(np.linalg.norm(blocks - milestone, axis=1)) >= geo.SUBGOAL_THRESHOLD_M


@pytest.mark.parametrize(
    ("goal_xy", "expected"),
    [
        ((0.16, 0.0), "infeasible"),  # the obstacle's centre
        ((0.145, 0.0), "infeasible"),  # 2.5 cm into the overlap from the near side: beyond 2 cm
        ((0.125, 0.0), "clear"),  # 0.5 cm into it from the near side: reachable, in front
        ((0.16, 0.025), "clear"),  # beside it, 1.5 cm into the overlap: reachable from the side
        ((0.195, 0.0), "behind"),  # 0.5 cm into the overlap from the far side
        ((0.25, 0.03), "behind"),  # past it and in line with it
        ((0.25, 0.045), "clear"),  # past it, out of line
        ((0.0, 0.0), "clear"),  # the block's start
    ],
)
def test_obstacle_frame_class(goal_xy: tuple[float, float], expected: str) -> None:
    """Obstacle 4 x 4 cm at x = 0.16 and a 4 cm block: squares overlap within 4 cm on both axes."""
    half = geo.OBSTACLE_HALF_SIZE[:2]
    assert geo.obstacle_frame_class(np.array(goal_xy), np.array([0.16, 0.0]), half, 0.02) == expected
