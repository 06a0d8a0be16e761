"""The run's Ray actors: `--actors` rollout workers and the evaluator, and their `run()` calls.

Ray restarts a crashed actor process itself (`max_restarts=-1`); the supervisor resubmits a
`run()` that returned with an application error (`Fleet.resubmit`). Every actor gets the run's
config as a dict, its addresses and ports; secrets from the environment are read by the actors
from theirs (set them on every node), and only secrets this driver generated travel as
constructor arguments (Ray keeps those in its GCS).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any

from services.driver.options import DistributedOptions
from services.driver.ports import actor_metrics_port
from silo.config import TrainConfig

Call = tuple[str, int]
"""A `run()` call's owner: ("actor", index) or ("evaluator", 0)."""


@dataclass
class Fleet:
    """The actor handles and their running `run()` calls (object ref -> `Call`)."""

    actors: list[Any] = field(default_factory=list)
    evaluator: Any = None
    pending: dict[Any, Call] = field(default_factory=dict)

    def handles(self) -> list[Any]:
        return [*self.actors, *([self.evaluator] if self.evaluator is not None else [])]

    def submit(self, call: Call) -> None:
        """Start `run()` on the actor of `call`."""
        kind, i = call
        handle = self.actors[i] if kind == "actor" else self.evaluator
        self.pending[handle.run.remote()] = call

    def stop(self) -> None:
        """Ask every actor to stop, let each `run()` finish its episode and return (15 s), then kill
        them (no restart). Bounded: 10 s for the stop calls, 15 s for the returns."""
        import ray

        handles = self.handles()
        with contextlib.suppress(Exception):
            ray.get([h.stop.remote() for h in handles], timeout=10)
        if self.pending:
            with contextlib.suppress(Exception):
                ray.wait(list(self.pending), num_returns=len(self.pending), timeout=15)
        for h in handles:
            with contextlib.suppress(Exception):
                ray.kill(h, no_restart=True)
        self.actors, self.evaluator = [], None


def place_actors(
    fleet: Fleet,
    cfg: TrainConfig,
    opts: DistributedOptions,
    ports: dict[str, int],
    target: str,
    redis_url: str,
    token: str | None,
    redis_password: str | None,
) -> None:
    """Create the rollout workers and the evaluator (unless `opts.evaluator` is off) in `fleet` and
    start their `run()`: their first episode waits for the learner's weights at `target`.

    `token` / `redis_password`: the secrets to hand over (None: the actors read their environment).
    """
    from services.actor import remote_worker_class
    from services.driver.ray_cluster import actor_cpus
    from services.evaluator import remote_evaluator_class

    cpus = actor_cpus(opts)
    cfg_dict = cfg.to_dict()
    common: dict[str, Any] = {
        "key_prefix": opts.key_prefix,
        "redis_password": redis_password,
        "env_factory": opts.env_factory,
        "metrics_host": opts.metrics_host,
        "advertise_host": None,  # each process advertises its own node's address
    }
    worker_cls = remote_worker_class(num_cpus=cpus)
    for i in range(opts.actors):
        fleet.actors.append(
            worker_cls.remote(
                cfg_dict,
                i,
                target,
                redis_url,
                token,
                actor_metrics_port(ports, i),
                weights_every=opts.weights_every,
                max_lead=opts.lead_limit,
                **common,
            )
        )
    for i in range(len(fleet.actors)):
        fleet.submit(("actor", i))
    if opts.evaluator:
        ev_cls = remote_evaluator_class(num_cpus=cpus)
        fleet.evaluator = ev_cls.remote(cfg_dict, target, redis_url, token, ports["evaluator_metrics"], **common)
        fleet.submit(("evaluator", 0))
