"""Does it learn: SILO on the fake C-shaped reaching task must learn to skip unreachable frames.

Sized to a couple of minutes on 2 cores. The threshold is well below what the run reaches
(1.0 in development runs at 8K steps) and well above what a policy that does not skip can get
(0: every demonstration passes through frames outside the reach box).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from silo.config import TrainConfig
from silo.evaluate import evaluate
from silo.rollout import rollout
from silo.testing.fakes import PointReachEnv, point_demos
from silo.train import train


def test_sequential_following_cannot_succeed_on_the_fake_task() -> None:
    from silo.agents.meta import SequentialMeta

    class Straight:
        def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool) -> np.ndarray:
            return np.clip((goal - obs[:3]) / 0.02, -1, 1).astype(np.float32)

    res = evaluate(PointReachEnv(), point_demos(10, 1), SequentialMeta(), Straight(), window_size=5, threshold_m=0.02)
    assert res["success_rate"] == 0.0


def test_learned_meta_learns_to_skip(tmp_path: Path) -> None:
    cfg = TrainConfig(
        meta="learned",
        seed=0,
        steps=7000,
        updates_per_episode=25,
        eval_every=3500,
        eval_num=10,
        checkpoint_every=10**9,
        warmup_episodes=10,
        random_action_episodes=10,
        epsilon_decay=0.01,
    )
    final = train(
        cfg,
        tmp_path,
        progress=False,
        env=PointReachEnv(),
        train_demos=point_demos(20, 0),
        eval_demos=point_demos(30, 1),
    )
    assert final["num_demos"] == 30
    assert final["success_rate"] >= 0.8, final
    assert final["mean_skip"] > 1.2  # it skips frames rather than following one by one
    assert (tmp_path / "metrics.csv").is_file() and any((tmp_path / "tb").iterdir())
    saved = json.loads((tmp_path / "final_eval.json").read_text())
    assert saved["success_rate"] == final["success_rate"]


def test_rollout_is_deterministic_given_seeds() -> None:
    from silo.agents.meta import RandomSkipMeta

    class Straight:
        def act(self, obs: np.ndarray, goal: np.ndarray, deterministic: bool) -> np.ndarray:
            return np.clip((goal - obs[:3]) / 0.02, -1, 1).astype(np.float32)

    demo = point_demos(1, 3)[0]
    runs = [
        rollout(
            PointReachEnv(),
            demo,
            RandomSkipMeta(),
            Straight(),
            window_size=5,
            threshold_m=0.02,
            greedy=False,
            rng=np.random.default_rng(9),
            seed=4,
        )
        for _ in range(2)
    ]
    assert runs[0].chosen == runs[1].chosen
    np.testing.assert_array_equal(runs[0].low.obs, runs[1].low.obs)
