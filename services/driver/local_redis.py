"""The run's private redis-server in `<out>/redis` (no `--redis-url`).

AOF with `appendfsync always`, a pid file (so a server left by a killed driver is stopped
before a new one starts on the same data), bound to loopback unless the run spans nodes, and in
a session of its own: a terminal's Ctrl-C (sent to the whole process group) must not stop it
before the processes that write to it.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import time
from pathlib import Path

from silo.distributed.redis_server import RedisProcess, start_local_redis

log = logging.getLogger(__name__)


def stop_stale_redis(data_dir: Path) -> None:
    """SIGTERM a redis-server left running on `data_dir` by a driver that was killed."""
    pidfile = data_dir / "redis.pid"
    try:
        pid = int(pidfile.read_text().strip())
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (OSError, ValueError):
        return
    if b"redis-server" not in cmdline:
        return
    log.warning("stopping a stale redis-server (pid %d) on %s", pid, data_dir)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    for _ in range(200):
        if not Path(f"/proc/{pid}").exists():
            return
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def start_run_redis(out: Path, password: str, host: str, bind: str) -> tuple[RedisProcess, str]:
    """Start the redis-server of run folder `out` (data in `<out>/redis`, listening on `bind`);
    returns it and the URL the run's processes use (at `host`, without the password)."""
    data = out / "redis"
    data.mkdir(parents=True, exist_ok=True)
    stop_stale_redis(data)
    proc = start_local_redis(
        dir=data,
        password=password,
        appendfsync="always",
        extra_config={"pidfile": str(data / "redis.pid"), "bind": bind},
        new_session=True,  # a Ctrl-C to the terminal's process group must not stop it first
    )
    return proc, f"redis://{host}:{proc.port}/0"
