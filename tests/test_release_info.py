"""`silo.release.release_info`: a release's info.json from the run's own files.

Run folders are written by hand here (config, counters, final figures): the function reads
files only, so no networks or simulator are needed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from silo.checkpoint import CheckpointError
from silo.config import TrainConfig
from silo.release import last_env_steps, relative_to, release_info
from silo.time_budget import UNBOUNDED_STEPS

FINAL = {"num_demos": 100, "success_rate": 0.77, "coverage": 0.59, "subgoal_reach_rate": 0.97, "extra": 1}


def _run(folder: Path, cfg: TrainConfig, env_steps: int, *, actors: int = 0, resumed: tuple[int, ...] = ()) -> Path:
    """A run folder as `silo train` leaves it: checkpoint/{config,state}.json, final_eval.json,
    and for a distributed run run.json (its actors), resume.jsonl when it was resumed."""
    (folder / "checkpoint").mkdir(parents=True)
    (folder / "checkpoint" / "config.json").write_text(json.dumps(cfg.to_dict()))
    (folder / "checkpoint" / "state.json").write_text(json.dumps({"env_steps": env_steps}))
    (folder / "final_eval.json").write_text(json.dumps(FINAL))
    if actors:
        (folder / "run.json").write_text(json.dumps({"actors": [{"index": i} for i in range(actors)]}))
    if resumed:
        (folder / "resume.jsonl").write_text("".join(json.dumps({"env_steps": s}) + "\n" for s in resumed))
    return folder


def _recorded(folder: Path, cfg: TrainConfig, steps: list[int]) -> Path:
    """A recorded copy of a run (results/runs/...): config.json, metrics.csv, weights, no checkpoint/."""
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(cfg.to_dict()))
    (folder / "metrics.csv").write_text("env_steps,success_rate\n" + "".join(f"{s},0.5\n" for s in steps))
    (folder / "weights.safetensors").write_bytes(b"")
    return folder


def test_run_from_scratch(tmp_path: Path) -> None:
    cfg = TrainConfig(task="obstacle-push", seed=2, steps=1_200_000, meta_window=7)
    run = _run(tmp_path / "runs" / "op-s2", cfg, 650_123, actors=2, resumed=(112_581,))
    info = release_info(run, tmp_path / "results" / "obstacle-push", tmp_path)
    assert info["source_run"] == "runs/op-s2" and info["env_steps"] == 650_123
    assert info["held_out"] == {k: FINAL[k] for k in ("num_demos", "success_rate", "coverage", "subgoal_reach_rate")}
    assert info["recreate"] == (
        "silo train --distributed --actors 2 --task obstacle-push --meta learned --seed 2 --steps 1200000 "
        "--meta-window 7 --out runs/op-s2"
    )
    assert info["evaluate"] == "silo eval --checkpoint results/obstacle-push --demos data/obstacle-push-test.h5 --json"
    assert info["resumed_at_env_steps"] == [112_581]
    assert "warm_started_from" not in info


def test_run_ended_by_its_time_budget_alone(tmp_path: Path) -> None:
    cfg = TrainConfig(task="obstacle-push", steps=UNBOUNDED_STEPS, time_budget_s=7200.0, meta_window=7)
    run = _run(tmp_path / "runs" / "op-2h", cfg, 538_786, actors=1)
    info = release_info(run, tmp_path / "results" / "obstacle-push-2h", tmp_path)
    assert info["recreate"] == (
        "silo train --distributed --actors 1 --task obstacle-push --meta learned --seed 0 "
        "--time-budget 2h --meta-window 7 --out runs/op-2h"
    )


@pytest.mark.parametrize("as_file", [True, False], ids=["weights-file", "folder"])
def test_warm_start_from_a_recorded_copy(tmp_path: Path, as_file: bool) -> None:
    source_cfg = TrainConfig(seed=1, steps=574_623, meta_window=7)
    source = _recorded(tmp_path / "results" / "runs" / "op" / "w7-s1-575k", source_cfg, [10_000, 574_623])
    weights = source / "weights.safetensors" if as_file else source
    # the distributed front saves init_weights absolute; the release writes it relative to the repo
    cfg = TrainConfig(seed=1, steps=600_000, meta_window=7, init_weights=str(weights.resolve()), epsilon_start=0.2)
    run = _run(tmp_path / "runs" / "warm", cfg, 403_656, actors=2)
    info = release_info(run, tmp_path / "results" / "obstacle-push", tmp_path)
    assert "--init-weights results/runs/op/w7-s1-575k" in info["recreate"]
    assert "--epsilon-start 0.2" in info["recreate"] and str(tmp_path) not in info["recreate"]
    warm = info["warm_started_from"]
    assert warm["weights"] == "results/runs/op/w7-s1-575k/weights.safetensors"
    assert warm["source_run"] == "results/runs/op/w7-s1-575k"
    assert (warm["its_env_steps"], warm["total_env_steps"]) == (574_623, 574_623 + 403_656)
    assert warm["its_recreate"] == (
        "silo train --task obstacle-push --meta learned --seed 1 --steps 574623 --meta-window 7 "
        "--out runs/obstacle-push/w7-s1-575k"
    )


def test_warm_start_from_a_run_checkpoint(tmp_path: Path) -> None:
    source = _run(tmp_path / "runs" / "first", TrainConfig(seed=3, steps=100_000), 99_000, actors=1)
    cfg = TrainConfig(seed=3, steps=50_000, init_weights=str(source / "checkpoint"))
    run = _run(tmp_path / "runs" / "second", cfg, 50_000)
    warm = release_info(run, tmp_path / "rel", tmp_path)["warm_started_from"]
    assert warm["source_run"] == "runs/first" and warm["weights"] == "runs/first/checkpoint/weights.safetensors"
    assert (warm["its_env_steps"], warm["total_env_steps"]) == (99_000, 149_000)  # its checkpoint's counter
    assert warm["its_recreate"].startswith("silo train --distributed --actors 1 ") and warm["its_recreate"].endswith(
        "--out runs/first"
    )


def test_warm_start_whose_source_is_gone(tmp_path: Path) -> None:
    cfg = TrainConfig(init_weights="/elsewhere/gone/weights.safetensors")
    run = _run(tmp_path / "run", cfg, 1_000)
    warm = release_info(run, tmp_path / "rel", tmp_path)["warm_started_from"]
    assert warm["weights"] == "/elsewhere/gone/weights.safetensors"  # outside the repo: as given
    assert warm["its_env_steps"] is None and warm["total_env_steps"] is None and "its_recreate" not in warm


def test_bad_runs_are_refused(tmp_path: Path) -> None:
    run = _run(tmp_path / "run", TrainConfig(), 10)
    (run / "final_eval.json").unlink()
    with pytest.raises(FileNotFoundError, match=r"final_eval\.json"):
        release_info(run, tmp_path / "rel", tmp_path)
    (run / "checkpoint" / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match=r"config\.json"):
        release_info(run, tmp_path / "rel", tmp_path)


def test_last_env_steps_and_relative_to(tmp_path: Path) -> None:
    empty = _recorded(tmp_path / "empty", TrainConfig(), [])
    with pytest.raises(ValueError, match="no rows"):
        last_env_steps(empty)
    with pytest.raises(FileNotFoundError):
        last_env_steps(tmp_path / "nothing")
    assert relative_to(tmp_path / "a" / "b", tmp_path) == "a/b"
    assert relative_to("/not/under", tmp_path) == "/not/under"
