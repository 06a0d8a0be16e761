"""Where the learner's reports go: Prometheus, TensorBoard and `<out>/metrics.csv`.

The values come from `services.learner.reporting`; this part only writes them, and follows the
evaluator's results (`ControlPlane.evals`) into metrics.csv rows.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from silo.distributed.control import ControlPlane
from silo.metrics import PrometheusWriter, TensorBoardWriter
from silo.metrics_csv import CSV_FIELDS, EVAL_FIGURES, append_row

EVALUATOR = "evaluator"


def _csv_rows(path: Path) -> list[dict[str, str]]:
    import csv

    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


class Outputs:
    """The learner's writers; `eval_cursor` counts the evaluator's rows already in metrics.csv
    (so a restarted learner goes on from the next evaluation)."""

    def __init__(self, out: Path, tensorboard: bool) -> None:
        self.prom = PrometheusWriter()
        self.tb = TensorBoardWriter(out / "tb") if tensorboard else None
        self.csv_path = out / "metrics.csv"
        self.eval_cursor = sum(1 for r in _csv_rows(self.csv_path) if r.get("source") == EVALUATOR)

    def eval_row(self, row: Mapping[str, Any], result: Mapping[str, Any], version: int) -> None:
        """One evaluation: its metrics.csv `row` and the `eval/...` scalars of `result`."""
        append_row(self.csv_path, row, CSV_FIELDS)
        env_steps = int(row["env_steps"])
        figures = {f"eval/{k}": float(result[k]) for k in EVAL_FIGURES}
        if self.tb is not None:
            self.tb.scalars(env_steps, figures)
        self.prom.scalars(env_steps, {**figures, "eval/env_steps": env_steps, "eval/weight_version": version})

    def new_evals(self, ctl: ControlPlane) -> list[dict[str, Any]]:
        """The evaluator's results not in metrics.csv yet (raises redis.RedisError); the caller
        moves `eval_cursor` on as it writes each one's row."""
        return ctl.evals(self.eval_cursor)

    def values(self, env_steps: int, values: Mapping[str, float], tb_values: Mapping[str, float] | None) -> None:
        """One report: `values` to Prometheus, `tb_values` to TensorBoard (when it is on)."""
        self.prom.scalars(env_steps, values)
        if self.tb is not None and tb_values is not None:
            self.tb.scalars(env_steps, tb_values)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
