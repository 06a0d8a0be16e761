"""The rollout actor's memory cuts (`RolloutWorker(lean=True)`, the default): an inference-only
agent without the learner's replay capacity, the heap trimmed, the Ray actor started with
`MALLOC_ARENA_MAX=2`; and a lean actor still stores every episode (real redis-server, gRPC).
`bench/actor_memory.py` measures what the cuts save on the real task."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from test_distributed import FAKE_ENV, fake_cfg, fake_demo_files, publisher_for, ray_local  # noqa: F401

from services.actor import LEAN_ENV_VARS, RolloutWorker, release_build_memory, remote_worker_class
from silo.distributed.redis_server import RedisProcess
from silo.testing.fakes import PointReachEnv


def test_lean_actor_has_no_learner_replay_and_stores_its_episodes(
    redis_proc: RedisProcess, redis_server: str, tmp_path: Path
) -> None:
    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test, replay_episodes=5000)
    _pub, server, port = publisher_for(cfg, PointReachEnv())
    target = f"127.0.0.1:{port}"
    lean = RolloutWorker(cfg.to_dict(), 0, target, redis_server, "", -1, env_factory=FAKE_ENV)
    full = RolloutWorker(cfg.to_dict(), 1, target, redis_server, "", -1, env_factory=FAKE_ENV, lean=False)
    try:
        assert lean.lean and not full.lean
        assert lean.agent.low_replay._store.capacity == 1
        assert full.agent.low_replay._store.capacity == cfg.replay_episodes
        assert lean.cfg.replay_episodes == cfg.replay_episodes  # the Redis replay keeps the run's capacity
        assert lean.run(max_episodes=3)["inserted"] == 3
        assert full.run(max_episodes=1)["inserted"] == 1
        seqs = lean.writer.stored_seqs()
        assert seqs[0] == [0, 1, 2] and seqs[1] == [0]
    finally:
        lean.close()
        full.close()
        server.stop(0)


def environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().decode(errors="replace")
    return dict(kv.split("=", 1) for kv in raw.split("\0") if "=" in kv)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_lean_ray_actor_process_starts_with_the_malloc_arena_limit(
    ray_local: None,  # noqa: F811
    redis_proc: RedisProcess,
    redis_server: str,
    tmp_path: Path,
) -> None:
    """The Ray actor process of a lean worker has `MALLOC_ARENA_MAX=2` in its environment from
    its start (glibc reads it then); a `lean=False` one has the environment Ray gives any worker."""
    import ray

    release_build_memory()  # callable anywhere (parts that do not apply are skipped)
    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test)
    _pub, server, port = publisher_for(cfg, PointReachEnv())
    args = (cfg.to_dict(), 0, f"127.0.0.1:{port}", redis_server, "", -1)
    kw = {"env_factory": FAKE_ENV, "redis_password": redis_proc.password}  # Ray's workers predate the env var
    lean = remote_worker_class(num_cpus=0.1).remote(*args, **kw)
    full = remote_worker_class(num_cpus=0.1, lean=False).remote(*args, **kw, lean=False)
    try:
        lean_pid, full_pid = ray.get([lean.pid.remote(), full.pid.remote()], timeout=300)
        assert environ(lean_pid).get("MALLOC_ARENA_MAX") == LEAN_ENV_VARS["MALLOC_ARENA_MAX"]
        assert environ(full_pid).get("MALLOC_ARENA_MAX") == os.environ.get("MALLOC_ARENA_MAX")
    finally:
        for h in (lean, full):
            ray.kill(h, no_restart=True)
        server.stop(0)
