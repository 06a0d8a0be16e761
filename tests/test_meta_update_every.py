"""`meta_update_every = k`: the meta double-DQN step on every k-th gradient step, the SAC step on
all; the same numbers with the meta step on a thread or in a child process; a clear error for k < 1."""

from __future__ import annotations

import pytest
import torch

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.testing.runs import add_random_episodes

OBS, ACT, T, W = 8, 2, 20, 5


def make(every: int, threads: int = 1, processes: int = 1) -> SiloAgent:
    cfg = TrainConfig(
        meta="learned",
        batch_size=32,
        hidden=32,
        updates_per_episode=7,
        meta_update_every=every,
        learner_threads=threads,
        learner_processes=processes,
    )
    agent = SiloAgent(cfg, OBS, ACT, T)
    add_random_episodes(agent, 10, 0, W)
    return agent


def adam_steps(agent: SiloAgent, which: str) -> int:
    """The Adam step count of an optimiser's first parameter (0 before any step); "meta" or "q"."""
    state = agent.optimizer_state()[which]["state"]  # pulls a meta worker's state
    return int(state[0]["step"]) if state else 0


def test_meta_steps_run_on_every_kth_gradient_step_across_calls() -> None:
    agent = make(every=3)
    stats = agent.update(1)  # step 0: a meta step
    assert "meta/q_loss" in stats and adam_steps(agent, "meta") == 1
    again = agent.update(1)  # step 1: none, the last meta diagnostics still reported
    assert again["meta/q_loss"] == stats["meta/q_loss"]
    assert adam_steps(agent, "meta") == 1
    agent.update(9)  # steps 2-10: meta steps at 3, 6, 9
    assert agent.updates == 11
    assert adam_steps(agent, "meta") == 4
    assert adam_steps(agent, "q") == 11


def test_every_one_runs_a_meta_step_per_gradient_step() -> None:
    agent = make(every=1)
    agent.update()
    assert adam_steps(agent, "meta") == adam_steps(agent, "q") == 7


@pytest.mark.parametrize(("threads", "processes"), [(2, 1), (1, 2)])
def test_a_meta_thread_or_process_gives_the_one_thread_numbers(threads: int, processes: int) -> None:
    one, other = make(3), make(3, threads, processes)
    try:
        for phase, steps in enumerate([None, 1, 1, 13]):
            torch.manual_seed(phase)  # SAC's draws come from torch's global generator: the same for both
            s1 = one.update(steps)
            torch.manual_seed(phase)
            s2 = other.update(steps)
            assert s1 == s2 and "meta/q_loss" in s1
        w1, w2 = one.weights(), other.weights()
        assert w1.keys() == w2.keys()
        for k in w1:
            assert torch.equal(w1[k], w2[k]), k
        assert adam_steps(one, "meta") == adam_steps(other, "meta") == 8  # 0, 3, ..., 21
    finally:
        other.close()


@pytest.mark.parametrize("bad", [0, -2])
def test_meta_update_every_below_one_is_refused(bad: int) -> None:
    with pytest.raises(ValueError, match="meta_update_every must be >= 1"):
        TrainConfig(meta_update_every=bad)
