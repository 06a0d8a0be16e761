"""Table-driven tests of HER 'future' relabeling and sparse rewards in EpisodeReplay."""

from __future__ import annotations

import numpy as np
import pytest

from silo.replay import EpisodeReplay, LowEpisode

THR = 0.02


def line_episode(length: int, terminated: bool = False, goal: float = 1.0) -> LowEpisode:
    """Achieved goal moves +1 cm in x per step; the commanded goal is fixed far away."""
    ag = np.zeros((length + 1, 3), dtype=np.float32)
    ag[:, 0] = 0.01 * np.arange(length + 1)
    obs = np.concatenate([ag, np.zeros((length + 1, 3), dtype=np.float32)], axis=1)
    goals = np.tile(np.array([goal, 0, 0], dtype=np.float32), (length, 1))
    return LowEpisode(
        obs=obs, achieved=ag, goals=goals, actions=np.zeros((length, 2), np.float32), terminated=terminated
    )


def make_replay(*episodes: LowEpisode, max_len: int = 10) -> EpisodeReplay:
    rb = EpisodeReplay(capacity=8, max_len=max_len, obs_dim=6, goal_dim=3, act_dim=2, threshold_m=THR)
    for ep in episodes:
        rb.add(ep)
    return rb


@pytest.mark.parametrize(
    ("her_p", "expect_relabel_fraction"),
    [(0.0, 0.0), (1.0, 1.0), (0.8, 0.8)],
)
def test_relabel_fraction(her_p: float, expect_relabel_fraction: float) -> None:
    rb = make_replay(line_episode(10))
    batch = rb.sample(20_000, her_p, np.random.default_rng(0))
    relabeled = batch.goals[:, 0] < 0.5  # the original goal is x = 1.0, all achieved goals are <= 0.1
    assert relabeled.mean() == pytest.approx(expect_relabel_fraction, abs=0.01)


def test_relabeled_goals_are_future_achieved_goals_of_the_same_episode() -> None:
    rb = make_replay(line_episode(10))
    b = rb.sample(5000, 1.0, np.random.default_rng(1))
    t = np.rint(b.obs[:, 0] / 0.01)
    g = np.rint(b.goals[:, 0] / 0.01)
    assert np.all(g >= t + 1) and np.all(g <= 10)  # future: strictly after the sampled step
    assert len(np.unique(g - t)) > 5  # and spread over the future, not only the next step


@pytest.mark.parametrize(
    ("goal_x", "reward", "done"),
    [
        (1.0, -1.0, 0.0),  # far from the goal: -1, not done
    ],
)
def test_unrelabeled_rewards(goal_x: float, reward: float, done: float) -> None:
    rb = make_replay(line_episode(10, goal=goal_x))
    b = rb.sample(500, 0.0, np.random.default_rng(2))
    assert np.all(b.rewards == reward) and np.all(b.dones == done)


def test_reward_is_zero_and_done_exactly_when_next_achieved_within_threshold() -> None:
    rb = make_replay(line_episode(10))
    b = rb.sample(5000, 1.0, np.random.default_rng(3))
    dist = np.linalg.norm(b.next_obs[:, :3] - b.goals, axis=1)
    np.testing.assert_array_equal(b.rewards == 0.0, dist < THR)
    np.testing.assert_array_equal(b.dones == 1.0, dist < THR)
    assert (b.rewards == 0).any() and (b.rewards == -1).any()


def test_early_termination_penalty_on_the_last_step_only() -> None:
    rb = make_replay(line_episode(4, terminated=True), max_len=10)
    b = rb.sample(4000, 0.0, np.random.default_rng(4))
    last = np.rint(b.obs[:, 0] / 0.01) == 3
    assert np.all(b.rewards[last] == -(10 - 4) - 1.0) and np.all(b.dones[last] == 1.0)
    assert np.all(b.rewards[~last] == -1.0) and np.all(b.dones[~last] == 0.0)


def test_steps_sampled_uniformly_over_episodes_of_different_lengths() -> None:
    rb = make_replay(line_episode(2), line_episode(8))
    b = rb.sample(20_000, 0.0, np.random.default_rng(5))
    from_long = (np.rint(b.obs[:, 0] / 0.01) >= 2).mean()
    assert 0.57 < from_long < 0.63  # 6 of the 10 stored steps have t >= 2, all in the long episode


def test_ring_overwrites_oldest_episode_at_capacity() -> None:
    rb = EpisodeReplay(capacity=2, max_len=10, obs_dim=6, goal_dim=3, act_dim=2, threshold_m=THR)
    for goal in (1.0, 2.0, 3.0):
        rb.add(line_episode(3, goal=goal))
    assert len(rb) == 2 and rb.inserted == 3
    goals = set(np.round(rb.sample(500, 0.0, np.random.default_rng(6)).goals[:, 0], 3))
    assert goals == {2.0, 3.0}


@pytest.mark.parametrize(
    ("field", "bad"),
    [("obs", np.nan), ("goals", np.inf)],
)
def test_non_finite_episode_is_rejected(field: str, bad: float) -> None:
    ep = line_episode(3)
    arrays = {k: getattr(ep, k).copy() for k in ("obs", "achieved", "goals", "actions")}
    arrays[field][0, 0] = bad
    with pytest.raises(ValueError, match=field):
        LowEpisode(**arrays)


def test_state_roundtrip_preserves_samples() -> None:
    rb = make_replay(line_episode(5), line_episode(7))
    other = EpisodeReplay(capacity=8, max_len=10, obs_dim=6, goal_dim=3, act_dim=2, threshold_m=THR)
    other.load_state(rb.state())
    a = rb.sample(64, 0.8, np.random.default_rng(7))
    b = other.sample(64, 0.8, np.random.default_rng(7))
    for k in ("obs", "goals", "rewards", "next_obs", "dones"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
