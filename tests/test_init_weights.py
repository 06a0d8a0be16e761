"""`init_weights`: a new run whose networks start from another run's full weights.

The networks (and normalisers) are the source's; optimisers, replays, counters and the epsilon
schedule start fresh. A release (inference weights only), a missing or corrupt file, or weights
of other sizes fail with the file named and leave no run behind.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from silo.agent import SiloAgent
from silo.checkpoint import CheckpointError, init_from_weights, save_release
from silo.config import TrainConfig
from silo.testing.fakes import PointReachEnv, point_demos
from silo.train import train


def _cfg(**kw: object) -> TrainConfig:
    base = TrainConfig(
        meta="learned",
        seed=3,
        steps=300,
        updates_per_episode=5,
        batch_size=32,
        eval_every=10**9,
        eval_num=2,
        checkpoint_every=10**9,
        warmup_episodes=4,
        random_action_episodes=4,
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


def _run(cfg: TrainConfig, out: Path) -> dict[str, torch.Tensor]:
    train(cfg, out, progress=False, env=PointReachEnv(), train_demos=point_demos(5, 0), eval_demos=point_demos(2, 1))
    return load_file(str(out / "checkpoint" / "weights.safetensors"))


def _agent(cfg: TrainConfig) -> SiloAgent:
    return SiloAgent.for_env(cfg, PointReachEnv())


def test_a_warm_started_run_keeps_the_source_networks_and_counts_afresh(tmp_path: Path) -> None:
    source = _run(_cfg(), tmp_path / "source")
    # no gradient steps in the new runs: what they end with is what they started from
    frozen = _cfg(seed=4, steps=120, updates_per_episode=0)
    warm = _run(dataclasses.replace(frozen, init_weights=str(tmp_path / "source" / "checkpoint")), tmp_path / "warm")
    cold = _run(frozen, tmp_path / "cold")
    nets = [k for k in source if k.split(".")[-1] not in ("count", "total", "total_sq", "mean", "std")]
    assert nets and {k for k in nets if k.startswith("low.critic_target.")}
    for k in nets:
        assert torch.equal(warm[k], source[k]), k
    assert not all(torch.equal(cold[k], source[k]) for k in nets)  # the seed's own networks differ
    # normalisers continue from the source's statistics; counters start at zero
    key = "low.actor.inputs.obs_norm.count"
    state = json.loads((tmp_path / "warm" / "checkpoint" / "state.json").read_text())
    assert 120 <= state["env_steps"] < 300 and state["updates"] == 0
    assert float(warm[key]) == float(source[key]) + 2 * state["env_steps"]  # obs twice: own goals + HER
    saved = json.loads((tmp_path / "warm" / "config.json").read_text())
    assert saved["init_weights"] == str(tmp_path / "source" / "checkpoint")


def test_init_from_a_weights_file_path(tmp_path: Path) -> None:
    src = _agent(_cfg())
    with torch.no_grad():
        for p in src.low.critic.parameters():
            p.add_(1.0)
    save_file(src.weights(), str(tmp_path / "w.safetensors"))
    dst = _agent(_cfg(seed=9))
    assert init_from_weights(dst, tmp_path / "w.safetensors") == tmp_path / "w.safetensors"
    for k, v in src.weights().items():
        assert torch.equal(v, dst.weights()[k]), k
    assert (dst.episodes, dst.env_steps, dst.updates) == (0, 0, 0) and dst.epsilon() == 1.0


def _release(tmp_path: Path) -> Path:
    save_release(_agent(_cfg()), tmp_path / "release", {})
    return tmp_path / "release"


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "nowhere", "no weights file"),
        (lambda d: _write(d / "bad.safetensors", b"\x10\x00\x00\x00\x00\x00\x00\x00{not json"), "unreadable weights"),
        (_release, "not full training weights"),
    ],
    ids=["missing", "corrupt", "release"],
)
def test_bad_init_weights_name_the_file_and_leave_no_run(tmp_path: Path, make: object, message: str) -> None:
    source = make(tmp_path)  # type: ignore[operator]
    out = tmp_path / "run"
    with pytest.raises(CheckpointError, match=message) as err:
        _run(_cfg(init_weights=str(source)), out)
    assert str(source) in str(err.value)
    assert not (out / "checkpoint").exists() and not (out / "config.json").exists()


def test_weights_of_other_sizes_are_refused(tmp_path: Path) -> None:
    _run(_cfg(hidden=16, steps=100), tmp_path / "small")
    with pytest.raises(CheckpointError, match="do not fit this run's networks"):
        init_from_weights(_agent(_cfg()), tmp_path / "small" / "checkpoint")


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path
