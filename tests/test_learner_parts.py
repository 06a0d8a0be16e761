"""Unit tests of the learner's parts on small fakes: the rate-limited training round, the
publishing schedule, the checkpoint schedule. (The learner process runs for real in
tests/test_distributed.py.)"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

from services.learner.checkpointing import CheckpointSchedule
from services.learner.publishing import PolicyPublisher
from services.learner.training import Trainer
from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.distributed.rate_limiter import SampleToInsertRatio
from silo.metrics import PrometheusWriter


class FakeAgent:
    def __init__(self) -> None:
        self.env_steps, self.updates, self.calls = 0, 0, []

    def update(self, k: int) -> dict[str, float]:
        self.calls.append(k)
        self.updates += k
        return {"low/q_loss": float(k)}


def _trainer(agent: Any, limiter: SampleToInsertRatio | None, steps: int = 1000) -> Trainer:
    mirror = SimpleNamespace(batch_size=256, last_n=0)
    feed = SimpleNamespace(mirror=mirror, sync=lambda allow, block_ms: 0.0, stored_hint=lambda: 0)
    return Trainer(agent, limiter, feed, PrometheusWriter(), steps=steps, max_len=25, update_chunk=10)  # type: ignore[arg-type]


def test_training_round_does_the_steps_the_limiter_allows_in_chunks() -> None:
    agent = FakeAgent()
    limiter = SampleToInsertRatio(20, 4, 20.0)  # 20 steps per episode from the 4th episode on
    trainer = _trainer(agent, limiter)
    assert trainer.round(on_new=lambda: None) == 0  # no episode yet: nothing to train on
    assert trainer.sample_idle_s >= 0.0
    limiter.record_insert(4)
    done = [trainer.round(on_new=lambda: None) for _ in range(5)]
    assert done == [10, 10, 0, 0, 0] and agent.calls == [10, 10]  # chunks of update_chunk
    assert sum(done) == 20 * (4 - 4 + 1)  # updates_per_episode * (E - warmup + 1)
    assert trainer.stats == {"low/q_loss": 10.0}
    assert trainer.train() == 0  # the allowance is spent until the next episode
    limiter.record_insert(1)
    assert trainer.train() == 10 and trainer.train() == 10 and trainer.train() == 0
    assert not trainer.done(0)
    agent.env_steps = 1000
    assert trainer.done(0) and not trainer.done(3)


def test_no_limiter_means_no_gradient_steps() -> None:
    trainer = _trainer(FakeAgent(), None)
    assert trainer.train() == 0


def test_publisher_publishes_every_n_steps_and_when_exploration_ends() -> None:
    cfg = TrainConfig(seed=1, random_action_episodes=2)
    agent = SiloAgent(cfg, 6, 3, 25)
    pub = PolicyPublisher("{}", initial_version=5, every=20)
    try:
        pub.publish(agent)
        assert (pub.version, pub.publishes) == (6, 1)
        pub.after_updates(agent, 10)
        assert pub.version == 6
        pub.after_updates(agent, 10)
        assert pub.version == 7
        agent.episodes = 3  # random-action exploration is over: publish at once
        assert not agent.exploring()
        pub.after_updates(agent, 0)
        assert (pub.version, pub.publishes) == (8, 3)
    finally:
        pub.close()
        agent.close()


def test_checkpoint_schedule() -> None:
    s = CheckpointSchedule(every=1000, env_steps=2500)
    assert not s.due(2999) and s.due(3000) and s.due(3100)
    s.saved(3100)
    assert not s.due(3999) and s.due(4000)


def test_checkpoint_schedule_wall_clock_cadence() -> None:
    now = [100.0]
    s = CheckpointSchedule(every=10**9, env_steps=0, every_s=300.0, clock=lambda: now[0])
    assert not s.due(50)
    now[0] = 399.9
    assert not s.due(60)
    now[0] = 400.0
    assert s.due(60)  # 300 s since the start, far from the step multiple
    s.saved(60)
    assert not s.due(70)
    now[0] = 700.0
    assert s.due(70)
    off = CheckpointSchedule(every=1000, env_steps=0, every_s=0.0, clock=lambda: now[0])
    now[0] = 10**6
    assert not off.due(999) and off.due(1000)  # 0: steps only
