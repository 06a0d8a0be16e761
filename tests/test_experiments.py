"""`silo experiments`: the plan (recorded cells skipped, checkpointed ones resumed), the runner
(failures reported, the rest go on, a signal stops the children resumably), the estimate, the
options, the demo files' disjointness check on real demo files, and one real sweep end to end.

The runner's logic is checked with `silo.testing.fake_train` in place of `silo train`; the end-to-end
test runs the real `python -m silo experiments table1` on one tiny Pick-and-place cell (real
robosuite), stops it with SIGTERM mid-run, resumes it, records it, then skips it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from silo.cli import main as silo_main
from silo.demos.disjoint import check_disjoint, prefix_mismatch, repeated
from silo.demos.format import frames_digest, load_demos, save_demos, split_spec
from silo.experiments import demo_files
from silo.experiments.estimate import FALLBACK_STEPS_PER_S, Rates, sweep_hours
from silo.experiments.plans import table1
from silo.experiments.recording import RecordError, record_run
from silo.experiments.records import cell_config
from silo.experiments.sweep import run_jobs
from silo.experiments.sweep_plan import Job, estimate_lines, plan, select

ROOT = Path(__file__).resolve().parents[1]
FAKE_TRAIN = [sys.executable, "-m", "silo.testing.fake_train"]
PICK = "pick-and-place/*"


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def _record_fake(results: Path, task: str, name: str, config: dict[str, object], speed: float) -> Path:
    folder = results / task / name
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "final_eval.json").write_text(json.dumps({"success_rate": 1.0, "coverage": 1.0}))
    (folder / "metrics.csv").write_text(f"env_steps,wall_s,steps_per_s\n100,10.0,{speed}\n")
    return folder


def _checkpoint(out: Path, steps: int) -> None:
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "config.json").write_text("{}")
    (out / "checkpoint" / "state.json").write_text(json.dumps({"env_steps": steps}))


def test_plan_skips_recorded_cells_and_resumes_checkpointed_ones(tmp_path: Path) -> None:
    sweep = table1((0,), {"pick-and-place": 1000})
    cells = select(sweep.cells, PICK)
    assert [c.name for c in cells] == ["sequential-s0-1k", "random-skip-s0-1k", "learned-s0-1k"]
    results, runs = tmp_path / "results", tmp_path / "runs"
    _record_fake(results, "pick-and-place", "sequential-s0-1k", {}, 10.0)  # its own name
    learned = next(c for c in cells if c.meta == "learned")  # recorded earlier under another name
    old = _record_fake(results, "pick-and-place", "learned-old", cell_config(learned), 10.0)
    (old / "info.json").write_text(json.dumps({"env_steps": 1002}))
    _checkpoint(runs / "pick-and-place" / "random-skip-s0-1k", 400)
    p = plan(sweep, runs, results, PICK)
    assert {c.meta: f.name for c, f in p.recorded.items()} == {
        "sequential": "sequential-s0-1k",
        "learned": "learned-old",
    }
    [job] = p.jobs
    assert (job.cell.meta, job.done_steps, job.remaining_steps()) == ("random-skip", 400, 600)
    assert job.command(["T"]) == ["T", "--resume", "--out", str(job.out), "--steps", "1000", "--no-progress"]
    fresh = Job(job.cell, tmp_path / "elsewhere", job.dest)
    assert " ".join(fresh.command(["T"])) == (
        f"T --task pick-and-place --meta random-skip --seed 0 --steps 1000 --out {tmp_path / 'elsewhere'} --no-progress"
    )
    # a run recorded at a smaller budget is not the cell's
    (old / "info.json").write_text(json.dumps({"env_steps": 500}))
    assert len(plan(sweep, runs, results, PICK).jobs) == 2


def test_only_matches_task_and_name_and_refuses_a_glob_matching_nothing() -> None:
    sweep = table1((0, 1))
    assert {c.seed for c in select(sweep.cells, "obstacle-push/learned-s1-*")} == {1}
    assert len(select(sweep.cells, "*/learned-*")) == 8  # 4 tasks x 2 seeds
    with pytest.raises(ValueError, match="matches no cell"):
        select(sweep.cells, "pick-and-place/nothing*")


def test_run_jobs_records_successes_reports_a_failure_and_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.setenv("SILO_FAKE_FAIL_SEED", "1")
    sweep = table1((0, 1, 2), {"pick-and-place": 1000})
    _checkpoint(Path("runs/pick-and-place/sequential-s2-1k"), 300)
    p = plan(sweep, Path("runs"), Path("results"), "pick-and-place/sequential-*")
    lines: list[str] = []
    outcome = run_jobs(p.jobs, Rates(), "test host", parallel=2, train_command=FAKE_TRAIN, say=lines.append)
    assert outcome.exit_code == 1
    assert outcome.failed == ["pick-and-place/sequential-s1-1k"]
    assert sorted(outcome.done) == ["pick-and-place/sequential-s0-1k", "pick-and-place/sequential-s2-1k"]
    failed = [line for line in lines if "FAILED" in line]
    assert failed == [
        "[2/3] FAILED pick-and-place/sequential-s1-1k: rc 3; log: runs/pick-and-place/sequential-s1-1k/train.log"
    ]
    assert "fake failure" in Path("runs/pick-and-place/sequential-s1-1k/train.log").read_text()
    assert "[3/3] start pick-and-place/sequential-s2-1k (700 env steps from 300, ~35 s)" in lines
    assert any(line.startswith("[1/3] done pick-and-place/sequential-s0-1k in ") for line in lines)
    assert any(
        line.endswith("success 0.50 (coverage 0.75); recorded to results/pick-and-place/sequential-s0-1k")
        for line in lines
    )
    info = json.loads(Path("results/pick-and-place/sequential-s0-1k/info.json").read_text())
    assert info["run"] == "pick-and-place/sequential-s0-1k"
    assert (info["machine"], info["env_steps"], info["run_folder"]) == (
        "test host",
        1000,
        "runs/pick-and-place/sequential-s0-1k",
    )
    assert info["recreate"] == (
        "silo train --task pick-and-place --meta sequential --seed 0 --steps 1000 "
        "--out runs/pick-and-place/sequential-s0-1k"
    )
    assert "env steps/s, 2 run(s) at a time" in info["time"]
    resumed = json.loads(Path("results/pick-and-place/sequential-s2-1k/info.json").read_text())
    assert "resumed from its own checkpoint at 300 env steps" in resumed["notes"]
    argv = Path("runs/pick-and-place/sequential-s2-1k/argv.jsonl").read_text().splitlines()
    assert [json.loads(a)[:2] for a in argv] == [["--resume", "--out"]]
    again = plan(sweep, Path("runs"), Path("results"), "pick-and-place/sequential-*")
    assert [j.label for j in again.jobs] == ["pick-and-place/sequential-s1-1k"]


def test_sigterm_stops_the_children_and_starts_no_more(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.setenv("SILO_FAKE_WAIT_SEED", "0")
    p = plan(table1((0, 1), {"pick-and-place": 1000}), Path("runs"), Path("results"), "pick-and-place/sequential-*")
    waiting = Path("runs/pick-and-place/sequential-s0-1k/checkpoint/state.json")

    def stop_when_checkpointed() -> None:
        deadline = time.monotonic() + 60
        while not waiting.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=stop_when_checkpointed, daemon=True).start()
    lines: list[str] = []
    outcome = run_jobs(p.jobs, Rates(), "test host", train_command=FAKE_TRAIN, say=lines.append)
    assert (outcome.exit_code, outcome.stopped, outcome.done) == (130, ["pick-and-place/sequential-s0-1k"], [])
    assert not any("sequential-s1" in line for line in lines)  # not started after the signal
    assert "resumes it from its checkpoint" in lines[-1]
    again = plan(p.sweep, Path("runs"), Path("results"), "pick-and-place/sequential-*")
    assert [(j.cell.seed, j.done_steps) for j in again.jobs] == [(0, 500), (1, None)]


def test_estimate_uses_the_median_speed_of_recorded_runs_with_a_stated_fallback(tmp_path: Path) -> None:
    results = tmp_path / "results"
    for i, speed in enumerate((10.0, 20.0, 60.0)):
        _record_fake(results, "pick-and-place", f"learned-{i}", {"task": "pick-and-place", "meta": "learned"}, speed)
    dist = _record_fake(results, "pick-and-place", "learned-dist", {"task": "pick-and-place", "meta": "learned"}, 999.0)
    (dist / "run.json").write_text("{}")  # distributed runs are left out
    rates = Rates.measured(results)
    assert rates.of("pick-and-place", "learned").steps_per_s == 20.0
    assert rates.of("pick-and-place", "sequential").source == "median of 3 recorded pick-and-place (any meta) run(s)"
    assert rates.of("obstacle-push", "learned").source == "median of 3 recorded local (any task) run(s)"
    assert Rates().of("obstacle-push", "learned").steps_per_s == FALLBACK_STEPS_PER_S
    p = plan(table1((0, 1), {"pick-and-place": 36_000}), tmp_path / "runs", results, "pick-and-place/learned-*")
    lines = estimate_lines(p, rates, parallel=2)
    assert lines[0] == "table1: 2 cells: 0 recorded, 0 to resume, 2 to run"
    assert lines[1].startswith("  pick-and-place learned: 2 run(s), 72000 env steps at 20.0 env steps/s")
    assert lines[-1].startswith("estimate: 0.5 h at --parallel 2")  # 2 x 1800 s side by side
    assert sweep_hours([3600, 1800, 1800], 2) == 1.0
    assert sweep_hours([3600, 1800, 1800], 1) == 2.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["experiments", "table2"], "error: unknown sweep 'table2' (expected one of table1, ablations)"),
        (
            ["experiments", "table1", "--budget", "pick-and-place"],
            "error: --budget 'pick-and-place': expected TASK=STEPS",
        ),
        (["experiments", "table1", "--budget", "nowhere=10"], "error: --budget 'nowhere=10': expected TASK=STEPS"),
        (["experiments", "table1", "--budget", "pick-and-place=1e3"], "must be a whole number"),
        (["experiments", "table1", "--seeds", "0,x"], "error: --seeds '0,x': expected comma-separated integers"),
        (["experiments", "table1", "--seeds", "1,1"], "must be distinct"),
        (["experiments", "table1", "--count-seeds", "0"], "--count-seeds is an option of the ablations sweep"),
        (["experiments", "ablations", "--only", "x/*", "--dry-run"], "--only 'x/*' matches no cell"),
        (["experiments", "table1", "--parallel", "0"], "--parallel must be >= 1"),
    ],
)
def test_bad_options_give_one_line_and_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert silo_main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err, err


def test_budget_and_count_seed_options_shape_the_sweep(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    argv = ["experiments", "ablations", "--seeds", "0,1", "--count-seeds", "0", "--budget", "obstacle-push=2000"]
    assert silo_main([*argv, "--budget", "pick-and-place=1_000", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ablations: 12 cells: 0 recorded, 0 to resume, 12 to run\n")  # 3 x 2 window + 6 x 1 count
    assert "run: silo train --task obstacle-push --meta learned --seed 0 --steps 2000 --meta-window 7 " in out
    assert "--train-demos data/obstacle-push-train-40.h5 --out runs/obstacle-push/learned-demos40-s0-2k" in out
    assert "--task pick-and-place-short-reach --meta learned --seed 1 --steps 1000 --meta-window 10 " in out
    assert "demos: silo demos generate --task obstacle-push --split train --num 100 --seed 0 " in out
    assert "demos: data/obstacle-push-train-40.h5 = the first 40 of data/obstacle-push-train-100.h5" in out


def test_record_run_refuses_an_unfinished_run_or_an_existing_summary(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    with pytest.raises(RecordError, match=r"no final_eval\.json"):
        record_run(run, tmp_path / "dest", "host", "silo train ...")
    _record_fake(tmp_path, "t", "run2", {}, 1.0)
    (tmp_path / "dest").mkdir()
    with pytest.raises(RecordError, match="exists"):
        record_run(tmp_path / "t" / "run2", tmp_path / "dest", "host", "silo train ...")


@pytest.fixture(scope="module")
def push_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Real Obstacle push demo files: a 3-demo pool and a 2-demo train split (generator seed 0, as
    the default train split and the demo-count pool), and 2 held-out demos (the test split's seed)."""
    from silo.demos.splits import generate_split

    d = tmp_path_factory.mktemp("push")
    files = {"pool": d / "pool.h5", "train": d / "train.h5", "test": d / "test.h5"}
    pool = generate_split("obstacle-push", "train", 3, 0)
    save_demos(files["pool"], pool, "obstacle-push", "train", 0)
    save_demos(files["train"], generate_split("obstacle-push", "train", 2, 0), "obstacle-push", "train", 0)
    test_seed = split_spec("obstacle-push", "test").seed
    save_demos(files["test"], generate_split("obstacle-push", "test", 2), "obstacle-push", "test", test_seed)
    return files


def test_disjointness_check_on_real_demo_files(
    push_files: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    train, test, pool = push_files["train"], push_files["test"], push_files["pool"]
    assert check_disjoint(train, test) is None
    assert prefix_mismatch(pool, train) is None  # the pool starts with the split: equal digests
    assert prefix_mismatch(pool, test) == f"{pool} demo 0 differs from {test} demo 0"
    leaked = tmp_path / "leaked.h5"
    held_out = load_demos(test)
    save_demos(leaked, [*load_demos(train), held_out[1]], "obstacle-push", "train", 0)
    problem = check_disjoint(leaked, test)
    assert (
        problem == f"{leaked} and {test} overlap: train demo 2 (seed {held_out[1].meta['seed']}) = test demo 1: "
        "same seed and frames"
    )
    reseeded = load_demos(train)  # frames of a held-out demo under another seed: caught by its digest
    same_frames = [reseeded[0], type(reseeded[0])(held_out[0].frames, "obstacle-push", 1, {"seed": 7})]
    assert repeated(same_frames, held_out) == "train demo 1 (seed 7) = test demo 0: same frames"
    assert silo_main(["demos", "check-disjoint", str(train), str(test)]) == 0
    assert capsys.readouterr().out.startswith("ok: no demonstration of ")
    assert silo_main(["demos", "check-disjoint", str(leaked), str(test)]) == 1
    assert capsys.readouterr().err == f"error: {problem}\n"


def test_count_files_are_the_pools_first_demos(
    push_files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("data").mkdir()
    pool = Path(demo_files.DEMO_COUNT_POOL)
    pool.write_bytes(push_files["pool"].read_bytes())
    Path("data/obstacle-push-train.h5").write_bytes(push_files["train"].read_bytes())
    Path("data/obstacle-push-test.h5").write_bytes(push_files["test"].read_bytes())
    demo_files.make_missing(["data/obstacle-push-train-2.h5"], demos_command=["false"], say=lambda _line: None)
    two = load_demos("data/obstacle-push-train-2.h5")
    assert frames_digest(two) == frames_digest(load_demos(push_files["train"]))
    assert [d.meta["seed"] for d in two] == [d.meta["seed"] for d in load_demos(pool)[:2]]
    pairs = [("data/obstacle-push-train-2.h5", "data/obstacle-push-test.h5")]
    assert demo_files.problems(pairs) == []
    Path("data/obstacle-push-train.h5").write_bytes(push_files["test"].read_bytes())  # not the pool's start
    assert demo_files.problems(pairs) == [
        f"the demo-count pool must start with the default train split: {pool} demo 0 differs from "
        "data/obstacle-push-train.h5 demo 0"
    ]


def test_a_real_sweep_stops_on_sigterm_resumes_records_and_then_skips(tmp_path: Path) -> None:
    """One Pick-and-place cell at 1000 env steps (no gradient updates before 20 episodes), 2+2 demos."""
    from silo.demos.splits import generate_split

    for split in ("train", "test"):
        demos = generate_split("pick-and-place", split, 2)
        seed = split_spec("pick-and-place", split).seed
        save_demos(tmp_path / "data" / f"pick-and-place-{split}.h5", demos, "pick-and-place", split, seed)
    cmd = [sys.executable, "-m", "silo", "experiments", "table1", "--seeds", "0", "--budget", "pick-and-place=1000"]
    cmd += ["--only", "pick-and-place/sequential-*", "--machine", "test host"]
    out = tmp_path / "runs" / "pick-and-place" / "sequential-s0-1k"
    sweep = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    while not list((out / "tb").glob("events.*")) and time.monotonic() < deadline and sweep.poll() is None:
        time.sleep(0.05)
    time.sleep(0.5)  # the training loop has started (its signal handlers are in place)
    sweep.send_signal(signal.SIGTERM)
    first, _ = sweep.communicate(timeout=300)
    assert sweep.returncode == 130, first
    assert "[1/1] start pick-and-place/sequential-s0-1k (1000 env steps, ~" in first
    assert "[1/1] stopped pick-and-place/sequential-s0-1k" in first
    stopped_at = json.loads((out / "checkpoint" / "state.json").read_text())["env_steps"]
    assert 0 < stopped_at < 1000
    second = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "table1: 1 cells: 0 recorded, 1 to resume, 0 to run" in second.stdout
    assert "demo files: 1 train/test pair(s) disjoint" in second.stdout
    assert (
        f"[1/1] start pick-and-place/sequential-s0-1k ({1000 - stopped_at} env steps from {stopped_at}" in second.stdout
    )
    assert "[1/1] done pick-and-place/sequential-s0-1k in " in second.stdout
    summary = tmp_path / "results" / "runs" / "pick-and-place" / "sequential-s0-1k"
    info = json.loads((summary / "info.json").read_text())
    assert info["env_steps"] >= 1000 and info["machine"] == "test host"
    assert f"resumed from its own checkpoint at {stopped_at} env steps" in info["notes"]
    assert info["recreate"].startswith("silo train --task pick-and-place --meta sequential --seed 0 --steps 1000 ")
    assert json.loads((summary / "final_eval.json").read_text())["num_demos"] == 2
    assert (summary / "weights.safetensors").is_file()
    third = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert third.returncode == 0, third.stdout + third.stderr
    assert "table1: 1 cells: 1 recorded, 0 to resume, 0 to run" in third.stdout
    assert "start" not in third.stdout
