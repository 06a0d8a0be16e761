"""The check runs of the scaling model: `services.train.run_distributed` on this machine.

Each run (1, 2 and 4 actors by default, `bench/distributed_speed.py`'s end-to-end run) comes
after a probe of the cores a nice-19 process gets right before it (two spinning processes: the
host is shared) and records the CPU seconds its process tree used; `bench.scaling.model.check`
predicts each with C = min(N + 1, cores), with this machine's core count, the probed cores and
the cores the run used.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


def available_cores(seconds: float = 3.0) -> float:
    """CPU seconds per wall second that two nice-19 spinning processes get together (0..2)."""
    code = f"import time\nt=time.time()+{seconds}\nwhile time.time()<t: pass\nprint(time.process_time())"
    procs = [
        subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(min(2, os.cpu_count() or 1))
    ]
    return round(sum(float(p.communicate()[0]) for p in procs) / seconds, 2)


class TreeCpu:
    """CPU seconds used by this process and all its descendants (Ray's, Redis's, the learner's and
    the actors' processes), sampled from /proc every `period_s` in a thread: each process counts
    with its last sample (a process that ends loses at most `period_s` of its CPU)."""

    def __init__(self, period_s: float = 0.5) -> None:
        self.period_s = period_s
        self.root = os.getpid()
        self.tick = os.sysconf("SC_CLK_TCK")
        self.cpu: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def sample(self) -> None:
        parent: dict[int, int] = {}
        cpu: dict[int, float] = {}
        for name in os.listdir("/proc"):
            if not name.isdigit():
                continue
            try:
                stat = Path(f"/proc/{name}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()
            parent[int(name)] = int(fields[1])
            cpu[int(name)] = (int(fields[11]) + int(fields[12])) / self.tick
        for pid, c in cpu.items():
            p = pid
            while p not in (0, 1, self.root) and p in parent:
                p = parent[p]
            if p == self.root:
                self.cpu[pid] = max(self.cpu.get(pid, 0.0), c)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def __enter__(self) -> TreeCpu:
        self.sample()
        self.start = dict(self.cpu)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sample()

    def used_s(self) -> float:
        return sum(c - self.start.get(pid, 0.0) for pid, c in self.cpu.items())


def check_runs(cfg: Any, tmp: Path, actors: list[int]) -> list[dict[str, Any]]:
    """End-to-end distributed runs (bench/distributed_speed.py's), each after a core probe, with the
    CPU seconds their process tree got (start-up and final evaluation included) per wall second."""
    from bench.distributed_speed import bench_end_to_end

    out = []
    for n in actors:
        cores = available_cores()
        load = os.getloadavg()
        print(f"check: {n} actor(s), {cfg.steps} env steps (nice-19 cores available: {cores}) ...", flush=True)
        errors: list[str] = []
        for _ in range(2):  # Ray's node start gives up after 30 s, which a loaded host can exceed
            t = time.perf_counter()
            try:
                with TreeCpu() as tree:
                    got = bench_end_to_end(cfg, tmp, n)
                break
            except Exception as exc:
                errors.append(f"{type(exc).__name__}: {exc}".splitlines()[0])
                print(f"check with {n} actor(s) failed: {errors[-1]}", flush=True)
                time.sleep(10)
        else:
            out.append({"actors": n, "errors": errors, "available_cores_before": cores})
            continue
        wall = time.perf_counter() - t
        got["failed_attempts"] = errors
        got["tree_cpu_s"] = tree.used_s()
        got["tree_wall_s"] = wall
        got["cores_used"] = tree.used_s() / wall
        got["available_cores_before"] = cores
        got["load_average_before"] = [round(x, 2) for x in load]
        print(json.dumps(got), flush=True)
        out.append(got)
    return out


def run_config(steps: int, train: str, test: str) -> Any:
    """The `TrainConfig` measured: the recorded w=7 runs' learning settings, `steps` env steps."""
    from silo.config import TrainConfig

    runs_cfg = json.loads((ROOT / "results/runs/obstacle-push/learned-w7-s2-dist2-802k/config.json").read_text())
    return TrainConfig(
        task="obstacle-push",
        steps=steps,
        meta_window=int(runs_cfg["meta_window"]),
        updates_per_episode=int(runs_cfg["updates_per_episode"]),
        batch_size=int(runs_cfg["batch_size"]),
        hidden=int(runs_cfg["hidden"]),
        warmup_episodes=4,
        random_action_episodes=0,
        eval_every=10**9,
        eval_num=1,
        checkpoint_every=10**9,
        train_demos=train,
        eval_demos=test,
    )


def check_config(raw: dict[str, Any], tmp: Path) -> Any:
    """The check runs' config of a result file: its steps, its demos' files, 2 evaluation demos."""
    from bench.distributed_speed import demo_files

    train, test, _ = demo_files(tmp)
    steps = int(raw["config"].get("check_steps") or raw["check_runs"][0]["learner_env_steps"])
    return two_eval_demos(run_config(steps, train, test), test, tmp)


def two_eval_demos(cfg: Any, test: str, tmp: Path) -> Any:
    """`cfg` with its final evaluation (not timed) on 2 of the `test` demonstrations, not all of them."""
    from silo.distributed.runtime import load_demo_positions, save_demo_positions

    few = save_demo_positions(tmp / "eval-2.npz", load_demo_positions(test, cfg.task)[:2])
    return dataclasses.replace(cfg, eval_demos=str(few))
