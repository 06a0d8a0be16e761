"""What a run started, and its shutdown: an ordered list of independent steps.

Order (`shutdown_steps`): the stop key (actors return after their episode), the actors, the
learner (which checkpoints), the replay stats exporter, Ray (if this run started it), the
watch that restarts the local redis-server, the driver's Redis client, then that server (if this
run started it, whichever incarnation runs now: SIGTERM, so the AOF is flushed). Each step has a
bounded wait (actors 10 + 15 s, learner 60 s, Redis 30 s, then SIGKILL), and once the shutdown
starts no Redis command is retried (`Started.stopping`).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from services.driver.fleet import Fleet
from services.driver.learner_process import LearnerProcess
from services.driver.redis_watch import RedisWatch
from silo.distributed.control import ControlPlane
from silo.distributed.redis_server import RedisProcess

log = logging.getLogger(__name__)

Step = tuple[str, Callable[[], None]]


@dataclass
class Started:
    """Everything one `run_distributed` call started, filled in as it starts them."""

    redis_proc: RedisProcess | None = None
    redis_watch: RedisWatch | None = None
    ctl: ControlPlane | None = None
    learner: LearnerProcess | None = None
    fleet: Fleet = field(default_factory=Fleet)
    started_ray: bool = False
    replay_metrics_port: int = -1
    stopping: threading.Event = field(default_factory=threading.Event)
    """Set when the shutdown starts: the driver's Redis client stops retrying failed commands."""


def _stop_ray(run: Started) -> None:
    import ray

    ray.shutdown()
    run.started_ray = False


def shutdown_steps(run: Started, reason: str) -> list[Step]:
    """The steps that stop what `run` started, in order (see the module docstring)."""
    steps: list[Step] = []
    ctl, learner, redis_proc, redis_watch = run.ctl, run.learner, run.redis_proc, run.redis_watch
    if ctl is not None:
        steps.append(("stop key", lambda: ctl.request_stop(reason)))
    if run.fleet.handles():
        steps.append(("actors", run.fleet.stop))
    if learner is not None:
        steps.append(("learner", learner.stop))
    if run.replay_metrics_port >= 0:
        from silo.metrics import stop_metrics

        port = run.replay_metrics_port
        steps.append(("replay metrics", lambda: stop_metrics(port)))
    if run.started_ray:
        steps.append(("ray", lambda: _stop_ray(run)))
    if redis_watch is not None:
        steps.append(("redis watch", redis_watch.stop))
    if ctl is not None:
        steps.append(("redis client", lambda: ctl.r.close()))
    if redis_proc is not None:
        steps.append(("redis", lambda: redis_proc.stop(timeout_s=30.0)))
    return steps


def run_steps(steps: list[Step]) -> None:
    """Run every step, each independent of the others' failures.

    A Ctrl-C / SIGTERM during the shutdown cuts only the step it interrupts short (the others
    still run, so Redis and Ray are not left behind); KeyboardInterrupt is raised at the end.
    """
    interrupted = False
    for name, fn in steps:
        t = time.monotonic()
        try:
            fn()
        except KeyboardInterrupt:
            interrupted = True
            log.warning("shutdown step %r interrupted; going on with the next one", name)
        except Exception:
            log.warning("shutdown step %r failed", name, exc_info=True)
        log.info("shutdown step %r took %.1f s", name, time.monotonic() - t)
    if interrupted:
        raise KeyboardInterrupt


def shutdown(run: Started, reason: str) -> None:
    """Stop everything `run` started (`shutdown_steps`, `run_steps`)."""
    run.stopping.set()  # one attempt per Redis command from here on: Redis may be gone already
    run_steps(shutdown_steps(run, reason))
