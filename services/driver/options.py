"""How a distributed run is deployed (`DistributedOptions`) and its command-line flags.

The learning itself is the run's `TrainConfig` (`silo.flags`); these say where the processes run
and how they reach each other. `silo train --distributed` offers the cluster flags
(`add_cluster_flags`); `python -m services.train` offers those and the deployment ones
(`add_deployment_flags`).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any


@dataclass
class DistributedOptions:
    """How the distributed run is deployed (the learning itself is the `TrainConfig`)."""

    actors: int = 2
    metrics_port: int = 9100
    """Learner's Prometheus port P; replay stats P+1, evaluator P+2, actor i P+10+i; 0: free ports."""
    grpc_port: int = 50051
    """The learner's weight service port; 0: a free port (fixed for the run, so restarts reuse it)."""
    redis_url: str | None = None
    """None: start a local redis-server in <out>/redis."""
    ray_address: str | None = None
    """None: start a local Ray; else `ray.init(address=...)` (e.g. "auto" inside `ray job submit`)."""
    key_prefix: str = "silo"
    evaluator: bool = True
    env_factory: str | None = None
    """"module:callable" env for every process instead of `make_task(cfg.task)` (tests)."""
    actor_cpus: float | None = None
    """Ray CPUs per actor / evaluator; None: 1, or less so that all of them fit the cluster."""
    max_lead: int = 0
    """Actors pause while this many stored episodes are not consumed yet; 0: max(8, 4 * actors); -1: off."""
    weights_every: int = 10
    """Actors fetch weights at least every this many episodes (besides the watch stream)."""
    learner_restarts: int = 3
    """How often a learner that died is started again (it resumes from its checkpoint)."""
    host: str | None = None
    """Address the actors use for the learner and the local Redis; None: 127.0.0.1 on one node,
    else this node's IP (the servers then bind every interface)."""
    metrics_host: str = "127.0.0.1"
    """Interface the Prometheus endpoints bind (0.0.0.0 for a Prometheus on another host)."""
    progress: bool = True
    startup_timeout_s: float = 300.0
    """Seconds the learner may take to come up (torch import, env build, replay rebuild)."""
    prometheus_sd: str | None = None
    """Also write the Prometheus file_sd targets to this file (e.g. a volume Prometheus reads)."""

    @property
    def lead_limit(self) -> int:
        """The actors' back-pressure in episodes (`max_lead` with 0 resolved; 0: off)."""
        return max(0, self.max_lead if self.max_lead != 0 else max(8, 4 * self.actors))


def add_cluster_flags(p: argparse.ArgumentParser) -> None:
    """How many actors, the learner's ports and which Redis / Ray (every distributed entry point)."""
    p.add_argument("--actors", type=int, default=2, help="rollout actors (default: 2)")
    p.add_argument("--metrics-port", type=int, default=9100, help="learner's Prometheus port P; see docs (0: free)")
    p.add_argument("--grpc-port", type=int, default=50051, help="learner's weight service port (0: free)")
    p.add_argument("--redis-url", default=None, help="replay Redis (default: a local redis-server in <out>/redis)")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join, e.g. auto (default: a local Ray)")


def add_deployment_flags(p: argparse.ArgumentParser) -> None:
    """The rest of `DistributedOptions` (`python -m services.train`)."""
    p.add_argument("--key-prefix", default="silo", help="Redis key prefix of the run's replay")
    p.add_argument("--no-evaluator", action="store_true", help="no periodic evaluation actor")
    p.add_argument("--actor-cpus", type=float, default=None, help="Ray CPUs per actor (default: fit the cluster)")
    p.add_argument("--max-lead", type=int, default=0, help="actor back-pressure in episodes (0: auto, -1: off)")
    p.add_argument("--weights-every", type=int, default=10, help="actors poll weights every N episodes")
    p.add_argument("--learner-restarts", type=int, default=3)
    p.add_argument("--host", default=None, help="address actors use for the learner / local Redis")
    p.add_argument("--metrics-host", default="127.0.0.1", help="interface of the Prometheus endpoints")
    p.add_argument("--prometheus-sd", default=None, help="also write the Prometheus file_sd targets here")
    p.add_argument("--env-factory", default=None, help=argparse.SUPPRESS)


def options_from_args(args: argparse.Namespace) -> DistributedOptions:
    """`DistributedOptions` from the cluster flags and, where given, the deployment flags
    (missing ones keep their defaults)."""
    d = DistributedOptions()

    def get(name: str, default: Any) -> Any:
        return getattr(args, name, default)

    return DistributedOptions(
        actors=int(args.actors),
        metrics_port=int(args.metrics_port),
        grpc_port=int(args.grpc_port),
        redis_url=args.redis_url,
        ray_address=args.ray_address,
        key_prefix=str(get("key_prefix", d.key_prefix)),
        evaluator=not get("no_evaluator", False),
        env_factory=get("env_factory", d.env_factory),
        actor_cpus=get("actor_cpus", d.actor_cpus),
        max_lead=int(get("max_lead", d.max_lead)),
        weights_every=int(get("weights_every", d.weights_every)),
        learner_restarts=int(get("learner_restarts", d.learner_restarts)),
        host=get("host", d.host),
        metrics_host=str(get("metrics_host", d.metrics_host)),
        progress=not get("no_progress", False),
        prometheus_sd=get("prometheus_sd", d.prometheus_sd),
    )
