"""`LeanStep` (the tasks' control step) leaves the MuJoCo state robosuite's own `step` leaves, bit for bit.

Two copies of each task (the real-robot twin too: it shares the scene), one stepped through
`silo.envs.lean_step.LeanStep` (the default), one with `scene.lean_step = False` (robosuite's
`MujocoEnv.step`), get the same seeds and the same random actions (gripper commands included,
some outside [-1, 1]); after every step the whole integration state (time, qpos, qvel, act, warm
start, ctrl, applied forces, mocap), the derived positions and the observation must be equal
with `np.array_equal`.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np
import pytest

from silo.envs.lean_step import LeanStep
from silo.envs.real_twin import ObstaclePushRealEnv
from silo.envs.tasks import ObstaclePushEnv, PickAndPlaceEnv, _SawyerTask

EPISODES = 3
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


def _state(env: _SawyerTask) -> np.ndarray:
    model, data = env.scene.sim.model._model, env.scene.sim.data._data
    out = np.empty(mujoco.mj_stateSize(model, _STATE))
    mujoco.mj_getState(model, data, out, _STATE)
    return out


@pytest.fixture(
    params=[ObstaclePushEnv, PickAndPlaceEnv, ObstaclePushRealEnv],
    ids=["obstacle-push", "pick-and-place", "obstacle-push-real"],
)
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[_SawyerTask, _SawyerTask]]:
    lean, stock = request.param(), request.param()
    stock.scene.lean_step = False
    yield lean, stock
    lean.close()
    stock.close()


def test_lean_step_is_on_for_the_tasks(pair: tuple[_SawyerTask, _SawyerTask]) -> None:
    lean, _ = pair
    assert lean.scene.lean_step and LeanStep.supports(lean.scene)
    lean.reset(seed=0)
    lean.step(np.zeros(lean.action_space.shape, dtype=np.float32))
    assert isinstance(lean.scene._lean, LeanStep)  # the step went through LeanStep


def test_same_state_after_every_step(pair: tuple[_SawyerTask, _SawyerTask]) -> None:
    lean, stock = pair
    rng = np.random.default_rng(7)
    for episode in range(EPISODES):
        obs_l, _ = lean.reset(seed=100 + episode)
        obs_s, _ = stock.reset(seed=100 + episode)
        assert np.array_equal(obs_l, obs_s) and np.array_equal(_state(lean), _state(stock))
        for t in range(lean.max_episode_steps):
            action = rng.uniform(-1.3, 1.3, size=lean.action_space.shape).astype(np.float32)
            out_l, out_s = lean.step(action), stock.step(action)
            where = f"episode {episode} step {t}"
            assert np.array_equal(_state(lean), _state(stock)), where
            dl, ds = lean.scene.sim.data._data, stock.scene.sim.data._data
            for field in ("qacc", "qfrc_actuator", "xpos", "xquat", "site_xpos", "cvel", "sensordata"):
                assert np.array_equal(getattr(dl, field), getattr(ds, field)), (where, field)
            assert np.array_equal(out_l[0], out_s[0]), where
            assert out_l[1:4] == out_s[1:4], where
            assert all(np.array_equal(out_l[4][k], out_s[4][k]) for k in out_s[4]), where
            assert (lean.scene.timestep, lean.scene.cur_time, lean.scene.done) == (
                stock.scene.timestep,
                stock.scene.cur_time,
                stock.scene.done,
            ), where
            if out_l[2] or out_l[3]:
                break
        assert out_l[2] or out_l[3], "the episode ran to its end"
        assert lean.scene.timestep == stock.scene.timestep == t + 1


def test_bad_actions_raise_the_same_errors(pair: tuple[_SawyerTask, _SawyerTask]) -> None:
    lean, stock = pair
    dim = lean.action_space.shape[0]
    for env in (lean, stock):
        env.reset(seed=3)
    for bad in (np.zeros(dim + 1), np.full(dim, np.nan)):
        messages = []
        for env in (lean, stock):
            with pytest.raises(ValueError) as err:
                env.step(bad)
            messages.append(str(err.value))
        assert messages[0] == messages[1]

    # The scene's own step: wrong action length, and a step after the episode is done.
    wrong = np.zeros(lean.scene.action_dim - 1)
    before = _state(lean), lean.scene.timestep
    with pytest.raises(AssertionError) as lean_err:
        lean.scene.advance(wrong)
    with pytest.raises(AssertionError) as stock_err:
        stock.scene.advance(wrong)
    assert str(lean_err.value) == str(stock_err.value)
    assert "invalid action dimension" in str(lean_err.value)
    assert np.array_equal(_state(lean), before[0]) and lean.scene.timestep == before[1]  # nothing touched

    for env in (lean, stock):
        env.scene.done = True
        with pytest.raises(ValueError, match="executing action in terminated episode"):
            env.scene.advance(np.zeros(env.scene.action_dim))
        env.scene.done = False


def test_unsupported_scenes_are_named() -> None:
    env = ObstaclePushEnv()
    try:
        env.scene.lite_physics = False
        assert "lite_physics" in LeanStep.unsupported(env.scene)
        with pytest.raises(ValueError, match="LeanStep: needs lite_physics"):
            LeanStep(env.scene)
    finally:
        env.close()
