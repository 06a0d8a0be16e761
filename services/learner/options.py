"""How the learner process connects (`LearnerOptions`) and the flags that carry it.

The learner's config is its run folder's (`silo.flags.run_folder_config`); its command line
says only where Redis, the weight server and the metrics endpoint are. `learner_argv` turns
`LearnerOptions` into those flags and `options_from_args` reads them back, so the driver never
builds the learner's command line by hand. Secrets (the Redis password, the gRPC token) travel
in the environment, never on a command line.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass

from silo.distributed.replay_redis import DEFAULT_URL


@dataclass
class LearnerOptions:
    """How the learner process connects (everything else is the run's `TrainConfig`)."""

    redis_url: str = DEFAULT_URL
    redis_password: str | None = None
    """None: $SILO_REDIS_PASSWORD (or none)."""
    key_prefix: str = "silo"
    grpc_host: str = "127.0.0.1"
    grpc_port: int = 50051
    """0: a free port (printed in the log)."""
    token: str | None = None
    """gRPC bearer token; None: $SILO_GRPC_TOKEN; "": no authentication."""
    metrics_host: str = "127.0.0.1"
    metrics_port: int = 9100
    """Prometheus port; 0: a free one; -1: no endpoint."""
    advertise_host: str | None = None
    """Address registered for the metrics endpoint; None: `metrics_host`, or this node's IP for 0.0.0.0."""
    env_factory: str | None = None
    """"module:callable" building the env instead of `make_task(cfg.task)` (tests)."""
    publish_every: int | None = None
    """Gradient steps between weight publishes; None: max(1, updates_per_episode)."""
    error_buffer: float | None = None
    """Rate limiter error buffer in gradient steps; None: max(1, updates_per_episode)."""
    update_chunk: int = 10
    """Gradient steps between two checks of Redis / publishing / metrics."""
    report_every_s: float = 1.0
    """Seconds between metric exports, TensorBoard points and evaluation polls."""
    tensorboard: bool = True


FLAGS = (
    ("redis_url", "--redis-url"),
    ("key_prefix", "--key-prefix"),
    ("grpc_host", "--grpc-host"),
    ("grpc_port", "--grpc-port"),
    ("metrics_host", "--metrics-host"),
    ("metrics_port", "--metrics-port"),
    ("advertise_host", "--advertise-host"),
    ("env_factory", "--env-factory"),
    ("publish_every", "--publish-every"),
)
"""`LearnerOptions` fields with a flag of their own (plus `tensorboard`: `--no-tensorboard`)."""


def add_learner_flags(p: argparse.ArgumentParser) -> None:
    """The connection flags of `python -m services.learner` (`FLAGS`)."""
    p.add_argument("--redis-url", default=os.environ.get("SILO_REDIS_URL", DEFAULT_URL))
    p.add_argument("--key-prefix", default="silo")
    p.add_argument("--grpc-host", default="127.0.0.1", help="interface of the weight server (0.0.0.0: all)")
    p.add_argument("--grpc-port", type=int, default=50051)
    p.add_argument("--metrics-host", default="127.0.0.1")
    p.add_argument("--metrics-port", type=int, default=9100, help="0: a free port, -1: none")
    p.add_argument("--advertise-host", default=None, help="address others reach this process at")
    p.add_argument("--env-factory", default=None, help=argparse.SUPPRESS)
    p.add_argument("--publish-every", type=int, default=None, help="gradient steps between weight publishes")
    p.add_argument("--no-tensorboard", action="store_true")


def options_from_args(args: argparse.Namespace) -> LearnerOptions:
    """`LearnerOptions` from `add_learner_flags` flags (the others keep their defaults)."""
    return LearnerOptions(
        **{name: getattr(args, name.replace("-", "_")) for name, _ in FLAGS}, tensorboard=not args.no_tensorboard
    )


def learner_argv(opts: LearnerOptions) -> list[str]:
    """The flags that make `options_from_args` give `opts` back (its flag fields; None ones left out)."""
    argv: list[str] = []
    for name, flag in FLAGS:
        value = getattr(opts, name)
        if value is not None:
            argv += [flag, str(value)]
    if not opts.tensorboard:
        argv.append("--no-tensorboard")
    return argv
