"""Checkpoints of the distributed learner: `silo.checkpoint`'s layout without the replay.

The replay lives in Redis; a restarted learner rebuilds its in-memory copy from there
(`services.learner`), so `<run>/checkpoint/` holds:

- `weights.safetensors`: every parameter and buffer (target networks, normalisers included),
  with its tensors' digest (`silo.weights_file`);
- `optim.pt`: optimiser states and the torch RNG (read back with `weights_only=True`);
- `state.json`: `SiloAgent.counters()` plus the learner's extra state (`mirror`: the Redis
  mirror's position `RedisReplayMirror.state()`, `limiter`: `SampleToInsertRatio.state()`,
  `weights_version`, `replay_episodes` / `replay_steps` / `meta_transitions` at save time);
- `config.json`: the run's `TrainConfig`.

It is written atomically like `silo.checkpoint.save_checkpoint` (temporary sibling folder,
renamed into place), and `silo eval --checkpoint <run>` reads it (weights + config). It has no
`replay.npz`, so `silo train --resume` cannot continue a distributed run; `services.train
--resume` can.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from silo.agent import SiloAgent
from silo.checkpoint import CONFIG, WEIGHTS, CheckpointError, _write_dir, load_weights
from silo.weights_file import save_tensors

STATE = "state.json"
OPTIM = "optim.pt"


def save_learner_checkpoint(agent: SiloAgent, final: Path, extra: dict[str, Any]) -> None:
    """Write weights, optimiser state, counters + `extra` (JSON-able) and config to `final`, atomically."""

    def write(tmp: Path) -> None:
        save_tensors(agent.weights(), tmp / WEIGHTS)
        torch.save(agent.optimizer_state(), tmp / OPTIM)
        (tmp / STATE).write_text(json.dumps({**agent.counters(), **extra}))
        (tmp / CONFIG).write_text(json.dumps(agent.cfg.to_dict(), indent=2))

    _write_dir(final, write)


def load_learner_checkpoint(agent: SiloAgent, path: Path) -> dict[str, Any]:
    """Restore weights, optimisers, counters and RNGs into `agent`; returns `state.json`.

    The replays stay as they are (empty for a fresh agent). Raises CheckpointError for a
    missing or unreadable part.
    """
    for name in (WEIGHTS, OPTIM, STATE, CONFIG):
        if not (path / name).is_file():
            raise CheckpointError(path, f"no {name} (not a distributed learner checkpoint)")
    load_weights(agent, path)
    try:
        agent.load_optimizer_state(torch.load(path / OPTIM, weights_only=True))
        state: dict[str, Any] = json.loads((path / STATE).read_text())
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        raise CheckpointError(path, f"unreadable learner state: {exc}") from exc
    agent.load_counters(state)
    return state
