"""The driver's watch over a running run, until the learner has finished.

Each `tick` (every 0.5 s) checks one thing after another: the learner process (restarted up to
`learner_restarts` times when it crashed; exit 2, a configuration error, is not retried), the
actors' `run()` calls (one that returned before the stop is resubmitted, up to
10 * (actors + 1) times in all), the Prometheus targets (every 10 s: endpoints move when
processes restart) and the progress: a bar, or without one (`--no-progress`: containers, job
logs) a line on stdout every 30 s (`run_status.ProgressLine`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from pathlib import Path
from typing import Any

from services.driver.fleet import Call, Fleet
from services.driver.learner_process import LearnerProcess, log_tail
from services.driver.options import DistributedOptions
from services.driver.prometheus_sd import write_targets
from services.driver.run_status import ProgressLine
from silo.distributed.control import ControlPlane
from silo.time_budget import UNBOUNDED_STEPS

log = logging.getLogger(__name__)

TICK_S = 0.5
TARGETS_EVERY_S = 10.0


class Supervisor:
    """Watches `learner` and `fleet` (see the module docstring); `returned` holds what each
    finished `run()` returned (its actor's counters)."""

    def __init__(
        self,
        learner: LearnerProcess,
        fleet: Fleet,
        ctl: ControlPlane,
        opts: DistributedOptions,
        out: Path,
        steps: int,
        replay_addr: str,
    ) -> None:
        self.learner, self.fleet, self.ctl, self.opts = learner, fleet, ctl, opts
        self.out, self.steps, self.replay_addr = out, steps, replay_addr
        self.restarts = 0
        self.resubmits = 0
        self.returned: dict[Call, Any] = {}
        self._targets_at = time.monotonic() - (TARGETS_EVERY_S - 2.0)
        self._bar: Any = None
        self._line = None if opts.progress else ProgressLine(steps)

    def watch(self) -> None:
        """Tick until the learner exits 0 (it has written final_eval.json). RuntimeError when it
        exits with 2 or crashes more than `learner_restarts` times."""
        if self.opts.progress:
            from tqdm import tqdm

            total = None if self.steps >= UNBOUNDED_STEPS else self.steps  # a time budget alone ends the run
            self._bar = tqdm(total=total, unit="step", smoothing=0.05, desc="env steps (learner)")
        try:
            while not self.tick():
                time.sleep(TICK_S)
        finally:
            if self._bar is not None:
                self._bar.close()

    def tick(self) -> bool:
        """One round of checks; True once the learner has finished."""
        rc = self.learner.poll()
        if rc is not None:
            if rc == 0:
                return True
            self.restart_learner(rc)
            return False
        self.collect_returns()
        self.refresh_targets()
        self.show_progress()
        return False

    def restart_learner(self, rc: int) -> None:
        """Start the learner again after it exited with `rc` (it resumes from its checkpoint)."""
        if rc == 2 or self.restarts >= self.opts.learner_restarts:  # 2: a configuration error, not a crash
            raise RuntimeError(f"the learner exited with {rc}:\n{log_tail(self.learner.log_path)}")
        self.restarts += 1
        log.warning("the learner exited with %s; restart %d of %d", rc, self.restarts, self.opts.learner_restarts)
        try:
            self.ctl.count_restart("learner")
        except Exception as exc:  # Redis down: the restart itself matters more than its count
            log.warning("counting the learner restart failed: %s", exc)
        self.learner.start()
        self.learner.wait_ready(self.opts.startup_timeout_s)
        if self.learner.running():
            log.info("restarted learner ready on %s (pid %d)", self.learner.target, self.learner.pid)

    def collect_returns(self) -> None:
        """Record the `run()` calls that returned; resubmit those that returned before the stop."""
        import ray

        pending = self.fleet.pending
        done = ray.wait(list(pending), num_returns=len(pending), timeout=0)[0] if pending else []
        for ref in done:
            call = pending.pop(ref)
            try:
                self.returned[call] = ray.get(ref)
                stopped = self.ctl.stop_requested() is not None
            except Exception as exc:  # an application error in run(); Ray restarts crashed processes itself
                log.warning("%s %d failed: %s", *call, exc)
                stopped = False
            if not stopped and self.resubmits < 10 * (self.opts.actors + 1):
                self.resubmits += 1
                self.fleet.submit(call)

    def refresh_targets(self) -> None:
        if time.monotonic() - self._targets_at > TARGETS_EVERY_S:
            with contextlib.suppress(Exception):
                write_targets(self.out, self.ctl, self.replay_addr, self.opts.prometheus_sd)
            self._targets_at = time.monotonic()

    def show_progress(self) -> None:
        if self._bar is not None:
            with contextlib.suppress(Exception):
                steps = int(self.ctl.progress().get("env_steps", 0))
                self._bar.update(max(0, min(steps, self.steps) - self._bar.n))
        elif self._line is not None and self._line.due():
            with contextlib.suppress(Exception):  # Redis restarting: the next line will do
                evals = self.ctl.evals()
                self._line.print(self.ctl.progress(), evals[-1] if evals else None)

    def drain(self, timeout_s: float = 120.0) -> None:
        """After the stop: wait for each `run()` to return after its current episode, with the
        actor's final counters (into `returned`)."""
        import ray

        for ref, call in self.fleet.pending.items():
            try:
                self.returned[call] = ray.get(ref, timeout=timeout_s)
            except Exception as exc:
                log.warning("%s %d did not stop cleanly: %s", *call, exc)
