"""Checkpoint/resume equivalence: stopping and resuming gives the uninterrupted run's weights."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from silo.config import TrainConfig
from silo.testing.fakes import PointReachEnv, point_demos
from silo.train import train


def _cfg(steps: int) -> TrainConfig:
    return TrainConfig(
        meta="learned",
        seed=3,
        steps=steps,
        updates_per_episode=5,
        batch_size=32,
        eval_every=400,
        eval_num=3,
        checkpoint_every=10**9,
        warmup_episodes=4,
        random_action_episodes=4,
    )


def _run(cfg: TrainConfig, out: Path, resume: bool = False) -> None:
    train(
        cfg,
        out,
        resume=resume,
        progress=False,
        env=PointReachEnv(),
        train_demos=point_demos(5, 0),
        eval_demos=point_demos(3, 1),
    )


def test_resume_continues_exactly(tmp_path: Path) -> None:
    _run(_cfg(1000), tmp_path / "straight")
    _run(_cfg(500), tmp_path / "split")
    _run(_cfg(1000), tmp_path / "split", resume=True)
    a = load_file(str(tmp_path / "straight" / "checkpoint" / "weights.safetensors"))
    b = load_file(str(tmp_path / "split" / "checkpoint" / "weights.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


def test_refuses_to_overwrite_a_run_without_resume(tmp_path: Path) -> None:
    _run(_cfg(100), tmp_path)
    with pytest.raises(FileExistsError, match="--resume"):
        _run(_cfg(100), tmp_path)


def test_bad_config_value_names_the_field() -> None:
    with pytest.raises(ValueError, match="her_p"):
        dataclasses.replace(_cfg(10), her_p=1.5)
    with pytest.raises(ValueError, match="unknown config field"):
        TrainConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="'lr'"):
        TrainConfig.from_dict({"lr": "fast"})
