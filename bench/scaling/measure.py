"""The parts of the scaling model, measured on this machine.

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
    bytes per weight fetch (the served safetensors blob and the whole gRPC message).

`measure` adds the end-to-end check runs (`bench/scaling/check_runs.py`) and returns the raw
figures that `bench/scaling/result.py` models.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import threading
import time
from pathlib import Path
from typing import Any, cast

from bench.scaling.check_runs import check_runs, run_config, two_eval_demos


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


def measure_parts(cfg: Any, tmp: Path, episodes: int, clients: int, copies: int) -> dict[str, Any]:
    """(a), (b), (c): the actor, the learner and Redis, measured in this process (see the module docstring)."""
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


RAW_KEYS = ("task", "demos", "config", "machine", "measured", "check_runs")
"""What `measure` returns and `result_of` reads."""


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
