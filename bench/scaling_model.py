"""Scaling model of the distributed runner: env steps/s with N actors and one learner, from measured parts.

Measured here, in CPU seconds (`time.thread_time` / `time.process_time`, and redis-server's own
`INFO cpu`), so that the figures hold on a loaded host:

(a) one `RolloutWorker` (services/actor.py, in this process, with a real redis-server and the
    weights served over gRPC): CPU seconds per env step, split into env.step/reset, policy
    inference (low-level `act` + meta `select`) and the rest (episode encoding and the Redis
    insert, the weight fetch and load of every episode, rollout bookkeeping);
(b) the learner: CPU seconds per gradient step of `SiloAgent.update` (sample + HER + SAC + meta
    double DQN, chunks of `update_chunk` = 10 as the distributed learner calls it), and per
    consumed episode: the Redis mirror (XREAD + HGETALL + decode + validate + replay add +
    `note_episode`), one publish (`PolicyPublisher.publish`: inference weights to safetensors)
    and one GetWeights served (client and server in this process: an upper bound);
(c) Redis: bytes per stored 50-step episode (encoded fields, `MEMORY USAGE` of its hash, the
    stream entry, `INFO memory` growth, AOF growth), redis-server CPU per insert and per mirrored
    episode, the insert rate of `--clients` writers with `appendfsync always` (the runs' setting);
    bytes per weight fetch (the served safetensors blob and the whole gRPC message);
(d) the replay ratio: `updates_per_episode` gradient steps per episode, enforced by the learner's
    `SampleToInsertRatio` (samples_per_insert = updates_per_episode, error buffer the same) with
    the actors held back by `max_lead` = max(8, 4 N) unconsumed episodes: the learner never runs
    ahead of the episodes nor the actors far ahead of the learner, so the run's rate is the
    slower of the two sides.

The model (`predict`): with a = actor CPU s per env step, L = learner CPU s per env step
(u gradient steps per env step times the update cost, plus the per-episode cost / T steps per
episode), r = redis-server CPU s per env step,

    env steps/s = min(N / a,                         actors, one core each
                      1 / L,                         learner, one core (learner_processes = 1)
                      T * redis episodes/s,          Redis: its CPU and its fsync-bound insert rate
                      link bytes/s / bytes per step, the learner's and Redis's network link
                      C / (a + L + r))               C cores shared by all of them (when given)

The table for N = 1 ... 128 assumes one core per actor, one for the learner and one for Redis
(no shared term) and a 10 Gbit/s link; the check runs `services.train.run_distributed` with 1, 2
and 4 actors on this machine and predicts them with C = min(N + 1, cores), both with this
machine's core count and with the cores a nice-19 process gets right before each run (measured
by two spinning processes: the host is shared). The time to 0.80 success on Obstacle push is the
env steps at which the recorded runs (results/runs/obstacle-push/*/metrics.csv) first reached it,
divided by the predicted env steps/s.

    python bench/scaling_model.py [--episodes 20] [--check-steps 1500] [--check-actors 1 2 4]

Writes bench/results/scaling_model.json and prints the tables.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

LINK_BYTES_PER_S = 10e9 / 8
"""The assumed network link of the learner / Redis host: 10 Gbit/s."""
TABLE_ACTORS = (1, 2, 4, 8, 32, 128)
TARGET_SUCCESS = 0.8
FALLBACK_SUCCESS = 0.7


# -- the model ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Parts:
    """The measured parts of the model (units in the names; "step" = one env step)."""

    actor_cpu_s_per_step: float
    learner_cpu_s_per_update: float
    learner_cpu_s_per_episode: float
    """Mirror + publish + one weight fetch served, per consumed episode."""
    updates_per_step: float
    steps_per_episode: float
    redis_cpu_s_per_episode: float
    """redis-server CPU of one insert plus one mirror read."""
    redis_episodes_per_s: float
    """Measured insert rate (appendfsync always, several clients): a lower bound of Redis's."""
    weight_fetch_bytes: float
    episode_bytes: float
    link_bytes_per_s: float = LINK_BYTES_PER_S

    @property
    def learner_cpu_s_per_step(self) -> float:
        return (
            self.updates_per_step * self.learner_cpu_s_per_update
            + self.learner_cpu_s_per_episode / self.steps_per_episode
        )

    @property
    def redis_cpu_s_per_step(self) -> float:
        return self.redis_cpu_s_per_episode / self.steps_per_episode

    @property
    def link_bytes_per_step(self) -> float:
        """Weights out (one fetch per episode: the learner publishes once per `updates_per_episode`
        gradient steps, i.e. per consumed episode, and each actor fetches at most once per own
        episode) plus each episode twice (actor -> Redis, Redis -> learner)."""
        return (self.weight_fetch_bytes + 2 * self.episode_bytes) / self.steps_per_episode


def predict(parts: Parts, actors: int, cores: float | None = None, without: tuple[str, ...] = ()) -> dict[str, Any]:
    """Env steps/s of `actors` actors and one learner, each limit's value and the bottleneck.

    cores: None: every process has a core of its own (and Redis one); a number: all of them
    (actors, learner, Redis) share that many cores, besides each being at most one core.
    without: limits left out (e.g. ("learner",): what would bound the run if the learner kept up).
    """
    if actors < 1:
        raise ValueError(f"actors must be >= 1, not {actors}")
    limits = {
        "actors": actors / parts.actor_cpu_s_per_step,
        "learner": 1.0 / parts.learner_cpu_s_per_step,
        "redis": parts.steps_per_episode * min(1.0 / parts.redis_cpu_s_per_episode, parts.redis_episodes_per_s),
        "network": parts.link_bytes_per_s / parts.link_bytes_per_step,
    }
    if cores is not None:
        if cores <= 0:
            raise ValueError(f"cores must be > 0, not {cores}")
        demand = parts.actor_cpu_s_per_step + parts.learner_cpu_s_per_step + parts.redis_cpu_s_per_step
        limits["shared cores"] = cores / demand
    for name in without:
        limits.pop(name)
    bottleneck = min(limits, key=lambda k: limits[k])
    return {
        "actors": actors,
        "cores": cores,
        "env_steps_per_s": limits[bottleneck],
        "bottleneck": bottleneck,
        "limits": limits,
    }


def crossover(parts: Parts, part: str, without: tuple[str, ...] = (), max_actors: int = 1 << 20) -> int | None:
    """The fewest actors at which `part` ("learner", "redis", "network") is the bottleneck (own
    cores; `without` as in `predict`); None if it is not by `max_actors`."""

    def is_it(n: int) -> bool:
        return bool(predict(parts, n, without=without)["bottleneck"] == part)

    n = 1
    while n <= max_actors:
        if is_it(n):
            lo, hi = max(1, n // 2), n
            while lo < hi:
                mid = (lo + hi) // 2
                if is_it(mid):
                    hi = mid
                else:
                    lo = mid + 1
            return lo
        n *= 2
    return None


def hours(steps: float, steps_per_s: float) -> float:
    return steps / steps_per_s / 3600.0


# -- recorded runs ------------------------------------------------------------------------------
def first_reached(metrics: Path, threshold: float) -> int | None:
    """Env steps of the first evaluation row with success_rate >= threshold (None if never)."""
    with metrics.open() as f:
        for row in csv.DictReader(f):
            v = row.get("success_rate") or ""
            if v and float(v) >= threshold:
                return int(row["env_steps"])
    return None


def steps_to_success(runs: Path) -> dict[str, Any]:
    """Per (meta, meta_window, seed): the fewest env steps at which a run first reached 0.80 and 0.70.

    A warm-started run (`info.json` `warm_started_from`) counts the env steps of the run it started
    from too (its weights were trained for them; its replay and schedule start over)."""

    def offset(folder: Path) -> int:
        info = json.loads((folder / "info.json").read_text()) if (folder / "info.json").is_file() else {}
        src = info.get("warm_started_from")
        if not src:
            return 0
        return int(json.loads((folder.parent / src / "config.json").read_text())["steps"]) + offset(folder.parent / src)

    lineages: dict[str, dict[str, Any]] = {}
    for metrics in sorted(runs.glob("*/metrics.csv")):
        folder = metrics.parent
        cfg = json.loads((folder / "config.json").read_text())
        if cfg.get("meta") != "learned":
            continue
        key = f"learned w={cfg.get('meta_window')} seed {cfg.get('seed')}"
        off = offset(folder)
        e = lineages.setdefault(key, {"runs": [], "meta_window": cfg.get("meta_window")})
        e["runs"].append(folder.name)
        for thr, name in ((TARGET_SUCCESS, "steps_to_0.80"), (FALLBACK_SUCCESS, "steps_to_0.70")):
            got = first_reached(metrics, thr)
            if got is not None and (e.get(name) is None or got + off < e[name]):
                e[name] = got + off
    return lineages


def success_target(lineages: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The env steps the prediction uses: the median over lineages that reached 0.80, else over 0.70."""
    for name, thr in (("steps_to_0.80", TARGET_SUCCESS), ("steps_to_0.70", FALLBACK_SUCCESS)):
        got = [e[name] for e in lineages.values() if e.get(name) is not None]
        if got:
            return {
                "success": thr,
                "env_steps": int(statistics.median(got)),
                "from": sorted(k for k, e in lineages.items() if e.get(name) is not None),
                "not_reached": sorted(k for k, e in lineages.items() if e.get(name) is None),
            }
    raise ValueError("no recorded run reached 0.70")


# -- measuring ------------------------------------------------------------------------------
class CpuEnv:
    """Env proxy adding the thread CPU seconds of every reset / step to `seconds`."""

    def __init__(self, env: Any) -> None:
        self.env, self.seconds = env, 0.0

    def reset(self, **kwargs: Any) -> Any:
        t = time.thread_time()
        try:
            return self.env.reset(**kwargs)
        finally:
            self.seconds += time.thread_time() - t

    def step(self, action: Any) -> Any:
        t = time.thread_time()
        try:
            return self.env.step(action)
        finally:
            self.seconds += time.thread_time() - t

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)


class CpuPolicy:
    """Policy proxy (`act` / `select`) adding their thread CPU seconds to `seconds`."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.seconds = policy, 0.0

    def act(self, *args: Any) -> Any:
        t = time.thread_time()
        try:
            return self.policy.act(*args)
        finally:
            self.seconds += time.thread_time() - t

    def select(self, *args: Any) -> Any:
        t = time.thread_time()
        try:
            return self.policy.select(*args)
        finally:
            self.seconds += time.thread_time() - t

    def __getattr__(self, name: str) -> Any:
        return getattr(self.policy, name)


def redis_cpu_s(client: Any) -> float:
    info = client.info("cpu")
    return float(info["used_cpu_user"]) + float(info["used_cpu_sys"])


def available_cores(seconds: float = 3.0) -> float:
    """CPU seconds per wall second that two nice-19 spinning processes get together (0..2)."""
    code = f"import time\nt=time.time()+{seconds}\nwhile time.time()<t: pass\nprint(time.process_time())"
    procs = [
        subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
        for _ in range(min(2, os.cpu_count() or 1))
    ]
    return round(sum(float(p.communicate()[0]) for p in procs) / seconds, 2)


def measure_parts(cfg: Any, tmp: Path, episodes: int, clients: int, copies: int) -> dict[str, Any]:
    """(a), (b), (c): the actor, the learner and Redis, measured in this process (see the docstring)."""
    import torch

    from services.actor import RolloutWorker
    from services.learner.publishing import PolicyPublisher
    from silo.agent import SiloAgent
    from silo.distributed.redis_server import start_local_redis
    from silo.distributed.replay_redis import RedisReplayMirror
    from silo.distributed.runtime import control_tensors
    from silo.distributed.weights_client import WeightClient
    from silo.distributed.weights_service import WeightPublisher, serve_weights
    from silo.envs import make_task
    from silo.wire import decode_episode

    torch.set_num_threads(cfg.torch_threads)
    redis_proc = start_local_redis(dir=tmp / "redis", password="bench", appendfsync="always")
    r = redis_proc.client()
    env = make_task(cfg.task)
    # the learner's replay sized for what is mirrored here (sampling cost does not depend on it)
    learner = SiloAgent.for_env(dataclasses.replace(cfg, replay_episodes=5000), env)
    pub = WeightPublisher(config_json=json.dumps(cfg.to_dict()))

    def publish() -> None:
        w = learner.inference_weights()
        w.update(control_tensors(0.5, False, 100))  # policy actions (not random): inference counts
        pub.publish(w, 0)

    publish()
    server, port = serve_weights(pub, token="")
    worker = RolloutWorker(cfg.to_dict(), 0, f"127.0.0.1:{port}", redis_proc.url, "", -1, redis_password="bench")
    out: dict[str, Any] = {}
    try:
        worker.run(max_episodes=1)  # warm-up: first weights, first insert, first contacts
        worker.env.env = cpu_env = CpuEnv(worker.env.env)
        worker.low.policy = cpu_low = CpuPolicy(worker.low.policy)
        worker.meta.policy = cpu_meta = CpuPolicy(worker.meta.policy)
        steps0, fetch0 = worker.env_steps, worker.sub.fetches
        used_mem0 = int(r.info("memory")["used_memory"])
        aof0 = aof_bytes(tmp / "redis")
        redis0 = redis_cpu_s(r)
        cpu = 0.0
        for _ in range(episodes):
            publish()  # as the learner does once per consumed episode: every episode fetches
            worker.sub.wait_for_version(pub.version, 2.0)
            t = time.process_time()
            worker.run(max_episodes=1)
            cpu += time.process_time() - t
        steps = worker.env_steps - steps0
        redis_insert_cpu = redis_cpu_s(r) - redis0
        env_s, inf_s = cpu_env.seconds, cpu_low.seconds + cpu_meta.seconds
        out["actor"] = {
            "episodes": episodes,
            "env_steps": steps,
            "weight_fetches": worker.sub.fetches - fetch0,
            "cpu_s_per_step": cpu / steps,
            "env_cpu_s_per_step": env_s / steps,
            "policy_cpu_s_per_step": inf_s / steps,
            "rest_cpu_s_per_step": (cpu - env_s - inf_s) / steps,
            "note": "process CPU of RolloutWorker.run (its gRPC watch thread and this process's weight "
            "server threads included); env and policy: thread CPU of env.step/reset and act/select",
        }
        keys = [k for k in r.scan_iter(match="silo:ep:0:*", count=1000)]
        hashes = [r.memory_usage(k, samples=0) or 0 for k in keys]  # every field, not an estimate
        fields = [sum(r.hstrlen(k, f) for f in r.hkeys(k)) for k in keys]
        stored = int(r.xlen("silo:episodes"))
        out["redis_bytes_per_episode"] = {
            "episodes_stored": stored,
            "encoded_fields": statistics.mean(fields),
            "hash_memory_usage": statistics.mean(hashes),
            "stream_entry_memory_usage": (r.memory_usage("silo:episodes", samples=0) or 0) / stored,
            "used_memory_growth": (int(r.info("memory")["used_memory"]) - used_mem0) / episodes,
            "aof_growth": (aof_bytes(tmp / "redis") - aof0) / episodes,
            "steps_per_episode": steps / episodes,
        }
        # insert throughput and redis CPU: copies of the real encoded episodes under other actor ids
        recs = [decode_episode(cast(dict[bytes | str, bytes], r.hgetall(k))) for k in keys]
        out["redis_insert"] = insert_rates(redis_proc, recs, clients, copies)
        out["redis_insert"]["cpu_s_per_insert_actor_path"] = redis_insert_cpu / episodes
        # learner: mirror everything stored into its replays
        mirror = RedisReplayMirror(
            client=redis_proc.client(),
            low_replay=learner.low_replay,
            meta_replay=learner.meta_replay,
            on_episode=lambda rec: learner.note_episode(rec.low, rec.meta, rec.env_steps),
        )
        red0, t = redis_cpu_s(r), time.thread_time()
        n = mirror.sync()
        mirror_cpu, mirror_redis = time.thread_time() - t, redis_cpu_s(r) - red0
        pol = PolicyPublisher(json.dumps(cfg.to_dict()), 0, max(1, cfg.updates_per_episode))
        t = time.thread_time()
        for _ in range(20):
            pol.publish(learner)
        publish_cpu = (time.thread_time() - t) / 20
        snap = pol.weights.snapshot()
        assert snap is not None
        pol.close()
        client = WeightClient(f"127.0.0.1:{port}", token="")
        client.fetch()
        tw, tp = time.perf_counter(), time.process_time()
        for _ in range(20):
            got = client.fetch()
        fetch_cpu, fetch_wall = (time.process_time() - tp) / 20, (time.perf_counter() - tw) / 20
        client.close()
        learner.update(10)  # warm-up
        t = time.thread_time()
        rounds = 10
        for _ in range(rounds):
            learner.update(10)
        update_cpu = (time.thread_time() - t) / (10 * rounds)
        out["learner"] = {
            "mirrored_episodes": n,
            "mirror_cpu_s_per_episode": mirror_cpu / n,
            "publish_cpu_s": publish_cpu,
            "weight_fetch_cpu_s_both_sides": fetch_cpu,
            "weight_fetch_wall_s_loopback": fetch_wall,
            "cpu_s_per_episode": mirror_cpu / n + publish_cpu + fetch_cpu,
            "cpu_s_per_update": update_cpu,
            "updates_timed": 10 * rounds,
            "update_chunk": 10,
        }
        out["redis_insert"]["cpu_s_per_mirrored_episode"] = mirror_redis / n
        out["weights"] = {
            "safetensors_bytes": got.payload_bytes,
            "grpc_message_bytes": len(snap.response),
            "tensors": len(got.weights),
        }
    finally:
        worker.close()
        server.stop(None)
        pub.close()
        env.close()
        learner.close()
        r.close()
        redis_proc.stop()
    return out


def aof_bytes(redis_dir: Path) -> int:
    return sum(p.stat().st_size for p in redis_dir.rglob("*.aof*") if p.is_file())


def insert_rates(redis_proc: Any, recs: list[Any], clients: int, copies: int) -> dict[str, Any]:
    """Inserts of `copies` real episodes: one writer, then `clients` writers in threads."""
    from silo.distributed.replay_redis import RedisReplayWriter
    from silo.wire import EpisodeRecord

    r = redis_proc.client()

    def batch(actor: int, n: int) -> list[Any]:
        return [
            EpisodeRecord(
                actor_id=actor,
                seq=i,
                low=recs[i % len(recs)].low,
                meta=recs[i % len(recs)].meta,
                env_steps=recs[i % len(recs)].env_steps,
                policy_version=1,
            )
            for i in range(n)
        ]

    w = RedisReplayWriter(redis_proc.url, "bench", capacity_episodes=10**6)
    one = batch(1000, copies)
    c0, t = redis_cpu_s(r), time.perf_counter()
    for rec in one:
        w.insert(rec)
    wall1, cpu1 = time.perf_counter() - t, redis_cpu_s(r) - c0
    w.close()
    writers = [RedisReplayWriter(redis_proc.url, "bench", capacity_episodes=10**6) for _ in range(clients)]
    per = max(1, copies // clients)
    jobs = [batch(2000 + i, per) for i in range(clients)]
    threads = [
        threading.Thread(target=lambda w=w, j=j: [w.insert(x) for x in j]) for w, j in zip(writers, jobs, strict=True)
    ]
    t = time.perf_counter()
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    wall_k = time.perf_counter() - t
    for w in writers:
        w.close()
    r.close()
    return {
        "appendfsync": "always",
        "one_client_episodes_per_s": copies / wall1,
        "cpu_s_per_insert": cpu1 / copies,
        "clients": clients,
        "clients_episodes_per_s": per * clients / wall_k,
    }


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


def run_updates_per_step(steps: int, updates_per_episode: int, warmup: int, steps_per_episode: float) -> float:
    """Gradient steps per env step of a run of `steps` env steps (the limiter's exact count after warm-up)."""
    episodes = math.ceil(steps / steps_per_episode)
    updates = updates_per_episode * max(0, episodes - max(1, warmup) + 1)
    return float(updates / (episodes * steps_per_episode))


RAW_KEYS = ("task", "demos", "config", "machine", "measured", "check_runs")
"""What `measure` returns and `model` reads."""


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


def measure(args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    """The measured figures (the parts and the check runs), before any modelling."""
    from bench.distributed_speed import demo_files

    train, test, demos = demo_files(tmp)
    cfg = run_config(args.check_steps, train, test)
    load0 = os.getloadavg()
    print(f"measuring the parts ({args.episodes} actor episodes) ...", flush=True)
    m = measure_parts(cfg, tmp, args.episodes, args.clients, args.copies)
    print(json.dumps(m, indent=2, default=float), flush=True)
    runs = check_runs(two_eval_demos(cfg, test, tmp), tmp, args.check_actors) if args.check_actors else []
    keys = ("meta_window", "updates_per_episode", "batch_size", "hidden", "torch_threads", "learner_processes")
    return {
        "task": cfg.task,
        "demos": demos,
        "config": {k: getattr(cfg, k) for k in keys}
        | {"check_steps": cfg.steps, "check_warmup_episodes": cfg.warmup_episodes},
        "machine": {
            "cpus": os.cpu_count() or 1,
            "python": platform.python_version(),
            "load_average_start": [round(x, 2) for x in load0],
            "load_average_end": [round(x, 2) for x in os.getloadavg()],
            "niceness": os.nice(0),
        },
        "measured": m,
        "check_runs": runs,
    }


def parts_of(m: dict[str, Any], updates_per_episode: int) -> Parts:
    spe = m["redis_bytes_per_episode"]["steps_per_episode"]
    ins = m["redis_insert"]
    return Parts(
        actor_cpu_s_per_step=m["actor"]["cpu_s_per_step"],
        learner_cpu_s_per_update=m["learner"]["cpu_s_per_update"],
        learner_cpu_s_per_episode=m["learner"]["cpu_s_per_episode"],
        updates_per_step=updates_per_episode / spe,
        steps_per_episode=spe,
        redis_cpu_s_per_episode=ins["cpu_s_per_insert"] + ins["cpu_s_per_mirrored_episode"],
        redis_episodes_per_s=max(ins["one_client_episodes_per_s"], ins["clients_episodes_per_s"]),
        weight_fetch_bytes=float(m["weights"]["grpc_message_bytes"]),
        episode_bytes=float(m["redis_bytes_per_episode"]["encoded_fields"]),
    )


def saturation(parts: Parts, part: str) -> dict[str, Any]:
    """A part's limit (env steps/s, own cores) and the actors whose steps reach it."""
    limit = predict(parts, 1)["limits"][part]
    return {"env_steps_per_s": limit, "actors_to_reach": math.ceil(limit * parts.actor_cpu_s_per_step)}


def check(parts: Parts, runs: list[dict[str, Any]], cpus: int, updates_per_episode: int, warmup: int) -> list[Any]:
    """Each check run against the model with the cores it could have had."""
    out = []
    for got in runs:
        if "errors" in got:  # a run that did not start (see `check_runs`)
            continue
        n = got["actors"]
        ratio = run_updates_per_step(got["learner_env_steps"], updates_per_episode, warmup, parts.steps_per_episode)
        run_parts = dataclasses.replace(parts, updates_per_step=ratio)
        row: dict[str, Any] = {"actors": n, "measured_env_steps_per_s": got["learner_env_steps_per_s"]}
        for name, cores in (
            ("machine", min(n + 1, cpus)),
            ("probe", min(n + 1, max(got["available_cores_before"], 0.05))),
            ("used", min(n + 1, max(got["cores_used"], 0.05))),
        ):
            p = predict(run_parts, n, cores)
            row[f"{name}_cores"] = cores
            row[f"{name}_predicted_env_steps_per_s"] = p["env_steps_per_s"]
            row[f"{name}_bottleneck"] = p["bottleneck"]
            row[f"{name}_measured_over_predicted"] = got["learner_env_steps_per_s"] / p["env_steps_per_s"]
        row["run"] = got
        out.append(row)
    return out


def model(raw: dict[str, Any]) -> dict[str, Any]:
    """`raw` (what `measure` returns) with the parts, the predictions and the check added."""
    cfg = raw["config"]
    spi = int(cfg["updates_per_episode"])
    parts = parts_of(raw["measured"], spi)
    lineages = steps_to_success(ROOT / "results/runs/obstacle-push")
    target = success_target(lineages)
    # over a whole run, episodes end early once the policy succeeds: the recorded runs' gradient
    # steps per env step are higher than one fresh episode's, and so are the episodes per step
    ratio = recorded_ratio(ROOT / "results/runs/obstacle-push") or parts.updates_per_step
    run_avg = dataclasses.replace(parts, updates_per_step=ratio, steps_per_episode=spi / ratio)
    table = []
    for n in TABLE_ACTORS:
        p = predict(parts, n)
        avg = predict(run_avg, n)
        p["run_average"] = {"env_steps_per_s": avg["env_steps_per_s"], "bottleneck": avg["bottleneck"]}
        p["hours_to_target"] = hours(target["env_steps"], avg["env_steps_per_s"])
        alone = predict(parts, n, without=("learner",))
        p["if_the_learner_kept_up"] = {"env_steps_per_s": alone["env_steps_per_s"], "bottleneck": alone["bottleneck"]}
        table.append(p)
    return {
        **raw,
        "replay_ratio": {
            "updates_per_episode": spi,
            "steps_per_episode": parts.steps_per_episode,
            "updates_per_env_step": parts.updates_per_step,
            "limiter": "SampleToInsertRatio(samples_per_insert=updates_per_episode, min_size=warmup_episodes, "
            "error_buffer=max(1, updates_per_episode)); actors pause at max_lead = max(8, 4 N) unconsumed episodes",
            "recorded_run_updates_per_env_step": ratio,
        },
        "parts": asdict(parts)
        | {
            "learner_cpu_s_per_step": parts.learner_cpu_s_per_step,
            "redis_cpu_s_per_step": parts.redis_cpu_s_per_step,
            "link_bytes_per_step": parts.link_bytes_per_step,
        },
        "assumptions": [
            "one core per actor, one for the learner (learner_processes = 1), one for Redis (no shared term)",
            f"network: a {LINK_BYTES_PER_S * 8 / 1e9:.0f} Gbit/s link at the learner / Redis host; "
            "one weight fetch per episode, each episode sent twice (to Redis, to the learner)",
            "Redis: the measured insert rate with appendfsync always is a lower bound (more clients "
            "share each fsync); its CPU limit counts one insert and one mirror read per episode",
            "CPU seconds measured on this host (2-core VM under other load): a faster core divides every part",
            "hours to the target: at the recorded runs' gradient steps per env step (episodes shorten as the "
            "policy succeeds)",
        ],
        "success_target": target,
        "recorded_lineages": lineages,
        "predictions": table,
        "saturation": {part: saturation(parts, part) for part in ("learner", "redis", "network")},
        "crossovers": {part: crossover(parts, part) for part in ("learner", "redis", "network")},
        "crossovers_if_the_learner_kept_up": {
            part: crossover(parts, part, without=("learner",)) for part in ("redis", "network")
        },
        "gpu_learner": "not measured: no GPU machine was available for this benchmark",
        "recorded_runs_check": recorded_check(parts, ROOT / "results/runs/obstacle-push", spi),
        "check_failed": [r for r in raw["check_runs"] if "errors" in r],
        "check": check(parts, raw["check_runs"], int(raw["machine"]["cpus"]), spi, cfg.get("check_warmup_episodes", 4)),
    }


def recorded_check(parts: Parts, runs: Path, updates_per_episode: int) -> list[dict[str, Any]]:
    """The recorded distributed w=7 runs that were not resumed (one learner process's whole run:
    env steps / wall_s of its last evaluation row) against the model on their hosts' cores, at each
    run's own gradient steps per env step."""
    out = []
    for metrics in sorted(runs.glob("learned-w7-*-dist*/metrics.csv")):
        info = json.loads((metrics.parent / "info.json").read_text())
        actors = re.search(r"-dist(\d+)", metrics.parent.name)
        cores = re.match(r"(\d+)-core", str(info.get("machine", "")))
        if info.get("resumed_from") or actors is None or cores is None:
            continue
        with metrics.open() as f:  # the "final" row comes from the process of the final evaluation
            rows = [r for r in csv.DictReader(f) if r.get("source") != "final"]
        if not rows:
            continue
        last = rows[-1]
        steps, wall, updates = int(last["env_steps"]), float(last["wall_s"]), int(last["updates"])
        ratio = updates / steps
        p = predict(
            dataclasses.replace(parts, updates_per_step=ratio, steps_per_episode=updates_per_episode / ratio),
            int(actors.group(1)),
            float(cores.group(1)),
        )
        out.append(
            {
                "run": metrics.parent.name,
                "machine": info["machine"],
                "actors": int(actors.group(1)),
                "env_steps": steps,
                "env_steps_per_s": steps / wall,
                "updates_per_env_step": ratio,
                "predicted_env_steps_per_s": p["env_steps_per_s"],
                "predicted_bottleneck": p["bottleneck"],
                "measured_over_predicted": steps / wall / p["env_steps_per_s"],
            }
        )
    return out


def recorded_ratio(runs: Path) -> float | None:
    """Gradient steps per env step at the end of the longest recorded distributed w=7 run."""
    best: tuple[int, float] | None = None
    for metrics in runs.glob("learned-w7-*/metrics.csv"):
        with metrics.open() as f:
            rows = list(csv.DictReader(f))
        if rows:
            last = rows[-1]
            steps, upd = int(last["env_steps"]), int(last["updates"])
            if best is None or steps > best[0]:
                best = (steps, upd / steps)
    return round(best[1], 4) if best else None


def print_tables(res: dict[str, Any]) -> None:
    p = res["parts"]
    print(
        f"actor  {p['actor_cpu_s_per_step'] * 1e3:.2f} ms CPU/env step; learner "
        f"{p['learner_cpu_s_per_update'] * 1e3:.2f} ms CPU/update, "
        f"{p['learner_cpu_s_per_episode'] * 1e3:.1f} ms CPU/episode; redis "
        f"{p['redis_cpu_s_per_episode'] * 1e3:.2f} ms CPU/episode, {p['redis_episodes_per_s']:.0f} episodes/s; "
        f"weights {p['weight_fetch_bytes']:.0f} B/fetch, episode {p['episode_bytes']:.0f} B"
    )
    t = res["success_target"]
    print(f"\n{'actors':>6} {'env steps/s':>12} {'bottleneck':>12} {'h to ' + str(t['success']):>8}")
    for row in res["predictions"]:
        alone = row["if_the_learner_kept_up"]
        print(
            f"{row['actors']:>6} {row['env_steps_per_s']:>12.1f} {row['bottleneck']:>12} "
            f"{row['hours_to_target']:>8.2f}   (learner kept up: {alone['env_steps_per_s']:.0f}, {alone['bottleneck']})"
        )
    print(f"gpu learner: {res['gpu_learner']}")
    for c in res["check"]:
        print(
            f"check {c['actors']} actor(s): measured {c['measured_env_steps_per_s']:.1f} env steps/s; predicted "
            + "; ".join(
                f"{k} {c[k + '_cores']} cores {c[k + '_predicted_env_steps_per_s']:.1f} ({c[k + '_bottleneck']}): "
                f"{c[k + '_measured_over_predicted']:.2f}"
                for k in ("machine", "probe", "used")
            )
        )


def rounded(x: Any) -> Any:
    if isinstance(x, float):
        return float(f"{x:.4g}")
    if isinstance(x, dict):
        return {k: rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [rounded(v) for v in x]
    return x


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="actor episodes timed")
    p.add_argument("--clients", type=int, default=8, help="concurrent writers of the Redis insert rate")
    p.add_argument("--copies", type=int, default=400, help="episodes inserted per insert-rate figure")
    p.add_argument("--check-steps", type=int, default=1500, help="env steps of each check run")
    p.add_argument("--check-actors", type=int, nargs="*", default=[1, 2, 4])
    p.add_argument("--out", default=str(ROOT / "bench" / "results"))
    p.add_argument(
        "--add-checks", metavar="JSON", help="no measuring of parts: run the --check-actors runs, merge them into JSON"
    )
    p.add_argument("--remodel", metavar="JSON", help="no measuring: model the measured figures of this result file")
    args = p.parse_args()
    if args.add_checks:
        raw = json.loads(Path(args.add_checks).read_text())
        tmp = Path(tempfile.mkdtemp(prefix="silo-scaling-"))
        try:
            runs = check_runs(check_config(raw, tmp), tmp, args.check_actors)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        again = {r["actors"] for r in runs}
        raw["check_runs"] = sorted(
            [r for r in raw["check_runs"] if r["actors"] not in again] + runs, key=lambda r: int(r["actors"])
        )
        raw["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
        res = rounded(model({k: raw[k] for k in RAW_KEYS}))
    elif args.remodel:
        raw = json.loads(Path(args.remodel).read_text())
        if "check_runs" not in raw:  # a file written before the check runs were kept apart
            raw["check_runs"] = [c["run"] for c in raw.get("check", [])]
        raw = {k: raw[k] for k in RAW_KEYS}
        res = rounded(model(raw))
    else:
        tmp = Path(tempfile.mkdtemp(prefix="silo-scaling-"))
        try:
            res = rounded(model(measure(args, tmp)))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    print_tables(res)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling_model.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out / 'scaling_model.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
