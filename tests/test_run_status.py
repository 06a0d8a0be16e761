"""services.driver.run_status (finished-run detection, the progress line) and services.submit's working dir."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from services.driver.run_status import ProgressLine, finished_run
from services.submit import build_working_dir
from services.submit import main as submit_main
from silo.time_budget import UNBOUNDED_STEPS


def _run_folder(tmp_path: Path, env_steps: int, final_rows: list[int]) -> Path:
    out = tmp_path / "run"
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "state.json").write_text(json.dumps({"env_steps": env_steps}))
    with (out / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["env_steps", "success_rate", "source"])
        w.writeheader()
        w.writerow({"env_steps": 500, "success_rate": 0.1, "source": "evaluator"})
        for s in final_rows:
            w.writerow({"env_steps": s, "success_rate": 0.5, "source": "final"})
    (out / "final_eval.json").write_text(json.dumps({"success_rate": 0.5, "num_demos": 2}))
    return out


@pytest.mark.parametrize(
    ("env_steps", "final_rows", "steps", "finished"),
    [
        (1000, [1000], 1000, True),  # ended at its budget
        (1000, [1000], 800, True),  # a smaller budget than reached: still nothing to do
        (1000, [1000], 2000, False),  # budget raised: train on
        (2000, [1000], 2000, False),  # raised budget reached, new final evaluation missing
        (1000, [], 1000, False),  # budget reached, final evaluation not written yet
    ],
)
def test_finished_run(tmp_path: Path, env_steps: int, final_rows: list[int], steps: int, finished: bool) -> None:
    out = _run_folder(tmp_path, env_steps, final_rows)
    result = finished_run(out, steps)
    assert (result is not None) == finished
    if finished:
        assert result == {"success_rate": 0.5, "num_demos": 2}


def test_finished_run_without_a_run_folder(tmp_path: Path) -> None:
    assert finished_run(tmp_path / "nothing", 10) is None


def test_progress_line_is_due_first_then_every_interval(capsys: pytest.CaptureFixture[str]) -> None:
    line = ProgressLine(total_steps=2000, every_s=3600.0)
    assert line.due()
    text = line.print({"env_steps": 500, "episodes": 10, "updates": 40, "version": 3}, None)
    assert not line.due()
    assert capsys.readouterr().out == text + "\n"
    assert "env steps 500/2000 (25.0%)" in text and "gradient steps 40" in text and "weights v3" in text
    assert ProgressLine(total_steps=10, every_s=0.0).due()


def test_progress_line_of_a_run_ended_by_its_time_budget_alone_shows_no_total() -> None:
    text = ProgressLine(total_steps=UNBOUNDED_STEPS, every_s=0.0).print({"env_steps": 700, "updates": 5}, None)
    assert "env steps 700," in text and str(UNBOUNDED_STEPS) not in text and "%" not in text


def test_progress_line_shows_the_rate_and_the_last_evaluation() -> None:
    line = ProgressLine(total_steps=100, every_s=0.0)
    line.print({"env_steps": 50, "updates": 10}, None)
    text = line.print({"env_steps": 100, "updates": 20}, {"env_steps": 80, "success_rate": 0.25})
    assert "/s)" in text and "last eval at 80 env steps: success 0.25" in text


def test_job_working_dir_holds_only_the_code_and_the_generated_grpc_modules(tmp_path: Path) -> None:
    size = build_working_dir(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["services", "silo"]
    assert (tmp_path / "silo" / "_proto" / "silo" / "v1" / "weights_pb2_grpc.py").is_file()
    assert (tmp_path / "services" / "train.py").is_file()
    assert not list(tmp_path.rglob("__pycache__"))
    assert size < 5_000_000  # code only: no .venv, results/, data/ (Ray refuses uploads over 100 MB)


def test_submit_needs_a_run_folder(capsys: pytest.CaptureFixture[str]) -> None:
    assert submit_main(["--address", "http://127.0.0.1:1", "--", "--task", "obstacle-push"]) == 2
    assert "--out" in capsys.readouterr().err


def test_silo_job_submit_is_the_submit_command(capsys: pytest.CaptureFixture[str]) -> None:
    from services.cli import main as silo_main

    assert silo_main(["job", "submit", "--address", "http://127.0.0.1:1", "--", "--steps", "10"]) == 2
    assert "--out" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        silo_main(["job", "submit", "--help"])
    assert "silo job submit --address URL" in capsys.readouterr().out
