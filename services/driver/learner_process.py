"""The learner child process of a run (`python -m services.learner`): start, readiness, stop.

Its config is the run folder's `config.json` (`silo.flags.run_folder_config`); its command line
carries only how it connects (`LearnerOptions`, turned into flags by `learner_argv`). Secrets
travel in its environment. It logs to `<out>/learner.log` and dies with the driver
(PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

from services.driver.project import ROOT
from services.learner.options import LearnerOptions, learner_argv

log = logging.getLogger(__name__)


def _pdeathsig() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def log_tail(path: Path, n: int = 30) -> str:
    """The last `n` lines of the log file `path` ("(no log)" if it cannot be read)."""
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


class LearnerProcess:
    """One run's learner: `start` a process, `wait_ready` for its weights, `stop` it.

    `target` is its gRPC address ("host:port"), `token` the bearer token the readiness check
    uses, `env` the child's environment (with the secrets).
    """

    def __init__(self, out: Path, opts: LearnerOptions, env: dict[str, str], target: str, token: str) -> None:
        self.out, self.opts, self.env, self.target, self.token = out, opts, env, target, token
        self.proc: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def log_path(self) -> Path:
        return self.out / "learner.log"

    @property
    def pid(self) -> int:
        return self.proc.pid if self.proc is not None else -1

    def start(self) -> None:
        """Start a learner process (closing the log of the one before, if any)."""
        self._close_log()
        self._log = self.log_path.open("ab")
        cmd = [sys.executable, "-m", "services.learner", "--out", str(self.out), *learner_argv(self.opts)]
        self.proc = subprocess.Popen(
            cmd, env=self.env, stdout=self._log, stderr=subprocess.STDOUT, cwd=str(ROOT), preexec_fn=_pdeathsig
        )

    def poll(self) -> int | None:
        """The exit code, or None while it runs (or before `start`)."""
        return self.proc.poll() if self.proc is not None else None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait_ready(self, timeout_s: float) -> None:
        """Return once the learner serves weights, or once it has exited (whatever its code: the
        supervisor restarts a crashed learner and gives up on a configuration error or after
        `learner_restarts`); raise TimeoutError if it does neither within `timeout_s`.

        An exit is not an error here: the learner can be ready (and checkpointing) before this loop
        sees it, so a crash right then (a kill -9, the OOM killer) is an ordinary restartable crash.
        """
        import grpc

        from silo.distributed.weights_client import WeightClient

        assert self.proc is not None, "start() first"
        proc = self.proc
        deadline = time.monotonic() + timeout_s
        with WeightClient(self.target, token=self.token) as client:
            while True:
                if proc.poll() is not None:
                    if proc.returncode != 0:
                        log.warning("the learner (pid %d) exited with %s while starting", proc.pid, proc.returncode)
                    return
                try:
                    if client.status(timeout_s=2.0).version >= 1:
                        return
                except grpc.RpcError:
                    pass
                if time.monotonic() > deadline:
                    raise TimeoutError(f"the learner did not come up in {timeout_s} s:\n{log_tail(self.log_path)}")
                time.sleep(0.2)

    def stop(self, timeout_s: float = 60.0) -> None:
        """SIGTERM (the learner checkpoints and exits), SIGKILL after `timeout_s`; closes the log."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                log.warning("the learner did not stop in %.0f s of SIGTERM; killing it", timeout_s)
                proc.kill()
                proc.wait(10.0)
        self._close_log()

    def _close_log(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
