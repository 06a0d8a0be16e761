"""The arithmetic of the scaling model (`bench/scaling/model.py`) on given parts: each limit, the
bottleneck chosen, the shared-cores cap, the crossovers, and the env steps to a success rate read
from recorded runs' metrics.csv files (`bench/scaling/recorded.py`; warm starts counting the run
they started from)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from bench.scaling.model import Parts, check, crossover, predict, run_updates_per_step
from bench.scaling.recorded import steps_to_success, success_target

PARTS = Parts(
    actor_cpu_s_per_step=0.02,  # 50 env steps/s per actor
    learner_cpu_s_per_update=0.004,
    learner_cpu_s_per_episode=0.05,  # 0.001 s per env step at 50 steps per episode
    updates_per_step=1.0,
    steps_per_episode=50.0,
    redis_cpu_s_per_episode=0.01,  # 5,000 steps/s by CPU
    redis_episodes_per_s=80.0,  # 4,000 steps/s by fsync
    weight_fetch_bytes=150_000.0,
    episode_bytes=25_000.0,
    link_bytes_per_s=1e6,  # 1e6 / (200,000 / 50) = 250 steps/s
)


def test_each_limit_and_the_smallest_is_the_bottleneck() -> None:
    p = predict(PARTS, 2)
    assert p["limits"]["actors"] == pytest.approx(100.0)
    assert p["limits"]["learner"] == pytest.approx(1 / 0.005)  # 200
    assert p["limits"]["redis"] == pytest.approx(4000.0)  # the fsync-bound rate, under the CPU bound
    assert p["limits"]["network"] == pytest.approx(250.0)
    assert p["bottleneck"] == "actors" and p["env_steps_per_s"] == pytest.approx(100.0)
    assert "shared cores" not in p["limits"]
    many = predict(PARTS, 8)
    assert many["bottleneck"] == "learner" and many["env_steps_per_s"] == pytest.approx(200.0)
    assert predict(PARTS, 8, without=("learner",))["bottleneck"] == "network"
    fast_net = replace(PARTS, link_bytes_per_s=1e12, redis_cpu_s_per_episode=0.1)  # redis CPU: 500 steps/s
    assert predict(fast_net, 64, without=("learner",))["bottleneck"] == "redis"
    assert predict(fast_net, 64, without=("learner",))["env_steps_per_s"] == pytest.approx(500.0)


def test_shared_cores_cap() -> None:
    # a + L + r = 0.02 + 0.005 + 0.0002 CPU s per env step, on 2 cores
    p = predict(PARTS, 4, cores=2)
    assert p["limits"]["shared cores"] == pytest.approx(2 / 0.0252)
    assert p["bottleneck"] == "shared cores"
    one = predict(PARTS, 1, cores=2)  # one actor cannot use both cores
    assert one["bottleneck"] == "actors" and one["env_steps_per_s"] == pytest.approx(50.0)
    assert predict(PARTS, 1, cores=0.5)["bottleneck"] == "shared cores"
    with pytest.raises(ValueError, match="cores"):
        predict(PARTS, 1, cores=0)
    with pytest.raises(ValueError, match="actors"):
        predict(PARTS, 0)


def test_crossovers() -> None:
    assert crossover(PARTS, "learner") == 5  # 5 actors: 250 > 200 learner
    assert crossover(PARTS, "network", without=("learner",)) == 6  # 6 * 50 = 300 > 250
    assert crossover(PARTS, "redis") is None  # the learner always comes first
    assert crossover(PARTS, "redis", max_actors=64) is None


def test_run_updates_per_step_counts_the_warmup() -> None:
    assert run_updates_per_step(1500, 50, 4, 50.0) == pytest.approx(50 * 27 / 1500)
    assert run_updates_per_step(100, 50, 4, 50.0) == 0.0


def _run(root: Path, name: str, rates: list[tuple[int, float]], window: int, seed: int, warm: str = "") -> None:
    d = root / name
    d.mkdir()
    rows = ["env_steps,success_rate"] + [f"{s},{r}" for s, r in rates]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    cfg = {"meta": "learned", "meta_window": window, "seed": seed, "steps": rates[-1][0]}
    (d / "config.json").write_text(json.dumps(cfg))
    (d / "info.json").write_text(json.dumps({"warm_started_from": warm or None}))


def test_steps_to_success_from_recorded_runs(tmp_path: Path) -> None:
    _run(tmp_path, "a", [(100, 0.5), (200, 0.72), (300, 0.79)], 7, 0)
    _run(tmp_path, "a-warm", [(50, 0.6), (120, 0.81)], 7, 0, warm="a")  # 300 + 120
    _run(tmp_path, "b", [(100, 0.8), (200, 0.9)], 7, 1)
    _run(tmp_path, "c", [(100, 0.1), (500, 0.3)], 5, 0)
    lineages = steps_to_success(tmp_path)
    assert lineages["learned w=7 seed 0"]["steps_to_0.80"] == 420
    assert lineages["learned w=7 seed 0"]["steps_to_0.70"] == 200
    assert lineages["learned w=7 seed 1"]["steps_to_0.80"] == 100
    assert lineages["learned w=5 seed 0"].get("steps_to_0.70") is None
    target = success_target(lineages)
    assert target["success"] == 0.8 and target["env_steps"] == 260  # median of 420 and 100
    assert target["not_reached"] == ["learned w=5 seed 0"]
    none_08 = {k: v for k, v in lineages.items() if k != "learned w=7 seed 1"}
    none_08["learned w=7 seed 0"] = {**none_08["learned w=7 seed 0"], "steps_to_0.80": None}
    assert success_target(none_08) == {
        "success": 0.7,
        "env_steps": 200,
        "from": ["learned w=7 seed 0"],
        "not_reached": ["learned w=5 seed 0"],
    }
    assert math.isfinite(predict(PARTS, 8)["env_steps_per_s"])


def test_check_rows_use_the_cores_each_run_could_have() -> None:
    run = {
        "actors": 2,
        "learner_env_steps": 1500,
        "learner_env_steps_per_s": 20.0,
        "available_cores_before": 0.5,
        "cores_used": 0.8,
    }
    rows = check(PARTS, [run, {"actors": 4, "errors": ["Exception: timed out"]}], 2, 50, 4)
    assert len(rows) == 1  # the run that did not start is left out
    row = rows[0]
    ratio = 50 * 27 / 1500
    demand = 0.02 + ratio * 0.004 + 0.05 / 50 + 0.01 / 50
    assert row["machine_cores"] == 2 and row["probe_cores"] == 0.5 and row["used_cores"] == 0.8
    assert row["used_predicted_env_steps_per_s"] == pytest.approx(0.8 / demand)
    assert row["used_measured_over_predicted"] == pytest.approx(20.0 / (0.8 / demand))
    # 2 cores: 2 / demand = 80.6 steps/s, under the 2 actors' 100 and the learner's 217
    assert row["machine_bottleneck"] == "shared cores"
    assert row["machine_predicted_env_steps_per_s"] == pytest.approx(2 / demand)
