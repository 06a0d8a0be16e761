"""`learner_threads = 2` (the meta update on a second thread) gives exactly the one-thread numbers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.replay import LowEpisode, MetaTransition

OBS, ACT, T, W = 8, 2, 20, 5


def filled(threads: int) -> SiloAgent:
    agent = SiloAgent(TrainConfig(meta="learned", batch_size=32, hidden=32, learner_threads=threads), OBS, ACT, T)
    rng = np.random.default_rng(0)
    for _ in range(10):
        obs = rng.normal(size=(T + 1, OBS)).astype(np.float32)
        ag = obs[:, :3] * 0.05
        ep = LowEpisode(
            obs=obs, achieved=ag, goals=ag[1:] + 0.01, actions=rng.uniform(-1, 1, (T, ACT)).astype(np.float32)
        )
        metas = []
        for j in range(3):
            c = rng.normal(size=(W, 3)).astype(np.float32)
            m = np.ones(W, np.float32)
            metas.append(MetaTransition(obs[j], c, m, int(rng.integers(W)), float(j % 2), obs[j + 1], c, m, j == 2))
        agent.low_replay.add(ep)
        for tr in metas:
            agent.meta_replay.add(tr)
        agent.note_episode(ep, metas, T)
    return agent


def test_two_learner_threads_give_the_same_weights_and_stats() -> None:
    one, two = filled(1), filled(2)
    torch.manual_seed(1)  # SAC's draws come from torch's global generator: the same for both
    s1 = one.update(25)
    torch.manual_seed(1)
    s2 = two.update(25)
    assert s1 == s2
    w1, w2 = one.weights(), two.weights()
    assert w1.keys() == w2.keys()
    for k in w1:
        assert torch.equal(w1[k], w2[k]), k
    assert one.updates == two.updates == 25
    assert two._meta_thread is not None and one._meta_thread is None


@pytest.mark.parametrize("bad", [0, 3])
def test_learner_threads_must_be_1_or_2(bad: int) -> None:
    with pytest.raises(ValueError, match="learner_threads"):
        TrainConfig(learner_threads=bad)
