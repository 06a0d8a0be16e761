"""Checkpoints: everything needed to resume a run exactly, written atomically.

Layout of `<run>/checkpoint/`:
- `weights.safetensors`: every parameter and buffer (including target networks, normalisers),
  with the digest of its tensors that loading verifies (`silo.weights_file`);
- `optim.pt`: optimiser states and the torch RNG (read back with `weights_only=True`);
- `replay.npz`: both replays as plain arrays (`allow_pickle=False`);
- `state.json`: counters and the numpy RNG state; `config.json`: the run's `TrainConfig`;
- `embedding/` (`EMBEDDING_DIR`; runs that refresh their position predictor only): `silo.embeddings.refresh`.
A checkpoint is written into a temporary sibling folder and renamed into place, so a crash
leaves either the old checkpoint or the new one, never a mix. It is private to the user: the
checkpoint folder and the run folder holding it 0700, its files 0600 (a release is published
data, with ordinary modes).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import safe_open

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.private_files import make_private_dir, make_private_tree
from silo.weights_file import WeightsFileError, load_tensors, save_tensors

WEIGHTS = "weights.safetensors"
CONFIG = "config.json"
EMBEDDING_DIR = "embedding"
"""The sub-folder holding a refreshed position predictor's state (`silo.embeddings.refresh`)."""


class CheckpointError(ValueError):
    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")


def _write_dir(final: Path, write: Any, private: bool = True) -> None:
    """Fill a temporary sibling of `final` with `write(tmp)` and swap it in atomically.

    `private` (a checkpoint: the run's state): `final` 0700, its files 0600, and the folder
    holding it (the run folder) 0700 (`silo.private_files`). Otherwise (a release: published
    data) ordinary modes from the umask."""
    if private:
        make_private_dir(final.parent)
    else:
        final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))  # 0700
    try:
        write(tmp)
        if private:
            make_private_tree(tmp)
        else:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o777 & ~umask)
            for f in tmp.rglob("*"):
                os.chmod(f, (0o777 if f.is_dir() else 0o666) & ~umask)
        old = final.with_name(final.name + ".old")
        if final.exists():
            if old.exists():
                shutil.rmtree(old)
            os.replace(final, old)
        os.replace(tmp, final)
        if old.exists():
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def save_checkpoint(
    agent: SiloAgent,
    final: Path,
    extra: dict[str, Any] | None = None,
    extra_dirs: dict[str, Callable[[Path], None]] | None = None,
) -> None:
    """Write the agent's full training state to `final` atomically (a new folder swapped in).

    `extra` goes into state.json; each `extra_dirs` entry name -> writer fills the sub-folder
    `name` (e.g. the predictor refresh's `embedding/`), inside the same atomic swap."""

    def write(tmp: Path) -> None:
        for name, write_dir in (extra_dirs or {}).items():
            write_dir(tmp / name)
        save_tensors(agent.weights(), tmp / WEIGHTS)
        torch.save(agent.optimizer_state(), tmp / "optim.pt")
        arrays = {f"low.{k}": v for k, v in agent.low_replay.state().items()}
        arrays.update({f"meta.{k}": v for k, v in agent.meta_replay.state().items()})
        np.savez(tmp / "replay.npz", **arrays)
        (tmp / "state.json").write_text(json.dumps({**agent.counters(), **(extra or {})}))
        (tmp / CONFIG).write_text(json.dumps(agent.cfg.to_dict(), indent=2))

    _write_dir(final, write)


def save_release(agent: SiloAgent, final: Path, info: dict[str, Any]) -> None:
    """Small inference-only release: config, actor + meta Q weights, and a README-able info."""

    def write(tmp: Path) -> None:
        save_tensors(agent.inference_weights(), tmp / WEIGHTS)
        (tmp / CONFIG).write_text(json.dumps(agent.cfg.to_dict(), indent=2))
        (tmp / "info.json").write_text(json.dumps(info, indent=2))

    _write_dir(final, write, private=False)


def resolve_checkpoint(path: Path) -> Path:
    """The checkpoint folder `path` names: a run folder's `checkpoint/` (when it holds one), else
    `path` itself (a checkpoint or a release folder). Checks nothing else: `read_config` does."""
    if (path / "checkpoint" / CONFIG).is_file():
        return path / "checkpoint"
    return path


def read_config(path: Path) -> TrainConfig:
    cfg_path = path / CONFIG
    if not cfg_path.is_file():
        raise CheckpointError(path, f"no {CONFIG} (not a silo checkpoint)")
    try:
        return TrainConfig.from_dict(json.loads(cfg_path.read_text()))
    except (json.JSONDecodeError, ValueError, TypeError) as exc:
        raise CheckpointError(cfg_path, f"bad config: {exc}") from exc


def read_state(path: Path) -> dict[str, Any]:
    """A checkpoint's `state.json` (counters and RNG state); `CheckpointError` names a bad one."""
    state_path = path / "state.json"
    try:
        state: dict[str, Any] = json.loads(state_path.read_text())
        int(state["env_steps"])  # a list, a string or a missing count fails here, not mid-resume
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(state_path, f"unreadable counters: {exc!r}") from exc
    return state


def load_weights(agent: SiloAgent, path: Path) -> None:
    """Load full or inference-only weights into `agent` (the missing training parts stay as built)."""
    try:
        weights = load_tensors(path / WEIGHTS)
    except WeightsFileError as exc:  # unreadable, or its tensors do not match their digest
        raise CheckpointError(exc.path, exc.problem) from exc
    full = any(k.startswith("low.critic.") for k in weights)
    try:
        agent.load_weights(weights, strict=full)
    except RuntimeError as exc:
        raise CheckpointError(path / WEIGHTS, f"weights do not fit the config: {exc}") from exc


def init_weights_file(source: str | Path) -> Path:
    """The weights file `TrainConfig.init_weights` names, checked to hold full training weights.

    `source` is a `.safetensors` file or a folder holding `weights.safetensors` (a run's
    `checkpoint/`, a recorded run). Raises CheckpointError for a missing or unreadable file and for
    inference-only weights (a release folder: actor and meta Q only), which cannot start training.
    """
    path = Path(source)
    file = path / WEIGHTS if path.is_dir() else path
    if not file.is_file():
        raise CheckpointError(file, "no weights file to start from (config field 'init_weights')")
    try:
        with safe_open(str(file), framework="pt") as f:
            keys = set(f.keys())
    except Exception as exc:  # safetensors raises several types for a bad file
        raise CheckpointError(file, f"unreadable weights: {exc}") from exc
    parts = ("low.critic.", "low.critic_target.", "low.log_alpha", "meta.q_target.")
    missing = [p for p in parts if not any(k.startswith(p) for k in keys)]
    if missing:
        raise CheckpointError(
            file,
            f"not full training weights (no {', '.join(missing)}): a release holds only the actor and meta Q; "
            "start from a run's checkpoint/ instead (config field 'init_weights')",
        )
    return file


def init_from_weights(agent: SiloAgent, source: str | Path) -> Path:
    """Load every parameter and buffer of another run's full weights into a freshly built `agent`.

    Only the networks (and their normalisers) change; optimisers, replays, counters and RNGs stay
    as built, so the run's env steps, warm-up and epsilon schedule start from zero. Returns the
    file read. Raises CheckpointError as `init_weights_file` does, and for weights of other network
    or observation sizes.
    """
    file = init_weights_file(source)
    try:
        weights = load_tensors(file)
    except WeightsFileError as exc:
        raise CheckpointError(exc.path, exc.problem) from exc
    try:
        agent.load_weights(weights, strict=True)
    except RuntimeError as exc:
        problem = f"weights do not fit this run's networks (config field 'init_weights'): {exc}"
        raise CheckpointError(file, problem) from exc
    return file


def load_checkpoint(agent: SiloAgent, path: Path) -> dict[str, Any]:
    """Restore weights, optimisers, replays, counters and RNGs; returns state.json."""
    load_weights(agent, path)
    agent.load_optimizer_state(torch.load(path / "optim.pt", weights_only=True))
    with np.load(path / "replay.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    agent.low_replay.load_state({k[4:]: v for k, v in arrays.items() if k.startswith("low.")})
    agent.meta_replay.load_state({k[5:]: v for k, v in arrays.items() if k.startswith("meta.")})
    state = read_state(path)
    agent.load_counters(state)
    return state
