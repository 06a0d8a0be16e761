"""The run's Ray: a local instance or a cluster joined, and what the driver reads from it.

A local Ray (the embedded default) stays on loopback and keeps its files private:

- Loopback: Ray's servers (GCS, raylet and object manager, every worker's core-worker gRPC
  server, the dashboard head and agent, the runtime-env agent, the metrics exporters) bind the
  node's IP, and ray.init turns `_node_ip_address="127.0.0.1"` into the host's outward IP
  (`resolve_ip_for_localhost`), which leaves most of them on every interface. Ray takes
  127.0.0.1 as the node IP only when it is told it is not a cluster node
  (`RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`, its setting for one-machine Ray on macOS / Windows):
  then every one of them binds 127.0.0.1. `start_ray` sets it while the local Ray starts; the
  processes Ray starts inherit it.
- Files: Ray makes its temp dir and session folders 0777 (sockets, logs, spilled objects). The
  local Ray's temp dir is `ray_temp_dir()`, `<tmp>/silo-<uid>/ray`, inside a 0700 folder of the
  user, so no one else can reach what is below it. The path stays short: Unix socket paths
  (`<temp>/session_<date>_<pid>/sockets/plasma_store`) are limited to 107 bytes.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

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
        with loopback_node():
            ray.init(
                address="local",  # a new local instance, never a cluster some earlier `ray start` left behind
                num_cpus=max(os.cpu_count() or 1, opts.actors + int(opts.evaluator)),
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                _node_ip_address="127.0.0.1",
                _temp_dir=str(ray_temp_dir()),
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


NOT_A_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray's switch that makes a node take 127.0.0.1 as its IP ("0": a one-machine Ray)."""

MAX_TEMP_DIR_CHARS = 40
"""Longest `ray_temp_dir()`: Ray's socket paths add ~62 characters to it, the limit is 107."""


@contextlib.contextmanager
def loopback_node() -> Iterator[None]:
    """While a local Ray starts: Ray's node IP is 127.0.0.1, so every server it starts binds
    loopback (see the module docstring). Sets `RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0` in the
    environment (the processes Ray starts read it there) and in Ray's constants (read when `ray`
    was imported); both are put back afterwards, so a cluster joined later in this process is
    joined with its node IP."""
    from ray._private import ray_constants

    saved_env = os.environ.get(NOT_A_CLUSTER_ENV)
    saved_const = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)  # None: not this Ray's constant
    os.environ[NOT_A_CLUSTER_ENV] = "0"
    if saved_const is not None:
        ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if saved_const is not None:
            ray_constants.ENABLE_RAY_CLUSTER = saved_const
        if saved_env is None:
            os.environ.pop(NOT_A_CLUSTER_ENV, None)
        else:
            os.environ[NOT_A_CLUSTER_ENV] = saved_env


def ray_temp_dir(base: str | os.PathLike[str] | None = None) -> Path:
    """The local Ray's temp dir, `<base>/silo-<uid>/ray` (`base`: the system's temp folder, or
    /tmp when that path is too long for Ray's socket paths); `silo-<uid>` is created 0700, or
    tightened to 0700 when it is the user's already. Raises RuntimeError when `silo-<uid>` is a
    symlink, not a folder, or another user's."""
    root = Path(base) if base is not None else Path(tempfile.gettempdir())
    private = root / f"silo-{os.getuid()}"
    if base is None and len(str(private / "ray")) > MAX_TEMP_DIR_CHARS:
        private = Path("/tmp") / private.name
    with contextlib.suppress(FileExistsError):
        private.mkdir(mode=0o700)
    st = os.lstat(private)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise RuntimeError(f"Ray's temp folder {private} is a symlink or not a folder; remove it")
    if st.st_uid != os.getuid():
        raise RuntimeError(f"Ray's temp folder {private} belongs to uid {st.st_uid}, not to this user; remove it")
    if stat.S_IMODE(st.st_mode) != 0o700:
        os.chmod(private, 0o700)
    return private / "ray"
