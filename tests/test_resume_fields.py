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
    from silo.cli import build_parser
    from silo.flags import train_config

    out = _checkpointed(tmp_path)
    args = build_parser().parse_args(
        ["train", "--out", str(out), "--resume", "--learner-processes", "2", "--lr", "0.5", "--steps", "3000"]
    )
    cfg = train_config(args)
    assert (cfg.learner_processes, cfg.steps, cfg.lr, cfg.task) == (2, 3000, 1e-3, "pick-and-place")


def test_distributed_driver_and_learner_resume_flags(tmp_path: Path) -> None:
    from services.learner.cli import build_parser as learner_parser
    from services.learner.cli import config_for
    from services.train import build_parser as driver_parser
    from silo.flags import train_config

    out = _checkpointed(tmp_path)
    driver = train_config(
        driver_parser().parse_args(["--out", str(out), "--resume", "--learner-processes", "2", "--meta-window", "3"])
    )
    assert (driver.learner_processes, driver.meta_window, driver.steps) == (2, 7, 1000)
    # the learner reads the same checkpoint, with the resume fields given on top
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


def test_learner_reads_the_run_folder_config(tmp_path: Path) -> None:
    """The driver writes the run's config (its resume fields included) to `<out>/config.json`; the
    learner, started with no config flags, takes the checkpoint's config with those resume fields."""
    import dataclasses

    from services.learner.cli import build_parser as learner_parser
    from services.learner.cli import config_for

    out = _checkpointed(tmp_path)
    current = dataclasses.replace(SAVED, steps=3000, learner_processes=2, lr=0.5)
    (out / "config.json").write_text(json.dumps(current.to_dict()))
    cfg = config_for(learner_parser().parse_args(["--out", str(out)]), out)
    assert (cfg.steps, cfg.learner_processes, cfg.lr, cfg.meta_window) == (3000, 2, 1e-3, 7)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    (fresh / "config.json").write_text(json.dumps(current.to_dict()))
    cfg = config_for(learner_parser().parse_args(["--out", str(fresh), "--seed", "5"]), fresh)
    assert cfg == dataclasses.replace(current, seed=5)


def test_learner_options_travel_as_flags() -> None:
    """`learner_argv` is read back by the learner's parser as the same options (no hand-built list)."""
    from services.learner.cli import build_parser as learner_parser
    from services.learner.options import LearnerOptions, learner_argv, options_from_args

    opts = LearnerOptions(
        redis_url="redis://10.0.0.2:7000/0",
        key_prefix="p",
        grpc_host="0.0.0.0",
        grpc_port=50999,
        metrics_host="0.0.0.0",
        metrics_port=-1,
        advertise_host="10.0.0.2",
        env_factory="silo.testing.fakes:make_env",
        publish_every=7,
        tensorboard=False,
    )
    args = learner_parser().parse_args(["--out", "x", *learner_argv(opts)])
    assert options_from_args(args) == opts
    assert options_from_args(learner_parser().parse_args(["--out", "x", *learner_argv(LearnerOptions())])) == (
        LearnerOptions()
    )
