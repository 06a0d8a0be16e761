"""Smoke run of the real pipeline through the console entry: demos -> silo train -> silo eval.

Real robosuite, tiny budgets: it shows the commands work end to end (files, checkpoint,
resume, evaluation JSON), not that they learn (tests/test_learning.py does that).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from silo.demos.format import frames_digest, load_demos


def silo(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The `silo` console script (`services.cli`, which adds `train --distributed` to `silo.cli`)."""
    cmd = [sys.executable, "-m", "services.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=600)


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("demos")
    train, test = d / "train.h5", d / "test.h5"
    for split, path in (("train", train), ("test", test)):
        r = silo(
            "demos",
            "generate",
            "--task",
            "obstacle-push",
            "--split",
            split,
            "--num",
            "2",
            "--quiet",
            "--out",
            str(path),
        )
        assert r.returncode == 0, r.stderr
    return train, test


def test_train_resume_and_eval(tmp_path: Path, demo_files: tuple[Path, Path]) -> None:
    train, test = demo_files
    out = tmp_path / "run"
    common = [
        "--eval-every",
        "100",
        "--eval-num",
        "1",
        "--warmup-episodes",
        "2",
        "--random-action-episodes",
        "2",
        "--updates-per-episode",
        "5",
        "--batch-size",
        "32",
        "--checkpoint-every",
        "100",
    ]
    r = silo(
        "train",
        "--task",
        "obstacle-push",
        "--meta",
        "learned",
        "--seed",
        "1",
        "--steps",
        "150",
        "--train-demos",
        str(train),
        "--eval-demos",
        str(test),
        "--out",
        str(out),
        "--no-progress",
        *common,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["num_demos"] == 2 and 0.0 <= summary["success_rate"] <= 1.0
    for name in (
        "config.json",
        "metrics.csv",
        "final_eval.json",
        "checkpoint/weights.safetensors",
        "checkpoint/optim.pt",
        "checkpoint/replay.npz",
        "checkpoint/state.json",
    ):
        assert (out / name).is_file(), name
    steps_before = json.loads((out / "checkpoint" / "state.json").read_text())["env_steps"]

    r = silo("train", "--out", str(out), "--resume", "--steps", "250", "--no-progress")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((out / "checkpoint" / "state.json").read_text())["env_steps"] >= 250 > steps_before

    r = silo("eval", "--checkpoint", str(out), "--demos", str(test), "--num", "2", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    result = json.loads(r.stdout)
    assert result["num_demos"] == 2 and set(result) >= {"success_rate", "coverage", "task", "meta"}
    assert result["demos"] == str(test)
    assert result["demos_frames_sha256"] == frames_digest(load_demos(test)[:2])  # the demos evaluated
    assert (result["embedding"], result["embedding_weights"]) == ("state", None)  # what the checks used
    assert "true_position_check" not in result  # only for a learned embedding
    assert result["meta_window"] == 5  # the run's own (the default)

    r = silo("eval", "--checkpoint", str(out), "--demos", str(test), "--num", "1", "--meta-window", "10", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["meta_window"] == 10
    r = silo("eval", "--checkpoint", str(out), "--demos", str(test), "--meta-window", "0", "--json")
    assert r.returncode == 2 and "meta_window" in r.stderr and "Traceback" not in r.stderr

    r = silo("eval", "--checkpoint", str(out), "--demos", str(test), "--num", "2")
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith(f"success_rate {result['success_rate']:.3f}") and "true position" not in r.stdout


def test_bad_inputs_give_clear_errors(tmp_path: Path, demo_files: tuple[Path, Path]) -> None:
    train, test = demo_files
    r = silo(
        "train",
        "--task",
        "obstacle-push",
        "--her-p",
        "2.0",
        "--train-demos",
        str(train),
        "--eval-demos",
        str(test),
        "--out",
        str(tmp_path / "x"),
    )
    assert r.returncode == 2 and "her_p" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file at all")
    r = silo(
        "train",
        "--task",
        "obstacle-push",
        "--train-demos",
        str(bad),
        "--eval-demos",
        str(test),
        "--out",
        str(tmp_path / "y"),
    )
    assert r.returncode == 2 and str(bad) in r.stderr and "Traceback" not in r.stderr
    r = silo("eval", "--checkpoint", str(tmp_path), "--json")
    assert r.returncode == 2 and "not a silo checkpoint" in r.stderr
    # a release has no critics: it cannot warm-start training, locally or distributed
    release = Path(__file__).resolve().parents[1] / "results" / "obstacle-push"
    for extra in ([], ["--distributed"]):
        out = tmp_path / f"warm{len(extra)}"
        r = silo(
            "train",
            *extra,
            "--init-weights",
            str(release),
            "--train-demos",
            str(train),
            "--eval-demos",
            str(test),
            "--out",
            str(out),
        )
        assert r.returncode == 2 and "not full training weights" in r.stderr and "Traceback" not in r.stderr
        assert str(release) in r.stderr and not (out / "checkpoint").exists()
