"""The chaos test's short forms (`tests/chaos.py`; `make chaos` runs the long one): real
redis-server, Ray, learner, meta worker and evaluator processes on the fake env, killed with
SIGKILL while the run trains; the run must finish by itself, and Redis must hold every
acknowledged episode exactly once.

The two single-fault runs are the regression tests of a killed embedded redis-server (the run
used to stall forever) and of a learner restarted from an old checkpoint (its env-step counter
used to go back to the checkpoint's).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from chaos import KINDS, driver_log_tail, run_chaos

from silo.distributed.redis_server import redis_server_binary

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(redis_server_binary() is None, reason="redis-server is not installed"),
]


def _passes(tmp_path: Path, kinds: tuple[str, ...], **kw: object) -> None:
    report = run_chaos(tmp_path, seed=7, rounds=1, kinds=kinds, **kw)  # type: ignore[arg-type]
    print(report.text())
    problems = report.problems(kinds, 1)
    assert not problems, "\n".join(problems) + "\n" + report.text() + "\n" + driver_log_tail(tmp_path)


@pytest.mark.timeout(900)
def test_chaos_each_fault_once(tmp_path: Path) -> None:
    """redis-server, an actor, the learner, the evaluator and the meta worker, each killed once."""
    _passes(tmp_path, KINDS, steps=4000, timeout_s=780)


@pytest.mark.timeout(600)
def test_a_killed_redis_server_is_restarted_and_the_run_finishes(tmp_path: Path) -> None:
    """kill -9 of the embedded redis-server: restarted on its port and data (counted), writers and
    learner reconnect, the run exits 0 with nothing acknowledged lost, no server outlives it."""
    _passes(tmp_path, ("redis",), steps=1500, timeout_s=480)


@pytest.mark.timeout(600)
def test_a_learner_restart_never_moves_the_env_step_counter_back(tmp_path: Path) -> None:
    """kill -9 of the learner long after its only checkpoint (the wall-clock cadence off): the
    restarted learner's env-step counter never goes below what it had reported."""
    _passes(tmp_path, ("learner",), steps=1500, cfg_changes={"checkpoint_every_s": 0.0}, timeout_s=480)
