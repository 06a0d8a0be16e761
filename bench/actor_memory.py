"""Memory of a Ray rollout actor on the real task (robosuite Obstacle push), in one run.

Starts a local Ray the way the driver does (`services.driver.ray_cluster.start_ray`), a local
redis-server and a weight server in this process, then measures, from /proc/PID/smaps_rollup
of each actor process (RSS, PSS, USS = private clean + private dirty, in MB):

- a bare Ray actor (an empty class: Ray's worker baseline);
- what an actor is made of: a probe actor that imports torch, robosuite (MuJoCo, numba,
  scipy, cv2 come with it), builds the task env and the agent, step by step, and what
  `malloc_trim` gives back after;
- `--actors` `RolloutWorker`s with `lean=False` (the baseline: the agent with its learner-side
  replay buffers, no heap trim, default glibc arenas), after construction and after `--episodes`
  episodes, then as many with `lean=True` (what `silo train --distributed` runs).

    python bench/actor_memory.py [--actors 2] [--episodes 2] [--out bench/results]

Writes bench/results/actor_memory.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.distributed_speed import synthetic_push_demos  # noqa: E402
from silo.config import TrainConfig  # noqa: E402
from silo.distributed.runtime import save_demo_positions  # noqa: E402


def memory_mb(pid: int) -> dict[str, float]:
    """RSS, PSS and USS (private clean + dirty) of `pid` in MB, from /proc/PID/smaps_rollup."""
    kb: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, value = line.split()[:2]
        kb[key.rstrip(":")] = int(value)
    uss = kb["Private_Clean"] + kb["Private_Dirty"]
    return {
        "rss_mb": round(kb["Rss"] / 1024, 1),
        "pss_mb": round(kb["Pss"] / 1024, 1),
        "uss_mb": round(uss / 1024, 1),
        "anon_mb": round(kb["Anonymous"] / 1024, 1),
    }


class Bare:
    """An empty Ray actor: what any Ray worker process holds."""

    def pid(self) -> int:
        return os.getpid()


class Probe:
    """Builds an actor's parts one at a time and reports the RSS each one adds (MB)."""

    def parts(self, task: str) -> list[dict[str, Any]]:
        import ctypes

        rows: list[dict[str, Any]] = []
        last = memory_mb(os.getpid())["rss_mb"]

        def step(name: str, fn: Any) -> Any:
            nonlocal last
            out = fn()
            now = memory_mb(os.getpid())["rss_mb"]
            rows.append({"part": name, "rss_added_mb": round(now - last, 1), "rss_mb": now})
            last = now
            return out

        step("torch", lambda: __import__("torch"))
        step("robosuite (with MuJoCo, numba, scipy, cv2)", lambda: __import__("silo._robosuite"))
        step("silo actor modules (gRPC, Redis, agent)", lambda: __import__("services.actor"))
        from silo.agent import SiloAgent
        from silo.envs import make_task

        env = step(f"{task} env (robosuite scene, MuJoCo model and data)", lambda: make_task(task))
        step("agent (networks, no replay)", lambda: SiloAgent.for_env(TrainConfig(replay_episodes=1), env))
        step("malloc_trim (freed heap given back)", lambda: ctypes.CDLL(None).malloc_trim(0))
        import mujoco

        step(
            "MuJoCo asset cache emptied, then malloc_trim",
            lambda: (mujoco.mj_clearCache(mujoco.mj_getCache()), ctypes.CDLL(None).malloc_trim(0)),
        )
        return rows


def group(
    lean: bool, n: int, first_index: int, cfg: TrainConfig, target: str, redis_url: str, password: str, episodes: int
) -> list[dict[str, Any]]:
    """`n` RolloutWorker actors (`lean`), their memory after construction and after `episodes` episodes."""
    import ray

    from services.actor import remote_worker_class

    cls = remote_worker_class(num_cpus=0.01, lean=lean)
    handles = [
        cls.remote(
            cfg.to_dict(),
            first_index + i,
            target,
            redis_url,
            "",
            -1,
            key_prefix=f"bench{int(lean)}",
            redis_password=password,
            lean=lean,
        )
        for i in range(n)
    ]
    try:
        pids = ray.get([h.pid.remote() for h in handles], timeout=900)
        built = [memory_mb(p) for p in pids]
        infos = ray.get([h.run.remote(max_episodes=episodes) for h in handles], timeout=1800)
        ran = [memory_mb(p) for p in pids]
        return [
            {"pid": p, "after_construction": b, f"after_{episodes}_episodes": r, "episodes": info["episodes"]}
            for p, b, r, info in zip(pids, built, ran, infos, strict=True)
        ]
    finally:
        for h in handles:
            ray.kill(h, no_restart=True)


def mean(rows: list[dict[str, Any]], when: str, key: str) -> float:
    return round(sum(r[when][key] for r in rows) / len(rows), 1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actors", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args()

    import ray
    import torch

    from services.driver.options import DistributedOptions
    from services.driver.ray_cluster import start_ray
    from silo.agent import SiloAgent
    from silo.distributed.redis_server import start_local_redis
    from silo.distributed.runtime import control_tensors
    from silo.distributed.weights_service import WeightPublisher, serve_weights
    from silo.envs import make_task

    tmp = Path(tempfile.mkdtemp(prefix="actor-memory-"))
    train = save_demo_positions(tmp / "train.npz", synthetic_push_demos(10, 0))
    test = save_demo_positions(tmp / "test.npz", synthetic_push_demos(2, 1))
    cfg = TrainConfig(task="obstacle-push", train_demos=str(train), eval_demos=str(test))
    password = os.urandom(8).hex()
    redis = start_local_redis(dir=tmp / "redis", password=password, appendfsync="no")
    env = make_task(cfg.task)
    pub = WeightPublisher(config_json=json.dumps(cfg.to_dict()))
    weights: dict[str, torch.Tensor] = SiloAgent.for_env(cfg, env).inference_weights()
    weights.update(control_tensors(0.5, False, 7))
    pub.publish(weights, learner_step=0)
    env.close()
    server, port = serve_weights(pub, token="")
    target = f"127.0.0.1:{port}"
    started = start_ray(DistributedOptions(actors=2 * args.actors + 2, evaluator=False))
    t0 = time.monotonic()
    try:
        bare = ray.remote(Bare).options(num_cpus=0.01).remote()
        bare_mem = memory_mb(ray.get(bare.pid.remote(), timeout=300))
        probe = ray.remote(Probe).options(num_cpus=0.01).remote()
        parts = ray.get(probe.parts.remote(cfg.task), timeout=900)
        ray.kill(probe)
        print(f"bare Ray actor: {bare_mem}")
        for row in parts:
            print(f"  {row['part']:58s} +{row['rss_added_mb']:7.1f} MB (RSS {row['rss_mb']} MB)")
        before = group(False, args.actors, 0, cfg, target, redis.url, password, args.episodes)
        after = group(True, args.actors, args.actors, cfg, target, redis.url, password, args.episodes)
        ray.kill(bare)
    finally:
        if started:
            ray.shutdown()
        server.stop(0)
        redis.stop()
    when = f"after_{args.episodes}_episodes"
    summary = {
        key: {
            "before_lean_false": mean(before, when, key),
            "after_lean_true": mean(after, when, key),
            "cut": round(mean(before, when, key) - mean(after, when, key), 1),
        }
        for key in ("rss_mb", "pss_mb", "uss_mb")
    }
    result = {
        "bench": "actor_memory",
        "task": cfg.task,
        "actors_per_group": args.actors,
        "episodes": args.episodes,
        "bare_ray_actor": bare_mem,
        "parts_in_a_ray_worker": parts,
        "before_lean_false": before,
        "after_lean_true": after,
        "per_actor_mean": summary,
        "wall_s": round(time.monotonic() - t0, 1),
        "host": platform.node(),
        "cpus": os.cpu_count(),
    }
    for key, s in summary.items():
        print(f"per actor {key}: before {s['before_lean_false']}  after {s['after_lean_true']}  cut {s['cut']}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "actor_memory.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out / 'actor_memory.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
