"""Distributed runner throughput on the real task (robosuite Obstacle push), in one run.

(a) actor overhead: env steps/s of a `RolloutWorker` (Algorithm 1 with policy inference, Redis
    insert of every episode, weights over gRPC; wall time of whole episodes) against the time of
    bare `env.step` calls with random actions on the same task, measured before and after the
    actor in this process (their mean is the reference); plus the actor's time split
    (env.step/reset, policy inference, the rest: insert, bookkeeping) and its env.step rate alone
    (policy actions make different contacts than random ones, so that rate differs from bare).
(d) end to end: `services.train.run_distributed` (local Ray, local redis-server, learner process)
    with 1 and then 2 actors: env steps/s consumed by the learner (from its first episode to the
    end of training, `learner_summary.json`), env steps/s produced by the actors, gradient steps/s,
    and the wall time including start-up.

    python bench/distributed_speed.py [--steps 1500] [--episodes 6] [--actors 1 2] [--out bench/results]

Writes bench/results/distributed_speed.json. Uses data/obstacle-push-{train,test}.h5 when they
exist, otherwise synthetic straight-line demonstrations (the speed does not depend on them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from silo.config import TrainConfig  # noqa: E402
from silo.distributed.runtime import save_demo_positions  # noqa: E402


def synthetic_push_demos(n: int, seed: int) -> list[np.ndarray]:
    """Straight pushes from the block's start (z = 0.82 m) to 22-30 cm ahead, frames 2.5 cm apart."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n):
        z = 0.82
        s, m = np.array([0.0, 0.0, z]), np.array([0.2, rng.uniform(-0.02, 0.02), z])
        g = np.array([rng.uniform(0.22, 0.3), rng.uniform(-0.1, 0.1), z])
        pts = [s]
        for a, b in ((s, m), (m, g)):
            k = max(1, int(np.linalg.norm(b - a) / 0.025))
            pts += [a + (b - a) * (j + 1) / k for j in range(k)]
        demos.append(np.asarray(pts, dtype=np.float32))
    return demos


def demo_files(tmp: Path) -> tuple[str, str, str]:
    train, test = ROOT / "data" / "obstacle-push-train.h5", ROOT / "data" / "obstacle-push-test.h5"
    if train.is_file() and test.is_file():
        try:
            from silo.demos.format import load_demos  # noqa: F401

            return str(train), str(test), "data/obstacle-push-*.h5"
        except ImportError:
            pass
    tr = save_demo_positions(tmp / "train.npz", synthetic_push_demos(10, 0))
    te = save_demo_positions(tmp / "test.npz", synthetic_push_demos(2, 1))
    return str(tr), str(te), "synthetic straight-line demos"


def bench_actor(cfg: TrainConfig, tmp: Path, episodes: int) -> dict[str, Any]:
    """(a): bare env.step vs one in-process RolloutWorker on the same task."""
    import torch

    from services.actor import RolloutWorker
    from silo.agent import SiloAgent
    from silo.distributed.redis_server import start_local_redis
    from silo.distributed.runtime import control_tensors, env_dims
    from silo.distributed.weights_service import WeightPublisher, serve_weights
    from silo.envs import make_task

    torch.set_num_threads(cfg.torch_threads)
    env = make_task(cfg.task)
    _, act_dim, max_len = env_dims(env)
    n_steps = episodes * max_len
    rng = np.random.default_rng(0)

    def bare() -> float:
        """Seconds for n_steps env.step calls with uniform random actions (resets not timed)."""
        env.reset(seed=0)
        total = 0.0
        for i in range(n_steps):
            action = rng.uniform(-1, 1, size=act_dim).astype(np.float32)
            t = time.perf_counter()
            _, _, term, trunc, _ = env.step(action)
            total += time.perf_counter() - t
            if term or trunc:
                env.reset(seed=i)
        return total

    bare_before = bare()

    redis = start_local_redis(dir=tmp / "redis-a", password="bench", appendfsync="always")
    agent = SiloAgent.for_env(cfg, env)
    pub = WeightPublisher()
    weights = agent.inference_weights()
    weights.update(control_tensors(0.5, False, 100))  # policy actions (not random): inference counts
    pub.publish(weights, 0)
    server, port = serve_weights(pub, token="")
    worker = RolloutWorker(cfg.to_dict(), 0, f"127.0.0.1:{port}", redis.url, "", -1, redis_password="bench")
    try:
        worker.run(max_episodes=1)  # warm-up (first weights, first insert)
        before = worker.info()
        info = worker.run(max_episodes=episodes)
    finally:
        worker.close()
        server.stop(None)
        redis.stop()
    bare_after = bare()  # again after the actor: the machine's load drifts
    env.close()
    bare_s = (bare_before + bare_after) / 2
    steps = info["env_steps"] - before["env_steps"]
    wall = info["episode_seconds"] - before["episode_seconds"]
    env_s = info["env_seconds"] - before["env_seconds"]
    inf_s = info["inference_seconds"] - before["inference_seconds"]
    return {
        "bare_env_steps": n_steps,
        "bare_env_steps_per_s": round(n_steps / bare_s, 1),
        "bare_env_steps_per_s_before_after": [round(n_steps / bare_before, 1), round(n_steps / bare_after, 1)],
        "actor_env_steps": steps,
        "actor_env_steps_per_s": round(steps / wall, 1),
        "actor_vs_bare": round((steps / wall) / (n_steps / bare_s), 3),
        "actor_env_step_only_per_s": round(steps / env_s, 1),
        "actor_time_split": {
            "env_step_reset": round(env_s / wall, 3),
            "policy_inference": round(inf_s / wall, 3),
            "other (insert, rollout bookkeeping)": round(1 - (env_s + inf_s) / wall, 3),
        },
    }


def bench_end_to_end(cfg: TrainConfig, tmp: Path, actors: int) -> dict[str, Any]:
    """(d): a whole distributed run with `actors` rollout actors."""
    from services.train import DistributedOptions, run_distributed

    out = tmp / f"e2e-{actors}"
    t = time.perf_counter()
    result = run_distributed(
        cfg,
        out,
        DistributedOptions(actors=actors, metrics_port=0, grpc_port=0, evaluator=False, progress=False),
    )
    wall = time.perf_counter() - t
    summary = json.loads((out / "learner_summary.json").read_text())
    dist = result["distributed"]
    produced = sum(a.get("env_steps", 0) for a in dist["actors"])
    return {
        "actors": actors,
        "learner_env_steps": summary["env_steps"],
        "learner_updates": summary["updates"],
        "learner_env_steps_per_s": summary["env_steps_per_s"],
        "learner_updates_per_s": summary["updates_per_s"],
        "train_wall_s": summary["train_wall_s"],
        "learner_setup_s": summary["setup_s"],
        "actor_env_steps": produced,
        "actor_env_steps_per_s": round(produced / max(summary["train_wall_s"], 1e-9), 1),
        "per_actor_env_steps_per_s": [a.get("env_steps_per_s") for a in dist["actors"]],
        "total_wall_s_with_startup": round(wall, 1),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=1500, help="env steps of each end-to-end run")
    p.add_argument("--episodes", type=int, default=6, help="episodes of the actor-vs-bare comparison")
    p.add_argument("--updates-per-episode", type=int, default=50)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--actors", type=int, nargs="+", default=[1, 2])
    p.add_argument("--out", default=str(ROOT / "bench" / "results"))
    args = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="silo-dbench-"))
    try:
        train, test, demos = demo_files(tmp)
        cfg = TrainConfig(
            task="obstacle-push",
            steps=args.steps,
            updates_per_episode=args.updates_per_episode,
            batch_size=args.batch_size,
            warmup_episodes=4,
            random_action_episodes=4,
            eval_every=10**9,
            eval_num=1,
            checkpoint_every=10**9,
            train_demos=train,
            eval_demos=test,
        )
        print(f"(a) actor vs bare env.step, {args.episodes} episodes ...", flush=True)
        actor = bench_actor(cfg, tmp, args.episodes)
        print(json.dumps(actor, indent=2), flush=True)
        e2e = []
        for n in args.actors:
            print(f"(d) end to end, {n} actor(s), {args.steps} env steps ...", flush=True)
            e2e.append(bench_end_to_end(cfg, tmp, n))
            print(json.dumps(e2e[-1], indent=2), flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    load = os.getloadavg()
    result = {
        "task": cfg.task,
        "demos": demos,
        "config": {k: getattr(cfg, k) for k in ("steps", "updates_per_episode", "batch_size", "hidden")},
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_average_at_end": [round(x, 2) for x in load],
        },
        "actor_vs_bare_env": actor,
        "end_to_end": e2e,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "distributed_speed.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out / 'distributed_speed.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
