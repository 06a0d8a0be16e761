"""Weight files carry a digest of their tensors, verified on load (`silo.weights_file`).

A release, a checkpoint, a distributed learner checkpoint and a position predictor written now
hold the digest; 4 KB of random bytes in their tensor data are refused at load with one line
naming the file, where safetensors alone loads them. Files from before digests load with a
warning; the released policies under results/ carry a digest and load without one.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from silo.agent import SiloAgent
from silo.checkpoint import WEIGHTS, CheckpointError, init_from_weights, load_weights, save_checkpoint, save_release
from silo.config import TrainConfig
from silo.distributed.learner_checkpoint import load_learner_checkpoint, save_learner_checkpoint
from silo.weights_file import DIGEST_KEY, WeightsFileError, add_digest, load_tensors, save_tensors, tensors_digest

REPO = Path(__file__).resolve().parents[1]
RELEASES = sorted(REPO.glob("results/*/weights.safetensors"))


def agent() -> SiloAgent:
    return SiloAgent(TrainConfig(seed=3), obs_dim=6, act_dim=3, max_len=20)


def corrupt_data(file: Path, nbytes: int = 4096) -> None:
    """Overwrite `nbytes` of `file`'s tensor data (past its header) with random bytes."""
    raw = bytearray(file.read_bytes())
    start = 8 + int.from_bytes(raw[:8], "little")  # safetensors: u64 header length, header, data
    assert len(raw) - start > nbytes
    offset = start + (len(raw) - start - nbytes) // 2
    raw[offset : offset + nbytes] = np.random.default_rng(0).integers(0, 256, nbytes, dtype=np.uint8).tobytes()
    file.write_bytes(bytes(raw))


def digest_of(file: Path) -> str | None:
    with safe_open(str(file), framework="pt") as f:
        return (f.metadata() or {}).get(DIGEST_KEY)


def test_a_corrupted_release_is_refused_at_load_with_one_line(tmp_path: Path) -> None:
    a = agent()
    save_release(a, tmp_path / "rel", {"note": "test"})
    file = tmp_path / "rel" / WEIGHTS
    assert digest_of(file) == tensors_digest(a.inference_weights())
    load_weights(agent(), tmp_path / "rel")  # intact: loads
    corrupt_data(file)
    load_file(str(file))  # safetensors alone sees nothing wrong
    with pytest.raises(CheckpointError) as err:
        load_weights(agent(), tmp_path / "rel")
    message = str(err.value)
    assert "\n" not in message and message.startswith(f"{file}: ") and "digest" in message


def test_checkpoints_and_learner_checkpoints_are_verified(tmp_path: Path) -> None:
    a = agent()
    save_checkpoint(a, tmp_path / "ckpt")
    save_learner_checkpoint(a, tmp_path / "learner", {"weights_version": 1})
    for folder in (tmp_path / "ckpt", tmp_path / "learner"):
        assert digest_of(folder / WEIGHTS) == tensors_digest(a.weights())
    b = agent()
    init_from_weights(b, tmp_path / "ckpt")
    assert tensors_digest(b.weights()) == tensors_digest(a.weights())
    for folder in (tmp_path / "ckpt", tmp_path / "learner"):
        corrupt_data(folder / WEIGHTS)
    with pytest.raises(CheckpointError, match="does not match the file's digest"):
        init_from_weights(agent(), tmp_path / "ckpt")
    with pytest.raises(CheckpointError, match="does not match the file's digest"):
        load_learner_checkpoint(agent(), tmp_path / "learner")


def test_a_corrupted_position_predictor_is_refused(tmp_path: Path) -> None:
    from silo.embeddings.position_predictor import WEIGHTS_FILE, load_predictor, save_predictor

    released = REPO / "results" / "position-predictor" / "obstacle-push"
    predictor = load_predictor(released)
    save_predictor(predictor, tmp_path / "pp")
    assert digest_of(tmp_path / "pp" / WEIGHTS_FILE) is not None
    load_predictor(tmp_path / "pp")
    corrupt_data(tmp_path / "pp" / WEIGHTS_FILE)
    with pytest.raises(WeightsFileError, match="does not match the file's digest"):
        load_predictor(tmp_path / "pp")


def test_a_file_without_a_digest_loads_with_a_warning_and_can_be_given_one(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    tensors = {"a": torch.arange(6, dtype=torch.float32).reshape(2, 3), "b": torch.tensor([7], dtype=torch.int64)}
    old = tmp_path / "old.safetensors"
    save_file(tensors, str(old), metadata={"kept": "yes"})
    os.chmod(old, 0o640)
    with caplog.at_level(logging.WARNING, logger="silo.weights_file"):
        loaded = load_tensors(old)
    warning = f"{old}: no tensor digest (a file from before digests): its data cannot be verified"
    assert [r.message for r in caplog.records] == [warning]
    assert tensors_digest(loaded) == tensors_digest(tensors)
    assert add_digest(old) is True and add_digest(old) is False
    assert digest_of(old) == tensors_digest(tensors) and os.stat(old).st_mode & 0o777 == 0o640
    with safe_open(str(old), framework="pt") as f:
        assert (f.metadata() or {})["kept"] == "yes"
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="silo.weights_file"):
        assert tensors_digest(load_tensors(old)) == tensors_digest(tensors)
    assert caplog.records == []
    corrupt_data(old, nbytes=8)
    with pytest.raises(WeightsFileError):
        add_digest(old)  # a wrong digest is not papered over


def test_an_unreadable_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with pytest.raises(WeightsFileError) as err:
        load_tensors(bad)
    assert "\n" not in str(err.value) and str(bad) in str(err.value)
    save_tensors({"x": torch.zeros(3)}, tmp_path / "ok.safetensors")
    assert tensors_digest(load_tensors(tmp_path / "ok.safetensors")) == tensors_digest({"x": torch.zeros(3)})


@pytest.mark.parametrize("file", RELEASES, ids=lambda p: p.parent.name)
def test_released_policies_carry_a_digest_and_load_without_a_warning(
    file: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    assert digest_of(file) is not None
    with caplog.at_level(logging.WARNING, logger="silo.weights_file"):
        load_tensors(file)
    assert caplog.records == []
    copy = tmp_path / file.name
    shutil.copy(file, copy)
    corrupt_data(copy)
    with pytest.raises(WeightsFileError):
        load_tensors(copy)


def test_there_are_released_policies() -> None:
    assert len(RELEASES) >= 5
