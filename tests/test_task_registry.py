"""The task registry (`silo.tasks`) is the one source of each task's facts.

The config, the Gymnasium registration, the demo format and the sub-goal embedding read it; each
env, built for real (robosuite/MuJoCo), agrees with its `TaskSpec`. About 15 s on 2 cores.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import silo.envs
from silo.config import TASK_CHOICES, TrainConfig
from silo.demos import format as fmt
from silo.subgoals import demo_subgoals
from silo.tasks import TASK_NAMES, TASKS, load, task_spec


def test_every_consumer_reads_the_registry() -> None:
    assert set(TASK_CHOICES) == set(fmt.TASKS) == set(silo.envs.TASK_IDS) == set(TASKS)
    for name, spec in TASKS.items():
        assert TrainConfig(task=name).threshold_m == spec.threshold_m
        assert silo.envs.TASK_IDS[name] == spec.env_id and spec.env_id in gym.registry
        for split in ("train", "test"):
            assert fmt.split_spec(name, split) == spec.splits[split]
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        task_spec("nope")


@pytest.mark.parametrize("name", TASK_NAMES)
def test_each_env_agrees_with_its_spec(name: str) -> None:
    spec = TASKS[name]
    env = silo.envs.make_task(name)
    try:
        assert type(env) is load(spec.env_class)
        assert env.observation_space.shape == (spec.obs_dim,)
        assert env.action_space.shape == (spec.act_dim,)
        np.testing.assert_array_equal(env.action_space.low, -1.0)
        np.testing.assert_array_equal(env.action_space.high, 1.0)
        assert env.max_episode_steps == spec.max_episode_steps
        assert int(getattr(env, "goal_dim", 3)) == spec.goal_dim
        assert float(getattr(env, "subgoal_threshold_m", spec.threshold_m)) == spec.threshold_m
        _, info = env.reset(seed=0)
        assert np.shape(info["achieved_goal"]) == (spec.goal_dim,)
        achieved = np.asarray(info["achieved_goal"]).reshape(-1, 3)
        assert np.all(achieved >= spec.workspace_low_m) and np.all(achieved <= spec.workspace_high_m)
    finally:
        env.close()
    frames = np.tile(np.array([0.0, 0.0, 0.82, 1.0, 0.0, 0.0, 0.0], dtype=np.float32), (4, 1))
    assert demo_subgoals(name, frames).shape == (4, spec.goal_dim)
