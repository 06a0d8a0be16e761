"""Run the Table 1 experiments: a queue of `silo train` runs, `--parallel` at a time.

Each job is `silo train --task T --meta M --seed S --steps N --out runs/T/M-sS --no-progress`;
when it ends, its summary (config.json, metrics.csv, final_eval.json, the final weights) is copied to
`results/runs/T/M-sS/` so it can be committed while the large run folder stays out of git.
Re-running skips jobs whose summary exists and resumes jobs whose checkpoint exists.

    python scripts/run_experiments.py --steps 60000 --parallel 2 \
        --jobs obstacle-push:learned:0 obstacle-push:sequential:0:30000 obstacle-push:learned:0:60000:dist2

A job `task:meta:seed:steps:distN` runs `silo train --distributed --actors N` into `<meta>-s<seed>-distN`
(one distributed job at a time: they use the default ports).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SUMMARY_FILES = ("config.json", "metrics.csv", "final_eval.json")
WEIGHTS = "weights.safetensors"
DIST_SUMMARY_FILES = ("run.json", "learner_summary.json")
"""Also copied from distributed runs (job `task:meta:seed:steps:distN`, N actors)."""


def command(task: str, meta: str, seed: int, steps: int, out: Path, actors: int = 0) -> list[str]:
    """The `silo train` command of one job; `actors` > 0 runs it distributed (Redis + Ray)."""
    silo = [sys.executable, "-m", "silo"]
    dist = ["--distributed", "--actors", str(actors)] if actors > 0 else []
    if (out / "checkpoint" / "config.json").is_file():
        return [*silo, "train", "--out", str(out), "--resume", "--steps", str(steps), "--no-progress", *dist]
    return [
        *silo,
        "train",
        "--task",
        task,
        "--meta",
        meta,
        "--seed",
        str(seed),
        "--steps",
        str(steps),
        "--out",
        str(out),
        "--no-progress",
        *dist,
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", nargs="*", default=[], help="task:meta:seed[:steps]")
    parser.add_argument(
        "--jobs-file", default=None, help="more jobs, one per line; re-read while running, so jobs can be appended"
    )
    parser.add_argument("--steps", type=int, required=True)
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--runs", default="runs")
    parser.add_argument("--results", default="results/runs")
    parser.add_argument("--after-pids", nargs="*", type=int, default=[], help="runs already going: count them")
    args = parser.parse_args()
    queue: list[tuple[Any, ...]] = []
    seen: set[str] = set()

    def add_jobs(jobs: list[str]) -> None:
        for job in jobs:
            job = job.strip()
            if not job or job.startswith("#") or job in seen:
                continue
            seen.add(job)
            task, meta, seed, *rest = job.split(":")
            steps = int(rest[0]) if rest else args.steps
            actors = int(rest[1].removeprefix("dist")) if len(rest) > 1 else 0
            name = f"{meta}-s{seed}" + (f"-dist{actors}" if actors else "")
            if (Path(args.results) / task / name / "final_eval.json").is_file():
                print(f"skip {task}/{name}: summary exists", flush=True)
                continue
            queue.append(
                (task, meta, int(seed), steps, Path(args.runs) / task / name, Path(args.results) / task / name, actors)
            )

    def read_jobs_file() -> None:
        if args.jobs_file and Path(args.jobs_file).is_file():
            add_jobs(Path(args.jobs_file).read_text().splitlines())

    add_jobs(args.jobs)
    read_jobs_file()
    running: list[tuple[subprocess.Popen[bytes], tuple[Any, ...]]] = []
    others = list(args.after_pids)
    while queue or running or others:
        read_jobs_file()
        others = [pid for pid in others if Path(f"/proc/{pid}").exists()]
        while queue and len(running) + len(others) < args.parallel:
            job = queue.pop(0)
            task, meta, seed, steps, out, _, actors = job
            out.mkdir(parents=True, exist_ok=True)
            log = (out / "train.log").open("ab")
            proc = subprocess.Popen(command(task, meta, seed, steps, out, actors), stdout=log, stderr=subprocess.STDOUT)
            print(f"{time.strftime('%H:%M:%S')} start {task}/{meta}-s{seed} pid {proc.pid}", flush=True)
            running.append((proc, job))
        time.sleep(5)
        for proc, job in list(running):
            if proc.poll() is None:
                continue
            running.remove((proc, job))
            task, meta, seed, _, out, summary, _ = job
            print(f"{time.strftime('%H:%M:%S')} end {task}/{meta}-s{seed} rc {proc.returncode}", flush=True)
            if proc.returncode == 0:
                summary.mkdir(parents=True, exist_ok=True)
                for name in SUMMARY_FILES + DIST_SUMMARY_FILES:
                    if (out / name).is_file():
                        shutil.copy2(out / name, summary / name)
                if (out / "checkpoint" / WEIGHTS).is_file():  # final weights (~0.6 MB), loadable by `silo eval`
                    shutil.copy2(out / "checkpoint" / WEIGHTS, summary / WEIGHTS)


if __name__ == "__main__":
    main()
