"""Helpers the tests share: random replay contents for an agent, and `train` runs on the fake env.

`add_random_episodes` fills an agent's replays with random episodes (and updates its normalisers
and counters) so its update can run; `train_on_fake` runs `silo.train.train` on `PointReachEnv`
with fixed demonstrations; `FAKE_TRAIN_SCRIPT` does the same in a child process
(`python -c FAKE_TRAIN_SCRIPT OUT CONFIG_JSON`, exit 130 after a signal's checkpoint), for tests
that stop a run with a signal.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.replay import LowEpisode, MetaTransition
from silo.testing.fakes import PointReachEnv, point_demos


def add_random_episodes(agent: SiloAgent, n: int, seed: int, window: int = 5, metas_per_episode: int = 3) -> None:
    """`n` random episodes of the agent's sizes, each with `metas_per_episode` meta transitions
    (the last one terminal), into its replays, through `note_episode`."""
    rng = np.random.default_rng(seed)
    t, obs_dim, act_dim = agent.max_len, agent.obs_dim, agent.act_dim
    for _ in range(n):
        obs = rng.normal(size=(t + 1, obs_dim)).astype(np.float32)
        ag = obs[:, : agent.goal_dim] * 0.05
        ep = LowEpisode(
            obs=obs, achieved=ag, goals=ag[1:] + 0.01, actions=rng.uniform(-1, 1, (t, act_dim)).astype(np.float32)
        )
        metas = []
        for j in range(metas_per_episode):
            c = rng.normal(size=(window, agent.goal_dim)).astype(np.float32)
            m = np.ones(window, np.float32)
            last = j == metas_per_episode - 1
            metas.append(MetaTransition(obs[j], c, m, int(rng.integers(window)), float(j % 2), obs[j + 1], c, m, last))
        agent.low_replay.add(ep)
        for tr in metas:
            agent.meta_replay.add(tr)
        agent.note_episode(ep, metas, t)


def train_on_fake(cfg: TrainConfig, out: Path, resume: bool = False) -> dict[str, Any]:
    """`train` on `PointReachEnv` with 5 training and 3 held-out `point_demos`."""
    from silo.train import train

    return train(
        cfg,
        out,
        resume=resume,
        progress=False,
        env=PointReachEnv(),
        train_demos=point_demos(5, 0),
        eval_demos=point_demos(3, 1),
    )


FAKE_TRAIN_SCRIPT = """
import json, sys
from pathlib import Path
from silo.config import TrainConfig
from silo.testing.runs import train_on_fake
cfg = TrainConfig.from_dict(json.loads(sys.argv[2]))
try:
    train_on_fake(cfg, Path(sys.argv[1]))
except KeyboardInterrupt as exc:
    print(f"interrupted: {exc}", file=sys.stderr)
    sys.exit(130)
"""
