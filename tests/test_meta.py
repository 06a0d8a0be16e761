"""Eq. 1 (window and decay), baselines, double-DQN targets, and meta-transition construction."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from silo.agent import SiloAgent
from silo.agents.meta import LearnedMeta, RandomSkipMeta, SequentialMeta, eq1_scores, window
from silo.config import TrainConfig
from silo.rollout import rollout
from silo.testing.fakes import PointReachEnv

DEMO = np.stack([np.array([0.02 * i, 0.0, 0.0]) for i in range(7)]).astype(np.float32)


@pytest.mark.parametrize(
    ("last", "w", "frames", "mask"),
    [
        (-1, 3, [0, 1, 2], [1, 1, 1]),
        (2, 3, [3, 4, 5], [1, 1, 1]),
        (4, 3, [5, 6, None], [1, 1, 0]),
        (5, 5, [6, None, None, None, None], [1, 0, 0, 0, 0]),
    ],
)
def test_window_holds_the_next_w_frames(last: int, w: int, frames: list[int | None], mask: list[int]) -> None:
    cands, m = window(DEMO, last, w)
    assert cands.shape == (w, 3)
    np.testing.assert_array_equal(m, mask)
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(cands[k], DEMO[f] if f is not None else 0.0)


@pytest.mark.parametrize(
    ("q", "mask", "gamma", "best"),
    [
        ([1.0, 1.0, 1.0], [1, 1, 1], 0.99, 0),  # equal values: decay prefers the nearest frame
        ([1.0, 1.005, 1.0], [1, 1, 1], 0.99, 0),  # a 0.5% gain does not pay a 1% decay
        ([1.0, 1.02, 1.0], [1, 1, 1], 0.99, 1),  # a 2% gain does
        ([0.0, 0.0, 5.0], [1, 1, 0], 0.99, 0),  # masked frames (past the demo's end) are never picked
        ([1.0, 1.5, 2.0], [1, 1, 1], 0.5, 0),  # strong decay: 1, 0.75, 0.5
    ],
)
def test_eq1_decay_and_mask(q: list[float], mask: list[int], gamma: float, best: int) -> None:
    scores = eq1_scores(torch.tensor([q]), torch.tensor([mask], dtype=torch.float32), gamma)
    assert int(scores.argmax()) == best
    assert torch.isinf(scores[0, torch.tensor(mask) == 0]).all()
    np.testing.assert_allclose(scores[0, :1].numpy(), [q[0]])


def test_baselines() -> None:
    rng = np.random.default_rng(0)
    cands, mask = window(DEMO, 4, 5)  # two real frames
    assert SequentialMeta().select(np.zeros(6), cands, mask, True, rng) == 0
    picks = {RandomSkipMeta().select(np.zeros(6), cands, mask, True, rng) for _ in range(200)}
    assert picks == {0, 1}


def test_epsilon_greedy_and_greedy_selection() -> None:
    meta = LearnedMeta(obs_dim=6, goal_dim=3, hidden=16)
    rng = np.random.default_rng(0)
    cands, mask = window(DEMO, -1, 5)
    greedy = meta.select(np.zeros(6, np.float32), cands, mask, True, rng)
    assert all(meta.select(np.zeros(6, np.float32), cands, mask, True, rng) == greedy for _ in range(20))
    meta.epsilon = 1.0
    assert len({meta.select(np.zeros(6, np.float32), cands, mask, False, rng) for _ in range(200)}) == 5


@pytest.mark.parametrize(
    ("start", "episodes", "expected"),
    [
        (1.0, 0, 1.0),  # the paper's schedule starts fully random
        (1.0, 100, 0.995**100),  # (1 - 0.005)^episodes
        (1.0, 2000, 0.05),  # floored at epsilon_min
        (0.3, 0, 0.3),  # a warm start's lower first epsilon
        (0.3, 100, 0.3 * 0.995**100),  # decays at the same rate from there
        (0.02, 0, 0.05),  # never below the floor
    ],
)
def test_epsilon_schedule(start: float, episodes: int, expected: float) -> None:
    agent = SiloAgent.for_env(TrainConfig(meta="learned", epsilon_start=start), PointReachEnv())
    agent.episodes = episodes
    assert agent.epsilon() == pytest.approx(expected)


@pytest.mark.parametrize("start", [-0.1, 1.5])
def test_epsilon_start_out_of_range_is_refused(start: float) -> None:
    with pytest.raises(ValueError, match="epsilon_start must be in"):
        TrainConfig(epsilon_start=start)


def test_double_dqn_target() -> None:
    """Terminal rows regress to the reward; live rows to r + gamma * Q_target(next, online argmax)."""
    torch.manual_seed(0)
    meta = LearnedMeta(obs_dim=6, goal_dim=3, hidden=16, lr=1e-2, gamma_m=0.9, tau=0.0)
    cands, mask = window(DEMO, -1, 3)
    batch = {
        "obs": np.zeros((2, 6), np.float32),
        "cands": np.stack([cands, cands]),
        "mask": np.stack([mask, mask]),
        "choice": np.array([0.0, 1.0], np.float32),
        "reward": np.array([1.0, 0.0], np.float32),
        "next_obs": np.zeros((2, 6), np.float32),
        "next_cands": np.stack([cands, cands]),
        "next_mask": np.stack([mask, mask]),
        "done": np.array([1.0, 1.0], np.float32),
    }
    for _ in range(400):
        meta.update(batch)
    q = meta.q.window(torch.zeros(1, 6), torch.as_tensor(cands[None]))[0]
    assert float(q[0]) == pytest.approx(1.0, abs=0.05) and float(q[1]) == pytest.approx(0.0, abs=0.05)


def test_window_q_equals_q_on_repeated_observations() -> None:
    """`MetaQ.window` (first layer split by input block) computes what `forward` does row by row."""
    torch.manual_seed(0)
    meta = LearnedMeta(obs_dim=6, goal_dim=3, hidden=16)
    meta.observe(np.random.default_rng(0).normal(2.0, 3.0, 6).astype(np.float32), np.ones((4, 3), np.float32))
    obs, cands = torch.randn(7, 6), torch.randn(7, 4, 3)
    with torch.no_grad():
        ref = meta.q(obs[:, None, :].expand(7, 4, 6), cands)
        assert torch.allclose(meta.q.window(obs, cands), ref, atol=1e-6)


def test_double_dqn_loss_on_a_mixed_batch() -> None:
    """Done rows, rows with an empty next window and live rows in one batch: the update's loss is
    smooth-L1 of Q(o, chosen) against r + gamma_m * alive * Q_target(o', online Eq. 1 argmax)."""
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    meta = LearnedMeta(obs_dim=6, goal_dim=3, hidden=16, gamma_m=0.9)
    n, w = 8, 3
    next_mask = np.ones((n, w), np.float32)
    next_mask[5:, 1:] = 0.0
    next_mask[7] = 0.0  # the demo ended: no next window
    batch = {
        "obs": rng.normal(size=(n, 6)).astype(np.float32),
        "cands": rng.normal(size=(n, w, 3)).astype(np.float32),
        "mask": np.ones((n, w), np.float32),
        "choice": rng.integers(0, w, n).astype(np.float32),
        "reward": rng.integers(0, 2, n).astype(np.float32),
        "next_obs": rng.normal(size=(n, 6)).astype(np.float32),
        "next_cands": rng.normal(size=(n, w, 3)).astype(np.float32) * next_mask[..., None],
        "next_mask": next_mask,
        "done": np.array([1, 0, 0, 1, 0, 0, 1, 0], np.float32),
    }
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    rows = torch.arange(n)
    with torch.no_grad():
        q_win = meta.q(t["next_obs"][:, None, :].expand(n, w, 6), t["next_cands"])
        pick = eq1_scores(q_win, t["next_mask"], 0.9).argmax(-1)
        q_next = meta.q_target(t["next_obs"], t["next_cands"][rows, pick])
        alive = (1 - t["done"]) * (t["next_mask"].sum(-1) > 0).float()
        target = t["reward"] + 0.9 * alive * q_next
        q = meta.q(t["obs"], t["cands"][rows, t["choice"].long()])
        ref = float(torch.nn.functional.smooth_l1_loss(q, target))
    assert meta.update(batch)["meta/q_loss"] == pytest.approx(ref, rel=1e-5)


class ScriptedLow:
    """Moves straight toward the goal at full speed (reaches anything inside the reach box)."""

    def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool) -> np.ndarray:
        return np.clip((goal - obs[:3]) / 0.02, -1, 1).astype(np.float32)


class FixedMeta:
    def __init__(self, picks: list[int]) -> None:
        self.picks = list(picks)

    def select(
        self, obs: np.ndarray, cands: np.ndarray, mask: np.ndarray, greedy: bool, rng: np.random.Generator
    ) -> int:
        return min(self.picks.pop(0), int(mask.sum()) - 1)


def test_meta_transitions_of_a_successful_episode() -> None:
    env = PointReachEnv()
    demo = np.stack([np.array([0.015 * i, 0.0, 0.0]) for i in range(6)]).astype(np.float32)
    res = rollout(
        env,
        demo,
        FixedMeta([0, 1, 0, 1]),
        ScriptedLow(),
        window_size=3,
        threshold_m=0.02,
        greedy=True,
        rng=np.random.default_rng(0),
        seed=0,
    )
    assert res.chosen == [0, 2, 3, 5] and res.reached == [0, 2, 3, 5]
    assert res.success and res.coverage == pytest.approx(4 / 6)
    assert [m.reward for m in res.meta] == [1.0, 1.0, 1.0, 1.0]
    assert [m.done for m in res.meta] == [False, False, False, True]
    assert [m.choice for m in res.meta] == [0, 1, 0, 1]
    for prev, nxt in zip(res.meta, res.meta[1:], strict=False):
        np.testing.assert_array_equal(prev.next_obs, nxt.obs)  # o_t of one pick is o_t0 of the next
        np.testing.assert_array_equal(prev.next_cands, nxt.cands)
    np.testing.assert_array_equal(res.meta[0].cands, demo[:3])
    assert res.low.length == res.env_steps and res.low.obs.shape[0] == res.env_steps + 1


def test_unreachable_subgoal_gets_zero_reward_and_ends_the_episode() -> None:
    env = PointReachEnv(reach_y=0.05)
    demo = np.array([[0.0, 0.0, 0.0], [0.0, 0.15, 0.0], [0.02, 0.0, 0.0]], np.float32)
    res = rollout(
        env,
        demo,
        FixedMeta([0, 0, 0]),
        ScriptedLow(),
        window_size=2,
        threshold_m=0.02,
        greedy=True,
        rng=np.random.default_rng(0),
        seed=0,
    )
    assert res.chosen == [0, 1] and res.reached == [0] and not res.success
    assert [m.reward for m in res.meta] == [1.0, 0.0] and res.meta[-1].done
    assert res.env_steps == env.max_episode_steps  # the low level kept trying until the time limit
    np.testing.assert_array_equal(res.low.goals[-1], demo[1])
