"""Run a sweep's jobs: `parallel` `silo train` children at a time, each recorded when it ends.

Each job (`silo.experiments.sweep_plan.Job`) runs in its own session with its output in
`<run folder>/train.log`; one line is printed when it starts and one when it ends:

    [k/N] start <task>/<name> (<steps> env steps, ~<eta>)
    [k/N] done <task>/<name> in <t>: success <s> (coverage <c>)
    [k/N] FAILED <task>/<name>: rc <rc>; log: <path>

A run that ends with status 0 is recorded (`silo.experiments.recording.record_run`) to its
summary folder; a failed one is reported and the others go on. SIGINT or SIGTERM stops the sweep:
no further job starts, each running child gets one SIGTERM (`silo train` checkpoints at the end of
its episode and exits), and the next invocation resumes them; a second signal is passed on
too, and a child aborts at once on it (its last checkpoint stays). The children have their own
sessions, so a terminal's Ctrl-C reaches them only through the sweep, once.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from silo.experiments.estimate import Rates, duration
from silo.experiments.recording import RecordError, metrics_rows, record_run
from silo.experiments.sweep_plan import TRAIN_COMMAND, Job, job_seconds

POLL_S = 0.2
"""How often the children are polled (s)."""


@dataclass
class Outcome:
    """How a sweep's jobs ended: labels of the recorded, failed and stopped (checkpointed) ones."""

    done: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    stopped: list[str] = field(default_factory=list)
    interrupted: bool = False

    @property
    def exit_code(self) -> int:
        """130 when a signal stopped the sweep, 1 when a run failed, else 0."""
        return 130 if self.interrupted else 1 if self.failed else 0


@dataclass
class _Running:
    k: int
    job: Job
    proc: subprocess.Popen[bytes]
    log: IO[bytes]
    log_path: Path
    started: float


class _Signals:
    """Counts SIGINT / SIGTERM while the sweep runs (main thread only) and passes each on to the
    running children through `on_signal`; the previous handlers are put back on exit."""

    def __init__(self, on_signal: Callable[[], None]) -> None:
        self.count = 0
        self._on_signal = on_signal
        self._saved: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        self.count += 1
        self._on_signal()

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._saved[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)


def _set_aside(out: Path) -> None:
    """Move a run folder without a checkpoint (a run stopped before its first one) out of the way."""
    n = 1
    while out.with_name(f"{out.name}.aborted{n}").exists():
        n += 1
    shutil.move(str(out), str(out.with_name(f"{out.name}.aborted{n}")))


def _start(k: int, job: Job, train_command: Sequence[str]) -> _Running:
    if not job.resume and job.out.exists():
        _set_aside(job.out)
    job.out.mkdir(parents=True, exist_ok=True)
    log_path = job.out / "train.log"
    log = log_path.open("ab")
    proc = subprocess.Popen(
        job.command(train_command),
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )
    return _Running(k, job, proc, log, log_path, time.monotonic())


def _time_text(run: _Running, wall_s: float, parallel: int) -> str:
    rows = metrics_rows(run.job.out / "metrics.csv")
    speed = f", {float(rows[-1]['steps_per_s']):.1f} env steps/s" if rows and rows[-1].get("steps_per_s") else ""
    part = " (the resumed part)" if run.job.resume else ""
    return f"{duration(wall_s)} wall-clock{part}{speed}, {parallel} run(s) at a time"


def _finish(run: _Running, n: int, machine: str, parallel: int, outcome: Outcome, say: Callable[[str], None]) -> None:
    run.log.close()
    wall_s = time.monotonic() - run.started
    rc = run.proc.returncode
    label = f"[{run.k}/{n}]"
    if rc != 0 and outcome.interrupted:
        outcome.stopped.append(run.job.label)
        say(f"{label} stopped {run.job.label} (rc {rc}); the next invocation resumes it from its checkpoint")
        return
    if rc != 0:
        outcome.failed.append(run.job.label)
        say(f"{label} FAILED {run.job.label}: rc {rc}; log: {run.log_path}")
        return
    notes = ["run by `silo experiments`"]
    if run.job.resume:
        notes.append(f"resumed from its own checkpoint at {run.job.done_steps} env steps")
    try:
        record_run(
            run.job.out, run.job.dest, machine, run.job.recreate(), notes=notes, time=_time_text(run, wall_s, parallel)
        )
        final = json.loads((run.job.out / "final_eval.json").read_text())
    except (RecordError, OSError, ValueError) as exc:
        outcome.failed.append(run.job.label)
        say(f"{label} FAILED {run.job.label}: not recorded: {exc}; log: {run.log_path}")
        return
    outcome.done.append(run.job.label)
    say(
        f"{label} done {run.job.label} in {duration(wall_s)}: success {final['success_rate']:.2f} "
        f"(coverage {final['coverage']:.2f}); recorded to {run.job.dest}"
    )


def _say(line: str) -> None:
    print(line, flush=True)


def run_jobs(
    jobs: Sequence[Job],
    rates: Rates,
    machine: str,
    parallel: int = 1,
    train_command: Sequence[str] = TRAIN_COMMAND,
    say: Callable[[str], None] = _say,
) -> Outcome:
    """Run `jobs` in order, `parallel` at a time, recording each one that succeeds (see the module docstring)."""
    outcome = Outcome()
    pending = list(enumerate(jobs, start=1))
    running: list[_Running] = []

    def pass_on() -> None:
        outcome.interrupted = True
        for run in running:
            if run.proc.poll() is None:
                run.proc.send_signal(signal.SIGTERM)

    with _Signals(pass_on):
        while running or (pending and not outcome.interrupted):
            while pending and len(running) < parallel and not outcome.interrupted:
                k, job = pending.pop(0)
                steps = f"{job.remaining_steps()} env steps" + (f" from {job.done_steps}" if job.resume else "")
                say(f"[{k}/{len(jobs)}] start {job.label} ({steps}, ~{duration(job_seconds(job, rates))})")
                running.append(_start(k, job, train_command))
            time.sleep(POLL_S)
            for run in [r for r in running if r.proc.poll() is not None]:
                running.remove(run)
                _finish(run, len(jobs), machine, parallel, outcome, say)
    return outcome
