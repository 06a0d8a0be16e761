"""`learner_threads = 2` (the meta update on a second thread) gives exactly the one-thread numbers."""

from __future__ import annotations

import pytest
import torch

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.testing.runs import add_random_episodes

OBS, ACT, T, W = 8, 2, 20, 5


def filled(threads: int) -> SiloAgent:
    agent = SiloAgent(TrainConfig(meta="learned", batch_size=32, hidden=32, learner_threads=threads), OBS, ACT, T)
    add_random_episodes(agent, 10, 0, W)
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
