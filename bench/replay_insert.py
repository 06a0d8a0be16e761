"""Replay insert throughput: real encoded episodes through `RedisReplayWriter` against `redis-benchmark`.

For each `appendfsync` mode (always, everysec) a fresh local redis-server (AOF on, password)
is started in a temporary dir; then
- ours: `--clients` writer threads (one connection each) insert `--episodes` real encoded
  episodes (50 steps, obs 21, goal 3, action 2, 5 meta transitions over a window of 5:
  ~9 KB each) with the atomic insert script, the replay full (capacity = half the episodes,
  so the steady-state trim of one old episode per insert is included); figures: episodes/s,
  transitions (env steps)/s, MB/s of encoded fields, per-insert latency p50/p99;
- raw: `redis-benchmark -t set -P 16 -d <bytes per episode> -n N -q` (50 connections,
  pipelined SETs of the same size) on the same server in the same run: the server's and the
  disk's upper bound for the same bytes; also `-c 1 -P 1` (one connection, no pipelining),
  the like-for-like bound of one writer.
Prints a table and writes bench/results/replay_insert.json.

    python bench/replay_insert.py [--episodes 2000] [--clients 1,4] [--modes always,everysec]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import secrets
import shutil
import statistics
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from silo.distributed.redis_server import start_local_redis
from silo.distributed.replay_redis import RedisReplayWriter
from silo.replay import LowEpisode, MetaTransition
from silo.wire import EpisodeRecord, encode_episode

OBS, GOAL, ACT, T, W, META = 21, 3, 2, 50, 5, 5


def make_records(n_unique: int, seed: int = 0) -> list[tuple[LowEpisode, list[MetaTransition]]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_unique):
        obs = rng.normal(size=(T + 1, OBS)).astype(np.float32)
        ag = (obs[:, :GOAL] * 0.05).astype(np.float32)
        low = LowEpisode(obs, ag, (ag[1:] + 0.01).astype(np.float32), rng.uniform(-1, 1, (T, ACT)).astype(np.float32))
        meta = []
        for i in range(META):
            c = rng.normal(size=(W, GOAL)).astype(np.float32)
            m = np.ones(W, np.float32)
            meta.append(MetaTransition(obs[i * 10], c, m, int(rng.integers(W)), -1.0, obs[i * 10 + 10], c, m, i == 4))
        out.append((low, meta))
    return out


def run_ours(url: str, password: str, episodes: int, clients: int, pool: list, actor_base: int) -> dict[str, Any]:
    per = episodes // clients
    lat: list[list[float]] = [[] for _ in range(clients)]
    writers = [RedisReplayWriter(url, password, capacity_episodes=max(1, episodes // 2)) for _ in range(clients)]
    barrier = threading.Barrier(clients + 1)

    def work(i: int) -> None:
        w = writers[i]
        barrier.wait()
        for seq in range(per):
            low, meta = pool[(i * per + seq) % len(pool)]
            t0 = time.perf_counter()
            w.insert(EpisodeRecord(actor_base + i, seq, low, meta, env_steps=T))
            lat[i].append(time.perf_counter() - t0)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    barrier.wait()
    start = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - start
    n = sum(w.inserted for w in writers)
    steps = sum(w.env_steps for w in writers)
    nbytes = sum(w.bytes for w in writers)
    all_lat = sorted(x for li in lat for x in li)
    for w in writers:
        w.close()
    return {
        "clients": clients,
        "episodes": n,
        "wall_s": round(wall, 3),
        "episodes_per_s": round(n / wall, 1),
        "transitions_per_s": round(steps / wall, 1),
        "MB_per_s": round(nbytes / wall / 1e6, 2),
        "latency_ms_p50": round(1e3 * statistics.median(all_lat), 3),
        "latency_ms_p99": round(1e3 * all_lat[int(0.99 * (len(all_lat) - 1))], 3),
    }


def run_redis_benchmark(port: int, password: str, nbytes: int, n: int, conns: int, pipeline: int) -> dict[str, Any]:
    exe = shutil.which("redis-benchmark")
    if exe is None:
        return {"error": "redis-benchmark not installed"}
    cmd = [exe, "-h", "127.0.0.1", "-p", str(port), "-t", "set", "-P", str(pipeline), "-c", str(conns)]
    cmd += ["-d", str(nbytes), "-n", str(n), "-q"]
    # redis-benchmark takes the password only as -a (a throw-away one: the server lives for this run)
    out = subprocess.run([*cmd, "-a", password], capture_output=True, text=True, timeout=600)
    text = out.stdout.replace("\r", "\n")
    rates = re.findall(r"SET: ([\d.]+) requests per second", text)
    if not rates:
        return {"error": f"could not parse redis-benchmark output: {text[-300:]!r} {out.stderr[-300:]!r}"}
    sets = float(rates[-1])
    p50 = re.findall(r"p50=([\d.]+) msec", text)
    return {
        "command": " ".join(cmd[1:]),
        "requests": n,
        "sets_per_s": sets,
        "MB_per_s": round(sets * nbytes / 1e6, 2),
        "p50_ms": float(p50[-1]) if p50 else None,
    }


def fs_type(path: str) -> str:
    best, kind = "", "?"
    try:
        for line in Path("/proc/mounts").read_text().splitlines():
            _dev, mnt, typ = line.split()[:3]
            if os.path.realpath(path).startswith(mnt) and len(mnt) > len(best):
                best, kind = mnt, typ
    except OSError:
        pass
    return kind


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000, help="episodes per (mode, clients) run")
    parser.add_argument("--clients", default="1,4", help="comma-separated writer counts")
    parser.add_argument("--modes", default="always,everysec", help="appendfsync modes")
    parser.add_argument("--bench-requests", type=int, default=20000, help="-n for redis-benchmark -P 16")
    parser.add_argument("--bench-requests-c1", type=int, default=2000, help="-n for redis-benchmark -c 1 -P 1")
    parser.add_argument("--dir", default=None, help="parent of the temporary data dirs (default: system temp)")
    parser.add_argument("--out", default="bench/results/replay_insert.json")
    args = parser.parse_args()

    pool = make_records(64)
    sample = encode_episode(EpisodeRecord(0, 0, pool[0][0], pool[0][1], env_steps=T))
    nbytes = sum(len(v) for v in sample.values())
    clients = [int(c) for c in args.clients.split(",")]
    results: dict[str, Any] = {
        "episode": {"steps": T, "obs": OBS, "goal": GOAL, "act": ACT, "meta": META, "window": W, "bytes": nbytes},
        "machine": {"cpus": os.cpu_count(), "loadavg_start": os.getloadavg(), "python": platform.python_version()},
        "modes": {},
    }
    for mode in args.modes.split(","):
        data = tempfile.mkdtemp(prefix=f"replay_insert_{mode}_", dir=args.dir)
        password = secrets.token_hex(16)
        proc = start_local_redis(dir=data, password=password, appendfsync=mode)  # type: ignore[arg-type]
        try:
            results["machine"]["data_fs"] = fs_type(data)
            ours = []
            for i, c in enumerate(clients):
                proc.client().flushall()
                ours.append(run_ours(proc.url, password, args.episodes, c, pool, actor_base=100 * i))
            proc.client().flushall()
            raw = run_redis_benchmark(proc.port, password, nbytes, args.bench_requests, 50, 16)
            proc.client().flushall()
            raw1 = run_redis_benchmark(proc.port, password, nbytes, args.bench_requests_c1, 1, 1)
            results["modes"][mode] = {"ours": ours, "redis_benchmark_P16": raw, "redis_benchmark_c1_P1": raw1}
        finally:
            proc.stop()
            shutil.rmtree(data, ignore_errors=True)
    results["machine"]["loadavg_end"] = os.getloadavg()

    print(f"episode: {nbytes} bytes encoded, {T} transitions")
    hdr = f"{'fsync':9} {'clients':>7} {'ep/s':>9} {'trans/s':>10} {'MB/s':>7} {'p50 ms':>7} {'p99 ms':>7}"
    print(hdr)
    for mode, r in results["modes"].items():
        for o in r["ours"]:
            print(
                f"{mode:9} {o['clients']:>7} {o['episodes_per_s']:>9.1f} {o['transitions_per_s']:>10.0f} "
                f"{o['MB_per_s']:>7.2f} {o['latency_ms_p50']:>7.2f} {o['latency_ms_p99']:>7.2f}"
            )
        for name in ("redis_benchmark_P16", "redis_benchmark_c1_P1"):
            b = r[name]
            if "error" in b:
                print(f"{mode:9} {name}: {b['error']}")
            else:
                print(f"{mode:9} {name:>22}: {b['sets_per_s']:.0f} SET/s of {nbytes} B = {b['MB_per_s']:.1f} MB/s")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
