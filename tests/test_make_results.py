"""docs/results.md's generated sections from run folders: aggregation over seeds, cells not run,
env steps to a level, warm starts' curves, bad files, and `--check`; on synthetic run folders in
a tmp dir (their configs are the plan's cells', so `records.find_run` finds them)."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from silo.experiments.plans import Cell, ablations, table1
from silo.experiments.records import cell_config
from silo.experiments.summary import (
    EvalRow,
    GroupSummary,
    RunFileError,
    curve_rows,
    mean_curve,
    read_run,
    steps_to,
    summarize,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import make_results  # noqa: E402
import results_ablations  # noqa: E402
import results_common  # noqa: E402
import results_table1  # noqa: E402


def write_run(
    results: Path,
    cell: Cell,
    curve: list[tuple[int, float]],
    final: tuple[float, float],
    name: str | None = None,
    source_column: bool = True,
    info: dict[str, object] | None = None,
) -> Path:
    """A recorded run folder of `cell`: periodic rows (env steps, success) then the final one."""
    folder = results / cell.task / (name or cell.name)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(cell_config(cell)))
    (folder / "final_eval.json").write_text(json.dumps({"success_rate": final[0], "coverage": final[1]}))
    steps = curve[-1][0] if curve else cell.steps
    (folder / "info.json").write_text(json.dumps({"env_steps": steps, **(info or {})}))
    fields = ["env_steps", "success_rate", "coverage", *(["source"] if source_column else [])]
    with (folder / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        rows = [(s, v, v / 2, "evaluator") for s, v in curve] + [(steps, final[0], final[1], "final")]
        for s, v, c, src in rows:
            w.writerow({"env_steps": s, "success_rate": v, "coverage": c, **({"source": src} if source_column else {})})
    return folder


def test_a_group_s_mean_min_max_and_seeds_count_only_recorded_runs(tmp_path: Path) -> None:
    group = table1().group("pick-and-place/learned")
    write_run(tmp_path, group.cells[0], [(10_012, 0.3), (20_005, 0.9)], (0.9, 0.7))
    write_run(tmp_path, group.cells[2], [(10_040, 0.5), (20_030, 0.7)], (0.7, 0.5))
    summary = summarize(tmp_path, group)
    assert (summary.recorded, summary.planned) == (2, 3)
    assert [r.seed for r in summary.runs] == [0, 2]
    assert summary.success is not None and summary.coverage is not None
    assert summary.success.mean == pytest.approx(0.8)
    assert (summary.success.low, summary.success.high) == (0.7, 0.9)
    assert summary.coverage.mean == pytest.approx(0.6)
    assert results_common.final_text(summary) == "0.80 (0.60), 0.70-0.90, 2/3 seeds"


def test_a_cell_without_runs_says_not_run(tmp_path: Path) -> None:
    summary = summarize(tmp_path, table1().group("obstacle-push/learned"))
    assert summary == GroupSummary((), 3)
    assert summary.success is None
    assert results_common.final_text(summary) == "not run (0/3 seeds)"
    assert results_ablations.reach_text(summary, 0.5) == "not run"


def test_a_run_of_another_budget_is_not_the_cell_s(tmp_path: Path) -> None:
    group = table1().group("pick-and-place/learned")
    other = Cell("pick-and-place", "learned", 0, 50_000)
    write_run(tmp_path, other, [(10_000, 0.5)], (1.0, 0.8))
    assert summarize(tmp_path, group).recorded == 0


def test_steps_to_a_level_uses_the_periodic_evaluations() -> None:
    rows = [EvalRow(10_000, 0.4, 0.2, False), EvalRow(20_000, 0.85, 0.4, False), EvalRow(20_000, 0.95, 0.5, True)]
    assert steps_to(rows, 0.5) == 20_000
    assert steps_to(rows, 0.4) == 10_000
    assert steps_to(rows, 0.9) is None  # only the final evaluation reached it
    assert steps_to([EvalRow(30_000, 0.9, 0.5, False)], 0.95) is None
    assert steps_to([], 0.5) is None


def test_steps_to_a_level_over_seeds(tmp_path: Path) -> None:
    group = ablations().group("window/short-w10")
    write_run(tmp_path, group.cells[0], [(10_000, 0.6), (20_000, 0.9)], (0.9, 0.6))
    write_run(tmp_path, group.cells[1], [(10_000, 0.2), (20_000, 0.7), (30_000, 0.85)], (0.8, 0.6))
    write_run(tmp_path, group.cells[2], [(10_000, 0.1), (20_000, 0.3), (30_000, 0.4)], (0.4, 0.3))
    summary = summarize(tmp_path, group)
    assert results_ablations.reach_text(summary, 0.5) == "15K (10K-20K), 2/3"
    assert results_ablations.reach_text(summary, 0.8) == "25K (20K-30K), 2/3"
    assert results_ablations.reach_text(summary, 0.95) == "not reached (0/3)"
    table = results_ablations.window_table(tmp_path, ablations())
    assert (
        "| window 10, reach 0.06 m | `pick-and-place-short-reach` | 30K | 0.70 (0.50), 0.40-0.90, 3/3 seeds |" in table
    )
    assert "every 10K env steps" in table


def test_a_file_without_a_source_column_counts_its_last_row_as_periodic(tmp_path: Path) -> None:
    cell = table1().group("pick-and-place/sequential").cells[0]
    folder = write_run(tmp_path, cell, [(10_000, 0.0)], (0.6, 0.4), source_column=False)
    rows = read_run(folder).rows
    assert not any(r.final for r in rows)
    assert steps_to(rows, 0.5) == 10_000  # the final row repeats step 10K


def test_mean_curve_rounds_steps_and_averages_the_runs_spanning_each() -> None:
    from silo.experiments.summary import RunRecord

    def run(points: list[tuple[float, float]]) -> RunRecord:
        rows = tuple(EvalRow(s, v, 0.0, False) for s, v in points)
        return RunRecord(Path("x"), 0, 0.0, 0.0, 0, rows, 10_000)

    curve = mean_curve([run([(10_012, 0.2), (20_040, 0.6)]), run([(10_300, 0.4), (20_001, 0.8), (30_002, 1.0)])])
    assert curve.steps == (10_000, 20_000, 30_000)
    assert curve.mean == pytest.approx((0.3, 0.7, 1.0))
    assert (curve.low, curve.high, curve.n) == ((0.2, 0.6, 1.0), (0.4, 0.8, 1.0), (2, 2, 1))


def test_a_warm_start_s_curve_follows_the_run_it_started_from(tmp_path: Path) -> None:
    cell = Cell("obstacle-push", "learned", 0, 30_000)
    write_run(tmp_path, cell, [(10_000, 0.1), (20_000, 0.2)], (0.2, 0.1), name="first")
    warm = write_run(tmp_path, cell, [(10_000, 0.5)], (0.6, 0.3), name="warm", info={"warm_started_from": "first"})
    assert [r.env_steps for r in curve_rows(warm)] == [10_000, 20_000, 20_000, 30_000, 30_000]
    assert read_run(warm).env_steps == 30_000


@pytest.mark.parametrize(
    "content", ["{not json", "[]", '{"success_rate": 0.5}', '{"success_rate": NaN, "coverage": 1}']
)
def test_a_bad_final_eval_is_named(tmp_path: Path, content: str) -> None:
    cell = table1().group("pick-and-place/learned").cells[0]
    folder = write_run(tmp_path, cell, [(10_000, 0.5)], (0.5, 0.4))
    (folder / "final_eval.json").write_text(content)
    with pytest.raises(RunFileError, match=r"final_eval\.json"):
        read_run(folder)


def test_a_bad_metrics_row_is_named(tmp_path: Path) -> None:
    cell = table1().group("pick-and-place/learned").cells[0]
    folder = write_run(tmp_path, cell, [(10_000, 0.5)], (0.5, 0.4))
    (folder / "metrics.csv").write_text("env_steps,success_rate,coverage\n10000,oops,0.1\n")
    with pytest.raises(RunFileError, match=r"metrics.csv:2: no numeric 'success_rate'"):
        read_run(folder)


def test_table1_cells_and_commands(tmp_path: Path) -> None:
    plan = table1()
    for cell in plan.group("pick-and-place/learned").cells[:2]:
        write_run(tmp_path, cell, [(10_000, 0.5)], (0.9 + 0.1 * cell.seed, 0.7))
    text = results_table1.table(tmp_path, plan)
    head = text.splitlines()[0]
    assert "Obstacle push, 1M env steps" in head and "Pick-and-place, 30K env steps" in head
    learned = next(line for line in text.splitlines() if line.startswith("| Meta policy (ours)"))
    assert learned.split(" | ")[1:5] == [
        "not run (0/3 seeds)",
        "0.70 (0.496)",
        "0.95 (0.70), 0.90-1.00, 2/3 seeds",
        "0.95 (0.811)",
    ]
    assert "make table1" in text
    assert (
        "for s in 0 1 2; do silo train --task obstacle-push --meta learned --seed $s --steps 1000000 "
        "--meta-window 7 --out runs/obstacle-push/learned-s$s-1m; done"
    ) in text


def test_demo_count_table_marks_counts_not_run(tmp_path: Path) -> None:
    sweep = ablations()
    write_run(tmp_path, sweep.group("demos/10").cells[0], [(500_000, 0.5)], (0.8, 0.5))
    table = results_ablations.demos_table(tmp_path, sweep)
    assert "| 10 | 0.80 (0.50), 0.80-0.80, 1/3 seeds | 0.50-0.50 |" in table
    assert "| 40 | not run (0/3 seeds) | - |" in table


def _filled_results(root: Path) -> None:
    """A run for every cell of Table 1 (so no earlier run is read)."""
    for cell in table1().cells:
        write_run(root, cell, [(cell.steps // 2, 0.5)], (0.5, 0.25))


def _doc(docs: Path) -> Path:
    docs.mkdir()
    marks = [results_table1.MARK, make_results.MARK, results_table1.CURVES_MARK, results_ablations.MARK]
    doc = docs / "results.md"
    doc.write_text("# Results\n\n" + "".join(f"{a}\n{b}\n\ntext\n\n" for a, b in marks))
    return doc


def test_generated_sections_are_written_once_and_then_checked(tmp_path: Path) -> None:
    results, docs = tmp_path / "runs", tmp_path / "docs"
    _filled_results(results)
    doc = _doc(docs)
    text = make_results.generated(results, doc.read_text())
    table = text.split(results_table1.MARK[0])[1].split(results_table1.MARK[1])[0]
    assert table.count("0.50 (0.25), 0.50-0.50, 3/3 seeds") == 12 and "not run" not in table
    assert make_results.FILLED_NOTE in text and "not run" in text  # the ablations' other cells
    assert make_results.generated(results, text) == text  # deterministic, idempotent
    assert "Obstacle push: Sequential: the sweep's runs, 3/3 seeds" in text


def test_check_reports_a_stale_doc_and_figures_are_drawn(tmp_path: Path) -> None:
    results, docs = tmp_path / "runs", tmp_path / "docs"
    _filled_results(results)
    _doc(docs)
    cmd = [sys.executable, str(ROOT / "scripts" / "make_results.py"), "--runs", str(results), "--docs", str(docs)]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    stale = subprocess.run([*cmd, "--check"], env=env, capture_output=True, text=True, timeout=300)
    assert stale.returncode == 1 and "out of date" in stale.stderr
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    names = {p.name for p in (docs / "img").iterdir()}
    assert {"ablation-window.png", "ablation-demos.png", "curve-obstacle-push.png"} <= names
    assert subprocess.run([*cmd, "--check"], env=env, capture_output=True, timeout=300).returncode == 0
    (docs / "results.md").write_text((docs / "results.md").read_text().replace("<!-- /ablations -->", ""))
    broken = subprocess.run([*cmd, "--check"], env=env, capture_output=True, text=True, timeout=300)
    assert broken.returncode == 2 and "lacks the markers <!-- ablations -->" in broken.stderr


def test_trajectories_are_drawn_from_a_recorded_run_folder(tmp_path: Path) -> None:
    """Fig. 8 from a recorded run's weights, real robosuite, on 2 short straight demonstrations
    (frames: block xyz and a unit quaternion, as `silo demos generate` writes them)."""
    import numpy as np

    from silo.demos.format import save_demos

    frames = np.zeros((6, 7), dtype=np.float32)
    frames[:, 2], frames[:, 3] = 0.82, 1.0
    demos = [frames.copy(), frames.copy()]
    demos[0][:, 0] = np.linspace(0.0, 0.1, 6)
    demos[1][:, 1] = np.linspace(0.0, 0.1, 6)
    demo_file = save_demos(tmp_path / "test.h5", demos, "obstacle-push", "test", 1)
    run_dir = ROOT / "results" / "runs" / "obstacle-push" / "learned-s1"
    name = make_results.trajectories(run_dir, str(demo_file), tmp_path, num=2)
    assert name == "trajectories-obstacle-push-learned-s1.png"
    assert (tmp_path / name).stat().st_size > 10_000
    no_weights = ROOT / "results" / "runs" / "obstacle-push" / "learned-s0"
    with pytest.raises(ValueError, match=r"no weights\.safetensors"):
        make_results.trajectories(no_weights, str(demo_file), tmp_path, num=2)
