"""Start and stop a local `redis-server` for the embedded default replay and for tests.

`start_local_redis` writes a private config file (mode 0600, so the password is not on the
command line or in `ps`) into `dir`, launches `redis-server <config>` as a child process bound
to 127.0.0.1 only, and waits until it answers PING. The returned `RedisProcess` can be stopped
cleanly (SIGTERM: Redis flushes and fsyncs the AOF before it exits), killed (SIGKILL: a crash;
what survives depends on `appendfsync`, see docs/replay.md), and restarted on the same port
and data dir, which replays the AOF.

The data dir is private to the user (0700, every file in it 0600, the server runs with umask
0077), since the AOF holds every stored episode in the clear.

Requires Redis >= 7 (multi-part AOF in `dir/appendonlydir`, `#!lua` script flags).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Literal

import redis

from silo.private_files import FILE_MODE, PRIVATE_UMASK, make_private_dir, make_private_tree

AppendFsync = Literal["always", "everysec", "no"]


class RedisStartError(RuntimeError):
    """redis-server did not come up; the message includes the tail of its log."""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def redis_server_binary() -> str | None:
    """Path of the `redis-server` binary (`$REDIS_SERVER`, else `$PATH`), or None."""
    return os.environ.get("REDIS_SERVER") or shutil.which("redis-server")


def _make_data_private(data: Path) -> None:
    """The data dir 0700, and the server's files in it (AOF folder, log, config, RDB) private."""
    make_private_dir(data)
    for name in ("appendonlydir", "redis.log", "dump.rdb", *(p.name for p in data.glob("redis-*.conf"))):
        path = data / name
        if path.is_dir() and not path.is_symlink():
            make_private_tree(path)
        elif path.is_file() and not path.is_symlink():
            os.chmod(path, FILE_MODE)


class RedisProcess:
    """A `redis-server` child process on 127.0.0.1:`port` with its data in `dir`.

    `url` carries no password (pass `password` to clients, or set SILO_REDIS_PASSWORD).
    """

    def __init__(
        self, binary: str, port: int, dir: Path, password: str | None, conf: Path, new_session: bool = False
    ) -> None:
        self.binary, self.port, self.dir, self.password, self.conf = binary, port, dir, password, conf
        self.new_session = new_session
        """Run the server in a session (and process group) of its own: see `start_local_redis`."""
        self.proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    @property
    def log_path(self) -> Path:
        return self.dir / "redis.log"

    def client(self, **kwargs: object) -> redis.Redis:
        """A new redis-py client to this server (authenticated when a password is set)."""
        return redis.Redis(host="127.0.0.1", port=self.port, password=self.password, **kwargs)  # type: ignore[arg-type]

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def _log_tail(self, n: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return "(no log)"

    def start(self, timeout_s: float = 10.0) -> None:
        """Launch the server and block until PING succeeds (or raise `RedisStartError`)."""
        if self.alive():
            raise RuntimeError(f"redis-server on port {self.port} is already running")
        _make_data_private(self.dir)  # files of an earlier server (or an older silo) included
        self.proc = subprocess.Popen(
            [self.binary, str(self.conf)],
            cwd=self.dir,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=self.new_session,
            umask=PRIVATE_UMASK,  # the AOF, its manifest and the log are born 0600, appendonlydir 0700
        )
        deadline = time.monotonic() + timeout_s
        client = self.client(socket_connect_timeout=0.5, socket_timeout=1.0, retry_on_error=[])
        try:
            while True:
                if self.proc.poll() is not None:
                    raise RedisStartError(
                        f"redis-server exited with {self.proc.returncode} on port {self.port}:\n{self._log_tail()}"
                    )
                try:
                    if client.ping():
                        return
                except redis.BusyLoadingError:
                    pass  # replaying the AOF
                except (redis.ConnectionError, redis.TimeoutError):
                    pass
                if time.monotonic() > deadline:
                    self.kill()
                    raise RedisStartError(f"redis-server on port {self.port} not ready in {timeout_s} s")
                time.sleep(0.02)
        finally:
            client.close()

    def _wait(self, timeout_s: float) -> None:
        assert self.proc is not None
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Clean shutdown (SIGTERM): Redis writes and fsyncs the AOF, then exits. Idempotent."""
        if self.alive():
            assert self.proc is not None
            self.proc.send_signal(signal.SIGTERM)
            self._wait(timeout_s)

    def kill(self) -> None:
        """Crash the server (SIGKILL): no shutdown work at all. Idempotent."""
        if self.alive():
            assert self.proc is not None
            self.proc.kill()
            self._wait(10.0)

    def restart(self, hard: bool = False, timeout_s: float = 10.0) -> None:
        """Stop (SIGTERM, or SIGKILL when `hard`) and start again on the same port and dir."""
        if hard:
            self.kill()
        else:
            self.stop()
        self.start(timeout_s)

    def __enter__(self) -> RedisProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_local_redis(
    port: int = 0,
    dir: str | os.PathLike[str] = ".",
    password: str | None = None,
    appendonly: bool = True,
    appendfsync: AppendFsync = "always",
    extra_config: dict[str, str] | None = None,
    timeout_s: float = 10.0,
    new_session: bool = False,
) -> RedisProcess:
    """Start `redis-server` on 127.0.0.1:`port` (0: a free port) with data in `dir`.

    AOF persistence is on by default with `appendfsync always` (every acknowledged write is on
    disk before the reply; see docs/replay.md for the cost); RDB snapshots are off, eviction is
    off (`noeviction`: a full server refuses writes instead of dropping episodes).
    `extra_config` adds/overrides config directives (name -> value). `new_session`: start the
    server in a session of its own, so a signal to the caller's process group (Ctrl-C in a
    terminal, `kill -INT -PGID`) does not stop it under its clients; the caller then owns its
    stop (and a killed caller leaves it running: stop it by its pid file). Raises
    `RedisStartError` if the binary is missing or the server does not answer PING within `timeout_s`.
    """
    binary = redis_server_binary()
    if binary is None:
        raise RedisStartError("redis-server not found (install it or set $REDIS_SERVER)")
    if appendfsync not in ("always", "everysec", "no"):
        raise ValueError(f"appendfsync must be always, everysec or no, not {appendfsync!r}")
    data = make_private_dir(Path(dir).resolve())
    attempts = 3 if port == 0 else 1
    last: Exception | None = None
    for _ in range(attempts):
        p = port or _free_port()
        cfg: dict[str, str] = {
            "bind": "127.0.0.1",
            "protected-mode": "yes",
            "port": str(p),
            "dir": str(data),
            "daemonize": "no",
            "logfile": "redis.log",
            "save": '""',
            "appendonly": "yes" if appendonly else "no",
            "appendfsync": appendfsync,
            "aof-load-truncated": "yes",
            "maxmemory-policy": "noeviction",
        }
        if password:
            if any(c in password for c in ' "\n\r'):
                raise ValueError("password must not contain spaces, quotes or newlines")
            cfg["requirepass"] = password
        cfg.update(extra_config or {})
        conf = data / f"redis-{p}.conf"
        fd = os.open(conf, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write("".join(f"{k} {v}\n" for k, v in cfg.items()))
        rp = RedisProcess(binary, p, data, password, conf, new_session=new_session)
        try:
            rp.start(timeout_s)
            return rp
        except RedisStartError as exc:  # most likely the free port was taken meanwhile
            last = exc
    assert last is not None
    raise last
