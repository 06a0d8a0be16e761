"""Unit tests of the driver's parts on small fakes: the port plan, the shutdown order and its
independence of failures, the supervisor's learner restarts; the Redis watch on a real
redis-server. (The whole driver runs for real in tests/test_distributed.py and tests/test_chaos.py.)"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from services.driver.fleet import Fleet
from services.driver.options import DistributedOptions
from services.driver.ports import actor_metrics_port, plan_ports
from services.driver.redis_watch import RedisWatch
from services.driver.shutdown import Started, run_steps, shutdown, shutdown_steps
from services.driver.supervisor import Supervisor
from silo.distributed.redis_server import RedisProcess


def test_port_plan() -> None:
    ports = plan_ports(DistributedOptions(metrics_port=9100, grpc_port=50051))
    assert ports == {
        "grpc": 50051,
        "learner_metrics": 9100,
        "replay_metrics": 9101,
        "evaluator_metrics": 9102,
        "actor_metrics_base": 9110,
    }
    assert [actor_metrics_port(ports, i) for i in range(3)] == [9110, 9111, 9112]
    free = plan_ports(DistributedOptions(metrics_port=0, grpc_port=0))
    assert free["grpc"] > 0 and free["learner_metrics"] > 0  # fixed here: restarts reuse them
    assert (free["replay_metrics"], free["evaluator_metrics"], actor_metrics_port(free, 3)) == (0, 0, 0)
    off = plan_ports(DistributedOptions(metrics_port=-1))
    assert all(off[k] == -1 for k in ("learner_metrics", "replay_metrics", "evaluator_metrics"))
    assert actor_metrics_port(off, 2) == -1


def _started(calls: list[str]) -> Started:
    def rec(name: str, fail: BaseException | None = None) -> Any:
        def fn(*_a: Any, **_k: Any) -> None:
            calls.append(name)
            if fail is not None:
                raise fail

        return fn

    ctl = SimpleNamespace(request_stop=rec("stop key"), r=SimpleNamespace(close=rec("redis client")))
    run = Started(
        redis_proc=SimpleNamespace(stop=rec("redis")),  # type: ignore[arg-type]
        ctl=ctl,  # type: ignore[arg-type]
        learner=SimpleNamespace(stop=rec("learner", RuntimeError("learner stuck"))),  # type: ignore[arg-type]
        fleet=Fleet(actors=["a0"]),
    )
    run.fleet.stop = rec("actors", KeyboardInterrupt())  # type: ignore[method-assign]
    return run


def test_shutdown_order_is_data_and_every_step_runs() -> None:
    calls: list[str] = []
    run = _started(calls)
    names = [name for name, _ in shutdown_steps(run, "test")]
    assert names == ["stop key", "actors", "learner", "redis client", "redis"]
    with pytest.raises(KeyboardInterrupt):  # the actors' step was interrupted: raised at the end
        shutdown(run, "test")
    assert calls == names  # a failing and an interrupted step did not skip the later ones
    assert run.stopping.is_set()
    nothing: list[tuple[str, Any]] = shutdown_steps(Started(), "test")
    assert nothing == []
    run_steps([])


class FakeLearner:
    """A learner process that exits with the codes given, one per poll (None: running)."""

    def __init__(self, codes: list[int | None]) -> None:
        self.codes, self.starts = codes, 0
        self.log_path, self.target, self.pid = Path("/nonexistent/learner.log"), "127.0.0.1:1", 1

    def poll(self) -> int | None:
        return self.codes.pop(0) if self.codes else None

    def start(self) -> None:
        self.starts += 1

    def wait_ready(self, timeout_s: float) -> None:
        pass

    def running(self) -> bool:
        return True


def _supervisor(learner: FakeLearner, restarts: int) -> Supervisor:
    ctl = SimpleNamespace(progress=lambda: {"env_steps": 0}, endpoints=dict, stop_requested=lambda: None)
    opts = DistributedOptions(learner_restarts=restarts, progress=False)
    return Supervisor(learner, Fleet(), ctl, opts, Path("/nonexistent"), 100, "127.0.0.1:9101")  # type: ignore[arg-type]


def test_supervisor_restarts_a_crashed_learner_up_to_the_limit() -> None:
    learner = FakeLearner([None, 1, None, 137, 0])
    sup = _supervisor(learner, restarts=2)
    ticks = [sup.tick() for _ in range(5)]
    assert ticks == [False, False, False, False, True] and (sup.restarts, learner.starts) == (2, 2)
    again = FakeLearner([1, 1, 1])
    sup = _supervisor(again, restarts=2)
    with pytest.raises(RuntimeError, match="exited with 1"):
        for _ in range(3):
            sup.tick()
    assert sup.restarts == 2


def test_supervisor_does_not_restart_a_configuration_error() -> None:
    learner = FakeLearner([2])
    sup = _supervisor(learner, restarts=3)
    with pytest.raises(RuntimeError, match="exited with 2"):
        sup.tick()
    assert learner.starts == 0


def test_redis_watch_restarts_a_killed_server_on_its_port_with_its_data(redis_proc: RedisProcess) -> None:
    """kill -9 of the server: the watch starts it again on the same port and folder (the AOF
    replayed: the key written before is there), counts it, and after `stop` restarts nothing."""
    client = redis_proc.client(socket_timeout=5)
    client.set("before", b"kept")
    counted: list[float] = []
    watch = RedisWatch(redis_proc, counted.append, every_s=0.05).start()
    try:
        first = redis_proc.proc.pid if redis_proc.proc is not None else -1
        redis_proc.proc.kill()  # type: ignore[union-attr]
        deadline = time.monotonic() + 30
        while not counted and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(counted) == 1 and watch.restarts == 1 and 0 < watch.worst_down_s < 30
        assert redis_proc.alive() and redis_proc.proc is not None and redis_proc.proc.pid != first
        assert client.get("before") == b"kept"  # same port and password: the old client reconnects
    finally:
        watch.stop()
    redis_proc.kill()
    time.sleep(0.5)
    assert not redis_proc.alive() and watch.restarts == 1  # a stopped watch restarts nothing
    client.close()
