"""What the driver says about a run: whether its folder holds a finished run, and a progress line.

`finished_run(out, steps)` lets a restarted driver (`--auto-resume`: a `docker-compose up` on a
run that already ended) return at once instead of repeating the final evaluation and appending a
second `final` row to metrics.csv. `ProgressLine` prints one line every `every_s` seconds to
stdout when there is no progress bar (containers, `ray job` logs), so `docker-compose logs -f
learner` shows the training.
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Any

from silo.checkpoint import read_state
from silo.time_budget import UNBOUNDED_STEPS


def finished_run(out: Path, steps: int, time_budget_s: float = 0.0) -> dict[str, Any] | None:
    """`final_eval.json` of the run in `out` when it has finished at a budget of `steps` or less,
    or at its deadline under the same `time_budget_s` (a resume with another budget goes on).

    Finished means: the checkpoint's env steps reach `steps` (or the final evaluation says it
    stopped at a time budget of `time_budget_s`) and metrics.csv's last `final` row was written at
    exactly the checkpoint's env steps (so a run whose budget was raised and then reached, but
    which died before its new final evaluation, is not taken for finished). None otherwise.
    """
    final_json, csv_path = out / "final_eval.json", out / "metrics.csv"
    if not (final_json.is_file() and csv_path.is_file() and (out / "checkpoint" / "state.json").is_file()):
        return None
    env_steps = int(read_state(out / "checkpoint").get("env_steps", 0))
    final: dict[str, Any] = json.loads(final_json.read_text())
    at_deadline = (
        bool(time_budget_s)
        and final.get("stopped_by") == "time_budget"
        and float(final.get("time_budget_s", -1.0)) == time_budget_s
    )
    if env_steps < steps and not at_deadline:
        return None
    with csv_path.open(newline="") as f:
        finals = [r for r in csv.DictReader(f) if r.get("source") == "final"]
    if not finals or int(float(finals[-1].get("env_steps") or -1)) != env_steps:
        return None
    return final


class ProgressLine:
    """`progress: env steps N/M (p%), episodes E, gradient steps U (r/s), weights vV, last eval ...`,
    from the learner's progress hash and the last evaluation, at most every `every_s` seconds."""

    def __init__(self, total_steps: int, every_s: float = 30.0) -> None:
        self.total = total_steps
        self.every_s = every_s
        self._last_t: float | None = None
        self._last_updates = 0.0

    def due(self) -> bool:
        """True when the first line, or `every_s` since the last one, is due."""
        return self._last_t is None or time.monotonic() - self._last_t >= self.every_s

    def print(self, progress: dict[str, float], last_eval: dict[str, Any] | None) -> str:
        """Print the line (stdout, flushed) and return it."""
        now = time.monotonic()
        steps, updates = progress.get("env_steps", 0.0), progress.get("updates", 0.0)
        rate = ""
        if self._last_t is not None and now > self._last_t:
            rate = f" ({(updates - self._last_updates) / (now - self._last_t):.1f}/s)"
        evaluation = ""
        if last_eval:
            evaluation = (
                f", last eval at {int(last_eval.get('env_steps', 0))} env steps: "
                f"success {float(last_eval.get('success_rate', 0.0)):.2f}"
            )
        if self.total >= UNBOUNDED_STEPS:  # a time budget alone ends the run
            done = f"{int(steps)}"
        else:
            done = f"{int(steps)}/{self.total} ({100.0 * steps / max(self.total, 1):.1f}%)"
        line = (
            f"progress: env steps {done}, episodes {int(progress.get('episodes', 0))}, "
            f"gradient steps {int(updates)}{rate}, weights v{int(progress.get('version', 0))}{evaluation}"
        )
        print(line, flush=True)
        self._last_t, self._last_updates = now, updates
        return line
