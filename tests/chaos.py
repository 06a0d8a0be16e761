"""The chaos test: a distributed training run whose processes are killed (SIGKILL) at random moments.

    python -m tests.chaos --seed 0 --rounds 3       (`make chaos`)

A real run (`python -m services.train`: the embedded redis-server, a local Ray with 2 rollout
actors and the evaluator, the learner process with its meta worker, `learner_processes = 2`) on
the fake point-reaching env (`silo.testing.fakes.PointReachEnv`). Each fault kind (`KINDS`) is
injected `rounds` times, in an order and at moments drawn from `seed`: at env-step marks spread
over the run plus a random delay, the next fault of the order whose kind has a process up (one
restarted after an earlier fault of its kind must be back first; faults of different kinds may
overlap). The run must finish
by itself (exit 0). Then, from Redis itself (its AOF, read by a new server on the run's data
folder):

- every episode the actors had acknowledged is stored exactly once (lost = 0, duplicated = 0);
- the learner's consumption matches: its episode and env-step counters equal the count and the
  env steps of the stored episodes up to its mirror position (`consumed_n`);
- the learner's env-step counter (`p:ctl:learner env_steps`, sampled every 0.2 s through the run)
  and Redis' own (`p:stats env_steps`) never decreased;
- each kill was followed by a restart counted in `p:ctl:restarts` (`silo_restarts_total`).

It prints the faults injected and the figures (acknowledged, stored, lost, duplicated, restarts,
worst recovery time). `run_chaos` is what `tests/test_chaos.py` runs in its short forms.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import redis

from silo.config import TrainConfig
from silo.distributed.redis_server import start_local_redis
from silo.distributed.runtime import save_demo_positions
from silo.testing.fakes import point_demos

ROOT = Path(__file__).resolve().parent.parent
FAKE_ENV = "silo.testing.fakes:PointReachEnv"
KINDS = ("redis", "actor", "learner", "evaluator", "meta_worker")
PREFIX = "silo"
PASSWORD = "chaos-redis-password"
RECOVERY_TIMEOUT_S = 240.0


@dataclass
class Fault:
    kind: str
    target: str
    pid: int
    at_env_steps: int
    t: float
    recovery_s: float | None = None


@dataclass
class ChaosReport:
    seed: int
    faults: list[Fault] = field(default_factory=list)
    exit_code: int | None = None
    acknowledged: int = 0
    stored: int = 0
    lost: int = 0
    duplicated: int = 0
    restarts: dict[str, int] = field(default_factory=dict)
    decreases: list[str] = field(default_factory=list)
    """Every time a sampled env-step counter went down (must stay empty)."""
    consumption: dict[str, int] = field(default_factory=dict)
    samples: int = 0
    wall_s: float = 0.0

    def injected(self) -> dict[str, int]:
        return {k: sum(f.kind == k for f in self.faults) for k in KINDS}

    def worst_recovery_s(self) -> float:
        return max((f.recovery_s or 0.0 for f in self.faults), default=0.0)

    def problems(self, kinds: tuple[str, ...], rounds: int) -> list[str]:
        """What failed (empty: the chaos run passed)."""
        out = []
        if self.exit_code != 0:
            out.append(f"the driver exited with {self.exit_code}")
        for k in kinds:
            if self.injected()[k] < rounds:
                out.append(f"{k}: {self.injected()[k]} faults injected, wanted {rounds}")
            if self.restarts.get(k, 0) < self.injected()[k]:
                out.append(f"{k}: {self.restarts.get(k, 0)} restarts counted for {self.injected()[k]} kills")
        if self.lost or self.duplicated:
            out.append(f"{self.lost} acknowledged episodes lost, {self.duplicated} duplicated")
        if self.acknowledged != self.stored:
            out.append(f"{self.acknowledged} episodes acknowledged but {self.stored} stored")
        c = self.consumption
        if (c.get("learner_episodes"), c.get("learner_env_steps")) != (
            c.get("stored_episodes"),
            c.get("stored_env_steps"),
        ):
            out.append(f"the learner's consumption does not match Redis: {c}")
        out += self.decreases
        return out

    def text(self) -> str:
        lines = [f"chaos run, seed {self.seed}: {len(self.faults)} faults injected in {self.wall_s:.0f} s"]
        for f in self.faults:
            rec = f"{f.recovery_s:.1f} s" if f.recovery_s is not None else "not observed (run over)"
            lines.append(
                f"  {f.t:7.1f} s  kill -9 {f.kind:<11} {f.target:<10} pid {f.pid:<7} "
                f"at {f.at_env_steps:>6} env steps, recovered in {rec}"
            )
        lines.append(f"faults per kind: {self.injected()}")
        lines.append(
            f"acknowledged {self.acknowledged}, stored {self.stored}, lost {self.lost}, duplicated {self.duplicated}"
        )
        lines.append(f"restarts (p:ctl:restarts): {self.restarts}")
        lines.append(f"learner consumption vs Redis: {self.consumption}")
        lines.append(f"env-step counter samples: {self.samples}, decreases: {len(self.decreases)}")
        lines.append(f"worst recovery time: {self.worst_recovery_s():.1f} s; driver exit code: {self.exit_code}")
        return "\n".join(lines)


def chaos_config(train: Path, test: Path, steps: int) -> TrainConfig:
    """A small run on the fake env with the learner's meta steps in a child process."""
    return TrainConfig(
        steps=steps,
        updates_per_episode=5,
        batch_size=32,
        hidden=32,
        warmup_episodes=4,
        random_action_episodes=4,
        eval_every=max(250, steps // 6),
        eval_num=2,
        checkpoint_every=10**9,  # only the wall-clock cadence: a learner kill costs what it bounds
        checkpoint_every_s=10.0,
        learner_processes=2,
        train_demos=str(train),
        eval_demos=str(test),
    )


def _flags(cfg: TrainConfig) -> list[str]:
    out: list[str] = []
    for k, v in cfg.to_dict().items():
        out += ["--" + k.replace("_", "-"), str(v)]
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except (OSError, ProcessLookupError):
        return False


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def _read_int(path: Path) -> int | None:
    try:
        return int(path.read_text().strip())
    except (OSError, ValueError):
        return None


class Run:
    """The driver process of one chaos run and read access to its Redis."""

    def __init__(self, out: Path, cfg: TrainConfig, actors: int, log: Path) -> None:
        self.out, self.cfg, self.actors = out, cfg, actors
        env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
        env.update(PYTHONPATH=str(ROOT), SILO_REDIS_PASSWORD=PASSWORD, SILO_GRPC_TOKEN="chaos-grpc-token")
        args = [*_flags(cfg), "--out", str(out), "--actors", str(actors), "--metrics-port", "0", "--grpc-port", "0"]
        args += ["--env-factory", FAKE_ENV, "--no-progress", "--learner-restarts", "1000"]
        self._log = log.open("ab")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.train", *args],
            cwd=ROOT,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.r: redis.Redis | None = None

    def client(self) -> redis.Redis:
        """A no-retry client of the run's Redis (its port from the config file the driver wrote)."""
        if self.r is None:
            confs = list((self.out / "redis").glob("redis-*.conf"))
            if not confs:
                raise FileNotFoundError("no redis config yet")
            port = int(confs[0].stem.split("-")[1])
            self.r = redis.Redis(port=port, password=PASSWORD, socket_timeout=2, socket_connect_timeout=2)
        return self.r

    def hget_int(self, key: str, name: str) -> int | None:
        try:
            v = self.client().hget(key, name)
        except (redis.RedisError, FileNotFoundError):
            return None
        return None if v is None else int(float(v))

    def env_steps(self) -> int:
        return self.hget_int(f"{PREFIX}:ctl:learner", "env_steps") or 0

    def pid_of(self, role: str) -> int | None:
        return self.hget_int(f"{PREFIX}:ctl:pids", role)

    def meta_workers(self) -> set[int]:
        learner = _read_int(self.out / "learner.pid")
        out = set()
        for d in Path("/proc").glob("[0-9]*"):
            with contextlib.suppress(OSError, ValueError):
                stat = (d / "stat").read_text()
                ppid = int(stat.rsplit(")", 1)[1].split()[1])
                if ppid == learner and b"silo.meta_worker" in _cmdline(int(d.name)) and _alive(int(d.name)):
                    out.add(int(d.name))
        return out

    def finished(self) -> bool:
        return self.proc.poll() is not None

    def stop(self) -> None:
        """Stop the driver's whole session (only when the run failed; a passing run exits by itself)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(90)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(10)
        for pidfile in (self.out / "learner.pid", self.out / "redis" / "redis.pid"):
            pid = _read_int(pidfile)
            if pid is not None and _alive(pid) and pid != os.getpid():
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        if self.r is not None:
            self.r.close()
        self._log.close()


class Sampler(threading.Thread):
    """Samples the learner's and Redis' env-step counters every 0.2 s; records every decrease."""

    def __init__(self, run: Run, report: ChaosReport, t0: float) -> None:
        super().__init__(daemon=True, name="chaos-sampler")
        self.run_, self.report, self.t0 = run, report, t0
        self.done = threading.Event()

    def run(self) -> None:
        last = {"learner": 0, "redis": 0}
        keys = {"learner": (f"{PREFIX}:ctl:learner", "env_steps"), "redis": (f"{PREFIX}:stats", "env_steps")}
        while not self.done.wait(0.2):
            for name, (key, fld) in keys.items():
                v = self.run_.hget_int(key, fld)
                if v is None:
                    continue
                self.report.samples += 1
                if v < last[name]:
                    self.report.decreases.append(
                        f"{name} env-step counter went {last[name]} -> {v} at {time.monotonic() - self.t0:.1f} s"
                    )
                last[name] = max(last[name], v)


def _wait(what: str, ok: Callable[[], bool], run: Run, timeout_s: float) -> bool:
    """Poll `ok` until True (True), the run ends (False) or `timeout_s` (TimeoutError)."""
    deadline = time.monotonic() + timeout_s
    while True:
        with contextlib.suppress(Exception):
            if ok():
                return True
        if run.finished():
            return False
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.1)


def _target(kind: str, run: Run, actor: int) -> tuple[str, int, Callable[[], bool]] | None:
    """(name, pid, recovered()) of the process of `kind` to kill now (`actor`: which rollout actor);
    None if none is up yet."""
    if kind == "redis":
        pid = _read_int(run.out / "redis" / "redis.pid")
        if pid is None or b"redis-server" not in _cmdline(pid):
            return None

        def redis_back() -> bool:
            new = _read_int(run.out / "redis" / "redis.pid")
            return new is not None and new != pid and bool(run.client().ping())

        return "server", pid, redis_back
    if kind == "learner":
        pid = _read_int(run.out / "learner.pid")
        if (
            pid is None
            or b"services.learner" not in _cmdline(pid)
            or run.hget_int(f"{PREFIX}:ctl:learner", "pid") != pid
        ):
            return None
        return "learner", pid, lambda: (run.hget_int(f"{PREFIX}:ctl:learner", "pid") or pid) != pid
    if kind == "meta_worker":
        workers = sorted(run.meta_workers())
        if not workers:
            return None
        pid = workers[0]
        return "worker", pid, lambda: bool(run.meta_workers() - {pid})
    role = "evaluator" if kind == "evaluator" else f"actor-{actor}"
    pid = run.pid_of(role)
    if pid is None or not _alive(pid) or pid == os.getpid() or b"ray" not in _cmdline(pid).lower():
        return None
    return role, pid, lambda: (run.pid_of(role) or pid) != pid  # a new process has come up in its place


def _watch_recovery(fault: Fault, recovered: Callable[[], bool], run: Run, t: float) -> None:
    with contextlib.suppress(TimeoutError):
        if _wait(f"the {fault.kind} to recover", recovered, run, RECOVERY_TIMEOUT_S):
            fault.recovery_s = time.monotonic() - t
            print(f"[chaos]            {fault.kind} {fault.target} recovered in {fault.recovery_s:.1f} s", flush=True)


def inject(
    run: Run, report: ChaosReport, plan: list[tuple[str, int]], rng: random.Random, t0: float
) -> list[threading.Thread]:
    """Inject the faults of `plan` ((kind, env-step mark)): at each mark (plus a random delay) the
    first fault still to come whose kind has a process up (a process restarted after an earlier
    fault of its kind must be back first: the same kind is never killed while it restarts);
    returns the threads that time each recovery."""
    watchers: list[threading.Thread] = []
    kinds = [k for k, _ in plan]
    for _, mark in plan:
        if not _wait(f"{mark} env steps", lambda m=mark: run.env_steps() >= m, run, 900):  # type: ignore[misc]
            break
        delay_s, actor = rng.uniform(0.0, 1.5), rng.randrange(run.actors)
        time.sleep(delay_s)
        found: list[tuple[str, tuple[str, int, Callable[[], bool]]]] = []

        def up(a: int = actor, found: list[tuple[str, tuple[str, int, Callable[[], bool]]]] = found) -> bool:
            for k in kinds:
                t = _target(k, run, a)
                if t is not None:
                    found.append((k, t))
                    return True
            return False

        if not _wait("a process to kill", up, run, 2 * RECOVERY_TIMEOUT_S):
            break
        kind, (name, pid, recovered) = found[-1]
        kinds.remove(kind)
        at = run.env_steps()
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        t = time.monotonic()
        fault = Fault(kind, name, pid, at, t - t0)
        report.faults.append(fault)
        print(f"[chaos] {t - t0:7.1f} s  kill -9 {kind} {name} (pid {pid}) at {at} env steps", flush=True)
        w = threading.Thread(target=_watch_recovery, args=(fault, recovered, run, t), daemon=True)
        w.start()
        watchers.append(w)
    return watchers


def check_redis(out: Path, report: ChaosReport) -> None:
    """The figures from the run's Redis data (a new server on its folder replays the AOF)."""
    run_json = json.loads((out / "run.json").read_text())
    acked = {int(a["index"]): int(a["seq"]) for a in run_json["actors"]}
    server = start_local_redis(dir=out / "redis", password=PASSWORD)
    try:
        r = server.client(socket_timeout=30)
        seqs: dict[int, list[int]] = {}
        env_by_n: dict[int, int] = {}
        for _, f in r.xrange(f"{PREFIX}:episodes", "-", "+"):  # type: ignore[union-attr]
            seqs.setdefault(int(f[b"actor"]), []).append(int(f[b"seq"]))
            env_by_n[int(f[b"n"])] = int(f[b"env_steps"])
        progress = {k.decode(): float(v) for k, v in r.hgetall(f"{PREFIX}:ctl:learner").items()}  # type: ignore[union-attr]
        report.restarts = {k.decode(): int(v) for k, v in r.hgetall(f"{PREFIX}:ctl:restarts").items()}  # type: ignore[union-attr]
        stats = {k.decode(): int(v) for k, v in r.hgetall(f"{PREFIX}:stats").items()}  # type: ignore[union-attr]
        r.close()
    finally:
        server.stop()
    report.acknowledged = sum(acked.values())
    report.stored = sum(len(v) for v in seqs.values())
    report.lost = sum(len(set(range(n)) - set(seqs.get(a, []))) for a, n in acked.items())
    report.duplicated = sum(len(v) - len(set(v)) for v in seqs.values())
    if stats.get("trimmed", 0):
        report.decreases.append(f"{stats['trimmed']} episodes trimmed: the figures need a replay that holds them all")
    consumed = int(progress.get("consumed_n", 0))
    report.consumption = {
        "consumed_n": consumed,
        "learner_episodes": int(progress.get("episodes", 0)),
        "stored_episodes": sum(1 for n in env_by_n if n <= consumed),
        "learner_env_steps": int(progress.get("env_steps", 0)),
        "stored_env_steps": sum(s for n, s in env_by_n.items() if n <= consumed),
    }


def run_chaos(
    workdir: Path,
    seed: int = 0,
    rounds: int = 3,
    kinds: tuple[str, ...] = KINDS,
    steps: int | None = None,
    actors: int = 2,
    cfg_changes: dict[str, Any] | None = None,
    timeout_s: float = 1800.0,
) -> ChaosReport:
    """One chaos run in `workdir` (see the module docstring); the report (check `problems`)."""
    import dataclasses

    rng = random.Random(seed)
    plan_kinds = [k for k in kinds for _ in range(rounds)]
    rng.shuffle(plan_kinds)
    steps = steps or 3000 + 1500 * len(plan_kinds)
    marks = [int(steps * (0.08 + 0.72 * (i + rng.random() * 0.5) / len(plan_kinds))) for i in range(len(plan_kinds))]
    workdir.mkdir(parents=True, exist_ok=True)
    train = save_demo_positions(workdir / "train.npz", point_demos(5, 0))
    test = save_demo_positions(workdir / "test.npz", point_demos(3, 1))
    cfg = dataclasses.replace(chaos_config(train, test, steps), **(cfg_changes or {}))
    out = workdir / "run"
    report = ChaosReport(seed)
    t0 = time.monotonic()
    run = Run(out, cfg, actors, workdir / "driver.log")
    sampler = Sampler(run, report, t0)
    sampler.start()
    try:
        watchers = inject(run, report, list(zip(plan_kinds, marks, strict=True)), rng, t0)
        try:
            report.exit_code = run.proc.wait(max(10.0, timeout_s - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            report.exit_code = None
        for w in watchers:
            w.join(5)
    finally:
        sampler.done.set()
        sampler.join(5)
        run.stop()
    report.wall_s = time.monotonic() - t0
    left = [p for p in (_read_int(out / "redis" / "redis.pid"),) if p is not None and _alive(p)]
    if left:
        report.decreases.append(f"a redis-server (pid {left[0]}) outlived the driver")
    if report.exit_code == 0:
        check_redis(out, report)
    return report


def driver_log_tail(workdir: Path, n: int = 60) -> str:
    with contextlib.suppress(OSError):
        return "\n".join((workdir / "driver.log").read_text(errors="replace").splitlines()[-n:])
    return "(no log)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.chaos", description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rounds", type=int, default=3, help="faults of each kind (default: 3)")
    p.add_argument("--steps", type=int, default=None, help="the run's env steps (default: by the faults)")
    p.add_argument("--workdir", default=None, help="default: a temporary folder, removed after a pass")
    args = p.parse_args(argv)
    tmp = None if args.workdir else tempfile.TemporaryDirectory(prefix="silo-chaos-")
    workdir = Path(args.workdir or tmp.name)  # type: ignore[union-attr]
    report = run_chaos(workdir, args.seed, args.rounds, steps=args.steps)
    print(report.text())
    problems = report.problems(KINDS, args.rounds)
    if problems:
        print("CHAOS FAILED:\n  " + "\n  ".join(problems))
        print(driver_log_tail(workdir))
        return 1
    print("CHAOS PASSED")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
