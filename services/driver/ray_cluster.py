"""The run's Ray: a local instance or a cluster joined, and what the driver reads from it."""

from __future__ import annotations

import math
import os
import signal
import threading

from services.driver.options import DistributedOptions
from services.driver.project import ROOT


def start_ray(opts: DistributedOptions) -> bool:
    """Start (or join) Ray, keeping the caller's SIGTERM handler; True when this call started a
    local Ray (which the shutdown then stops), False when it joined one or Ray was up already.

    `ray.init` replaces the driver's SIGTERM handler (Python's and, through its C++ core, the
    process's): a `docker stop` / `ray job stop` / `kill` would then end the driver on the spot and
    leave the redis-server, learner and actors it started behind. The handler that was set
    before (`sigterm_as_interrupt`'s, under the CLI) is put back once Ray is up.
    """
    import ray

    if ray.is_initialized():
        return False
    saved = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
    try:
        if opts.ray_address:
            ray.init(address=opts.ray_address, log_to_driver=False)
            return False
        # local Ray: workers must import `silo` and `services` from this checkout
        path = os.environ.get("PYTHONPATH", "")
        if str(ROOT) not in path.split(os.pathsep):
            os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), path) if p)
        ray.init(
            address="local",  # a new local instance, never a cluster some earlier `ray start` left behind
            num_cpus=max(os.cpu_count() or 1, opts.actors + int(opts.evaluator)),
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
            _node_ip_address="127.0.0.1",  # the embedded default stays on loopback
        )
        return True
    finally:
        if saved is not None:  # None: off the main thread, or a handler not set from Python
            signal.signal(signal.SIGTERM, saved)


def advertise_host(opts: DistributedOptions) -> str:
    """The address other processes reach this node's servers at: `--host`, else 127.0.0.1 on a
    one-node cluster, else this node's IP."""
    if opts.host:
        return opts.host
    import ray

    alive = [n for n in ray.nodes() if n.get("Alive")]
    if len(alive) <= 1:
        return "127.0.0.1"
    return str(ray.util.get_node_ip_address())


def actor_cpus(opts: DistributedOptions) -> float:
    """Ray CPUs per actor and evaluator: `--actor-cpus`, else 1, or less so that all fit the cluster."""
    if opts.actor_cpus is not None:
        return opts.actor_cpus
    import ray

    total = float(ray.cluster_resources().get("CPU", 1.0))
    wanted = opts.actors + int(opts.evaluator)
    # rounded down: 3 actors on 2 CPUs get 0.666 each (0.667 would ask for 2.001 and leave one pending)
    return math.floor(min(1.0, total / max(wanted, 1)) * 1000) / 1000
