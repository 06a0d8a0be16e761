"""The run's local redis-server kept alive: restarted on its port and data folder when it dies.

A thread polls the server process every `every_s` seconds (which also reaps a dead one, so no
zombie is left). When it has died (kill -9, the OOM killer, a crash) the thread starts it again
with the same config file: the same port, password and `<out>/redis` folder, so Redis replays
its AOF (`appendfsync always`: every acknowledged episode is in it) before it answers. The run's
writers and the learner ride through the gap on their clients' retries (`connect`) and their own
retry loops, and reconnect by themselves. Each restart is logged and counted, here
(`restarts`, `worst_down_s`) and in the control plane (`p:ctl:restarts` "redis", exported as
`silo_restarts_total{process="redis"}`).

The shutdown stops the watch (`stop`) before it stops the server, so a server restarted late is
the one stopped, and none is started after the shutdown has begun.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from silo.distributed.redis_server import RedisProcess, RedisStartError

log = logging.getLogger(__name__)


class RedisWatch:
    """Restarts `proc` whenever it has died, until `stop` (see the module docstring).

    `on_restart(down_s)` runs after each restart (e.g. to count it in the control plane); its
    errors are logged, never raised.
    """

    def __init__(
        self, proc: RedisProcess, on_restart: Callable[[float], object] | None = None, every_s: float = 0.2
    ) -> None:
        self.proc, self.on_restart, self.every_s = proc, on_restart, every_s
        self.restarts = 0
        self.worst_down_s = 0.0
        """Longest time (s) from noticing a dead server to its answering PING again."""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> RedisWatch:
        self._thread = threading.Thread(target=self._run, name="silo-redis-watch", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 30.0) -> None:
        """End the watch; a restart under way finishes first (bounded by its start timeout)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def check(self) -> bool:
        """Restart the server if it has died; True when it did."""
        with self._lock:
            if self._stop.is_set() or self.proc.alive():
                return False
            assert self.proc.proc is not None
            code = self.proc.proc.returncode
            t = time.monotonic()
            log.warning(
                "redis-server on port %d died (exit %s); restarting it on %s", self.proc.port, code, self.proc.dir
            )
            backoff = 0.2
            while not self._stop.is_set():
                try:
                    self.proc.start(timeout_s=120.0)  # the AOF replay of a large replay takes a while
                    break
                except RedisStartError as exc:
                    log.warning("restarting redis-server failed (%s); retrying in %.1f s", exc, backoff)
                    self._stop.wait(backoff)
                    backoff = min(5.0, backoff * 2)
            if not self.proc.alive():
                return False
            down_s = time.monotonic() - t
            self.restarts += 1
            self.worst_down_s = max(self.worst_down_s, down_s)
            log.warning(
                "redis-server restarted on port %d (pid %d) in %.2f s; restart %d",
                self.proc.port,
                self.proc.proc.pid if self.proc.proc is not None else -1,
                down_s,
                self.restarts,
            )
        if self.on_restart is not None:
            try:
                self.on_restart(down_s)
            except Exception as exc:
                log.warning("recording the redis-server restart failed: %s", exc)
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            try:
                self.check()
            except Exception:  # the watch must outlive any one failure
                log.exception("redis watch check failed")
