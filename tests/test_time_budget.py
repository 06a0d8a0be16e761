"""`--time-budget`: the duration syntax, the stop rule, and real runs that end by their deadline.

The local run is `silo.train.train` on the fake env (the stop rule is what is tested, not
learning); the distributed one is the real driver (embedded redis-server, local Ray, the gRPC
learner) on the fake env, as in tests/test_distributed.py.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from services.driver.run_status import finished_run
from silo.config import TrainConfig
from silo.flags import add_config_flags, config_from_args
from silo.testing.runs import train_on_fake
from silo.time_budget import MARGIN_S, SAFETY, UNBOUNDED_STEPS, Deadline, format_duration, parse_duration
from tests.test_distributed import FAKE_ENV, base_env, cfg_flags, fake_cfg, fake_demo_files, needs_redis


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("2h", 7200.0),
        ("20m", 1200.0),
        ("20min", 1200.0),
        ("90s", 90.0),
        ("1200", 1200.0),
        ("1.5h", 5400.0),
        (" 2H ", 7200.0),
    ],
)
def test_parse_duration(text: str, seconds: float) -> None:
    assert parse_duration(text) == seconds


@pytest.mark.parametrize("text", ["", "2x", "-5m", "h", "1e3", "nan", "inf", "2h30m"])
def test_bad_durations_are_one_line_errors(text: str) -> None:
    with pytest.raises(ValueError, match="bad duration") as exc:
        parse_duration(text)
    assert "\n" not in str(exc.value)


def test_format_duration_round_trips() -> None:
    for seconds in (7200.0, 1200.0, 90.0, 1234.5):
        assert parse_duration(format_duration(seconds)) == seconds


def test_deadline_keeps_the_measured_final_evaluation() -> None:
    now = [1000.0]
    d = Deadline.from_budget(600.0, final_demos=100, clock=lambda: now[0])
    assert d.reserve_s() == MARGIN_S  # nothing measured yet: only the margin
    d.note_eval(20.0, 10)  # 2 s per demo
    assert d.reserve_s() == pytest.approx(SAFETY * 2.0 * 100 + MARGIN_S)
    now[0] = 1000.0 + 600.0 - d.reserve_s() - 1.0
    assert not d.reached()
    now[0] += 1.0
    assert d.reached()
    d.note_eval(-1.0, 10)  # nonsense figures are ignored
    d.note_eval(5.0, 0)
    assert d.eval_s_per_demo == 2.0
    with pytest.raises(ValueError, match="final_demos"):
        Deadline(0.0, 0)


def _parse(*argv: str) -> TrainConfig:
    p = argparse.ArgumentParser()
    add_config_flags(p)
    return config_from_args(p.parse_args(list(argv)))


def test_time_budget_flag() -> None:
    cfg = _parse("--time-budget", "20m")
    assert cfg.time_budget_s == 1200.0 and cfg.steps == UNBOUNDED_STEPS  # the deadline ends it
    cfg = _parse("--time-budget-s", "90", "--steps", "5000")
    assert cfg.time_budget_s == 90.0 and cfg.steps == 5000  # both: whichever comes first
    assert _parse().time_budget_s == 0.0 and _parse().steps == TrainConfig().steps
    with pytest.raises(ValueError, match="time_budget_s"):
        TrainConfig(time_budget_s=-1.0)
    with pytest.raises(ValueError, match="time_budget_s"):
        TrainConfig(time_budget_s=float("inf"))


def test_bad_time_budget_on_the_command_line() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "train", "--time-budget", "2 hours", "--out", "/nonexistent/x"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "bad duration '2 hours'" in r.stderr and "Traceback" not in r.stderr


def test_local_run_ends_by_its_deadline(tmp_path: Path) -> None:
    budget = MARGIN_S + 30.0  # the setup (torch, TensorBoard) takes seconds of it on a loaded machine
    cfg = TrainConfig(
        steps=UNBOUNDED_STEPS,
        time_budget_s=budget,
        updates_per_episode=5,
        batch_size=32,
        warmup_episodes=4,
        random_action_episodes=4,
        eval_every=400,
        eval_num=2,
        checkpoint_every=10**9,
    )
    t0 = time.monotonic()
    final = train_on_fake(cfg, tmp_path)
    took = time.monotonic() - t0
    assert final["stopped_by"] == "time_budget" and final["time_budget_s"] == budget
    assert took <= budget and final["wall_s"] <= budget
    assert took >= 30.0 - 1.0  # it used the budget: it stopped only for the margin and the evaluation
    state = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert state["env_steps"] > 0 and final["num_demos"] == 3
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert rows[-1]["eval_demos"] == "3" and float(rows[-1]["eval_s"]) >= float(rows[0]["eval_s"]) >= 0.0
    assert int(rows[-1]["env_steps"]) == state["env_steps"]


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_distributed_run_ends_by_its_deadline(tmp_path: Path) -> None:
    """The driver sets the deadline in the control plane before the learner starts; the learner
    stops its updates when the final evaluation would no longer fit, evaluates and writes it."""
    train, test = fake_demo_files(tmp_path)
    budget = 120.0
    cfg = fake_cfg(train, test, steps=UNBOUNDED_STEPS, time_budget_s=budget, updates_per_episode=5)
    out = tmp_path / "run"
    args = [*cfg_flags(cfg), "--out", str(out), "--actors", "1", "--no-evaluator", "--metrics-port", "0"]
    args += ["--grpc-port", "0", "--env-factory", FAKE_ENV, "--no-progress"]
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "services.train", *args],
        env=base_env(SILO_GRPC_TOKEN="budget-test-token"),
        capture_output=True,
        text=True,
        timeout=400,
    )
    took = time.monotonic() - t0
    assert r.returncode == 0, r.stderr[-3000:]
    final = json.loads((out / "final_eval.json").read_text())
    assert final["stopped_by"] == "time_budget" and final["num_demos"] == 3
    run = json.loads((out / "run.json").read_text())
    assert 0 < run["learner_env_steps"] < UNBOUNDED_STEPS
    # the result is written by the deadline; the driver's own shutdown (Ray) comes after it
    written = (out / "final_eval.json").stat().st_mtime
    assert written - (time.time() - took) <= budget, (
        f"final_eval.json {written - (time.time() - took):.1f} s after start"
    )
    assert "time budget: stopping" in (out / "learner.log").read_text()
    # a restarted driver (`--auto-resume`) finds it finished; a resume with a new budget goes on
    assert finished_run(out, cfg.steps, budget) is not None
    assert finished_run(out, cfg.steps, budget + 60.0) is None
    assert finished_run(out, cfg.steps, 0.0) is None
