"""Checkpoint/resume equivalence: stopping and resuming gives the uninterrupted run's weights,
also when the stop is a SIGTERM / Ctrl-C to a running `train` (it checkpoints at the episode's end
and exits 130), with or without the meta worker of `learner_processes = 2`."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from silo.checkpoint import CheckpointError
from silo.config import TrainConfig
from silo.testing.runs import FAKE_TRAIN_SCRIPT, train_on_fake

ROOT = Path(__file__).resolve().parents[1]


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
    train_on_fake(cfg, out, resume=resume)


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


@pytest.mark.parametrize("bad", ["{not json", "[1, 2]", '{"episodes": 3}'])
def test_corrupt_counters_name_the_file_and_keep_the_checkpoint(tmp_path: Path, bad: str) -> None:
    _run(_cfg(100), tmp_path)
    state = tmp_path / "checkpoint" / "state.json"
    state.write_text(bad)
    weights = (tmp_path / "checkpoint" / "weights.safetensors").read_bytes()
    with pytest.raises(CheckpointError, match=r"state\.json: unreadable counters"):
        _run(_cfg(200), tmp_path, resume=True)
    assert state.read_text() == bad  # nothing overwritten
    assert (tmp_path / "checkpoint" / "weights.safetensors").read_bytes() == weights


def test_bad_config_value_names_the_field() -> None:
    with pytest.raises(ValueError, match="her_p"):
        dataclasses.replace(_cfg(10), her_p=1.5)
    with pytest.raises(ValueError, match="unknown config field"):
        TrainConfig.from_dict({"nope": 1})
    with pytest.raises(ValueError, match="'lr'"):
        TrainConfig.from_dict({"lr": "fast"})


SIGNAL_CFG = _cfg(10**7)  # the steps are never reached: the signal stops the run


@pytest.mark.parametrize(
    "sig,processes",
    [(signal.SIGTERM, 1), (signal.SIGINT, 1), (signal.SIGINT, 2)],
    ids=["sigterm", "sigint", "sigint-with-meta-worker"],
)
def test_signal_checkpoints_and_resume_matches_an_unstopped_run(
    tmp_path: Path, sig: signal.Signals, processes: int
) -> None:
    """The signal goes to the run's whole process group, as a terminal's Ctrl-C does. With
    `learner_processes = 2` it reaches the meta worker too, which keeps going while the learner
    checkpoints (pulling the worker's Adam state); resumed with a new worker, the run ends with
    the weights of an unstopped one-process run."""
    out = tmp_path / "stopped"
    cfg = dataclasses.replace(SIGNAL_CFG, learner_processes=processes)
    proc = subprocess.Popen(
        [sys.executable, "-c", FAKE_TRAIN_SCRIPT, str(out), json.dumps(cfg.to_dict())],
        cwd=ROOT,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own group, as a terminal's foreground job
    )
    try:
        deadline = time.monotonic() + 120
        while not (out / "metrics.csv").exists():  # past the first evaluation (400 env steps)
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "the run wrote no evaluation in 120 s"
            time.sleep(0.1)
        os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "--resume" in err
    assert "MetaWorkerError" not in err
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    stopped_at = int(state["env_steps"])
    assert stopped_at >= 400
    assert not (out / "final_eval.json").exists()

    final = stopped_at + 300
    _run(dataclasses.replace(cfg, steps=final), out, resume=True)
    _run(dataclasses.replace(SIGNAL_CFG, steps=final), tmp_path / "straight")  # one process
    a = load_file(str(tmp_path / "straight" / "checkpoint" / "weights.safetensors"))
    b = load_file(str(out / "checkpoint" / "weights.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
