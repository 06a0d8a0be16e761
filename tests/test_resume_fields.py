"""On `--resume` a run keeps its checkpoint's config except `RESUME_FIELDS` (the budget and how the
updates run), which the command line may change: `silo train`, the distributed driver and the
learner process all apply the same rule."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from silo.config import RESUME_FIELDS, TrainConfig, for_resume, given_fields

SAVED = TrainConfig(task="pick-and-place", lr=1e-3, meta_window=7, steps=1000, learner_processes=1)


@pytest.mark.parametrize(
    "given,changed",
    [
        ({}, {}),
        ({"steps": 5000}, {"steps": 5000}),
        ({"learner_processes": 2}, {"learner_processes": 2}),
        ({"learner_threads": 2, "torch_threads": 2}, {"learner_threads": 2, "torch_threads": 2}),
        ({"lr": 0.5, "meta_window": 3, "task": "obstacle-push"}, {}),  # what is learned stays the checkpoint's
        ({"lr": 0.5, "learner_processes": 2}, {"learner_processes": 2}),
    ],
)
def test_for_resume_takes_only_the_resume_fields(given: dict, changed: dict) -> None:
    cfg = for_resume(SAVED, given)
    for name in SAVED.to_dict():
        assert getattr(cfg, name) == changed.get(name, getattr(SAVED, name)), name


def test_for_resume_checks_the_result() -> None:
    with pytest.raises(ValueError, match="learner_processes"):
        for_resume(SAVED, {"learner_processes": 2, "learner_threads": 2})
    assert set(RESUME_FIELDS) <= set(SAVED.to_dict())


def _checkpointed(tmp_path: Path) -> Path:
    out = tmp_path / "run"
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "config.json").write_text(json.dumps(SAVED.to_dict()))
    return out


def test_silo_train_resume_flags(tmp_path: Path) -> None:
    from silo.cli import _train_config, build_parser

    out = _checkpointed(tmp_path)
    args = build_parser().parse_args(
        ["train", "--out", str(out), "--resume", "--learner-processes", "2", "--lr", "0.5", "--steps", "3000"]
    )
    cfg = _train_config(args)
    assert (cfg.learner_processes, cfg.steps, cfg.lr, cfg.task) == (2, 3000, 1e-3, "pick-and-place")


def test_distributed_driver_and_learner_resume_flags(tmp_path: Path) -> None:
    from services.learner import build_parser as learner_parser
    from services.learner import config_for
    from services.train import build_parser as driver_parser
    from services.train import config_from_args

    out = _checkpointed(tmp_path)
    driver = config_from_args(
        driver_parser().parse_args(["--out", str(out), "--resume", "--learner-processes", "2", "--meta-window", "3"])
    )
    assert (driver.learner_processes, driver.meta_window, driver.steps) == (2, 7, 1000)
    # the driver passes the resume fields to the learner, which reads the same checkpoint
    learner = config_for(
        learner_parser().parse_args(
            ["--out", str(out), "--redis-url", "redis://x", "--steps", "2000", "--learner-processes", "2"]
        ),
        out,
    )
    assert (learner.learner_processes, learner.meta_window, learner.steps) == (2, 7, 2000)


def test_given_fields_are_the_flags_set() -> None:
    ns = argparse.Namespace(**{name: None for name in TrainConfig().to_dict()})
    ns.lr, ns.seed = 0.1, 4
    assert given_fields(ns) == {"lr": 0.1, "seed": 4}
