"""The distributed system against real servers: redis-server, local Ray, gRPC, HTTP metrics.

Fast tests (a few seconds each) cover the pieces in one process: the rollout worker through a
Redis crash and env failures, the control plane. The `slow` ones run the real thing:
`python -m services.train` end to end on the robosuite Obstacle-push task, a kill -9 of the
learner process (resume from the checkpoint, replay rebuilt from Redis) followed by Ctrl-C
and `--resume`, a Ray actor killed and restarted by Ray, and `ray job submit` against a Ray head
started by the test. `pytest -m "not slow"` skips those (about 4 minutes on 2 busy cores).

Every test cleans up in `finally`: the processes it started (by pid / process group, never by
name), Ray, and the Redis servers.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from prometheus_client.parser import text_string_to_metric_families
from safetensors.torch import load_file, save_file

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.distributed.control import ControlPlane
from silo.distributed.redis_server import RedisProcess, redis_server_binary, start_local_redis
from silo.distributed.replay_redis import RedisReplayWriter, connect, stored_seqs
from silo.distributed.runtime import (
    build_env,
    control_tensors,
    episode_outcome,
    free_port,
    load_demo_positions,
    read_control,
    save_demo_positions,
)
from silo.testing.fakes import PointReachEnv, point_demos

ROOT = Path(__file__).resolve().parent.parent
FAKE_ENV = "silo.testing.fakes:PointReachEnv"
PY = sys.executable

needs_redis = pytest.mark.skipif(redis_server_binary() is None, reason="redis-server is not installed")
"""For the runs that start their own embedded redis-server (the fixtures skip by themselves); the
unit tests of this file run without one."""


# -- helpers ---------------------------------------------------------------------------------
def fake_demo_files(d: Path) -> tuple[Path, Path]:
    train = save_demo_positions(d / "train.npz", point_demos(5, 0))
    return train, save_demo_positions(d / "test.npz", point_demos(3, 1))


def push_demo_files(d: Path, n_train: int = 4, n_test: int = 2) -> tuple[Path, Path]:
    """Synthetic Obstacle-push demonstrations: from the block's start straight through the obstacle
    region to a target 22-30 cm ahead (block z = 0.82 m), frames 2.5 cm apart."""

    def one(rng: np.random.Generator) -> np.ndarray:
        z = 0.82
        s, m = np.array([0.0, 0.0, z]), np.array([0.2, rng.uniform(-0.02, 0.02), z])
        g = np.array([rng.uniform(0.22, 0.3), rng.uniform(-0.1, 0.1), z])
        pts = [s]
        for a, b in ((s, m), (m, g)):
            n = max(1, int(np.linalg.norm(b - a) / 0.025))
            pts += [a + (b - a) * (k + 1) / n for k in range(n)]
        return np.asarray(pts, dtype=np.float32)

    rng = np.random.default_rng(0)
    return (
        save_demo_positions(d / "push-train.npz", [one(rng) for _ in range(n_train)]),
        save_demo_positions(d / "push-test.npz", [one(rng) for _ in range(n_test)]),
    )


def fake_cfg(train: Path, test: Path, **kw: Any) -> TrainConfig:
    base: dict[str, Any] = dict(
        steps=500,
        updates_per_episode=5,
        batch_size=32,
        warmup_episodes=4,
        random_action_episodes=4,
        eval_every=10**9,
        eval_num=2,
        checkpoint_every=10**9,
        train_demos=str(train),
        eval_demos=str(test),
    )
    base.update(kw)
    return TrainConfig(**base)


def cfg_flags(cfg: TrainConfig) -> list[str]:
    out: list[str] = []
    for k, v in cfg.to_dict().items():
        out += ["--" + k.replace("_", "-"), str(v)]
    return out


def wait_for(what: str, fn: Callable[[], Any], timeout_s: float, every_s: float = 0.25) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            got = fn()
        except Exception:
            got = None
        if got:
            return got
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


def scrape(address: str) -> dict[str, Any]:
    """GET http://address/metrics and parse it as Prometheus text: family name -> family."""
    with urllib.request.urlopen(f"http://{address}/metrics", timeout=10) as resp:
        assert resp.status == 200
        text = resp.read().decode()
    return {f.name: f for f in text_string_to_metric_families(text)}


def http_answers(url: str) -> bool:
    """Whether an HTTP server answers at `url` at all (an error status counts: Ray may want its token)."""
    try:
        with urllib.request.urlopen(url, timeout=5):
            return True
    except urllib.error.HTTPError:
        return True
    except OSError:
        return False


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie child counts as gone
        return "State:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False


def kill_group(proc: subprocess.Popen[Any], grace_s: float = 30.0) -> None:
    """Stop a process started with start_new_session=True and everything in its process group."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(10)


def kill_pid_files(*paths: Path) -> None:
    for p in paths:
        with contextlib.suppress(OSError, ValueError):
            pid = int(p.read_text().strip())
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def driver(args: list[str], env: dict[str, str], log: Path, sigint_ignored: bool = False) -> subprocess.Popen[bytes]:
    """`python -m services.train ARGS` in its own session (so the test can stop the whole tree).

    `sigint_ignored`: start it with SIGINT ignored (`trap "" INT`, then exec), as a background
    job of a non-interactive shell inherits it; the driver must still stop on SIGINT.
    """
    logf = log.open("ab")
    cmd = [PY, "-m", "services.train", *args]
    if sigint_ignored:
        cmd = ["/bin/sh", "-c", 'trap "" INT; exec "$0" "$@"', *cmd]
    return subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=logf,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def base_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def assert_exactly_once(seqs: dict[int, list[int]], expected_counts: dict[int, int]) -> None:
    """Each actor's stored seqs are 0..n-1, each once, n = what the actor reported."""
    for actor, n in expected_counts.items():
        assert seqs.get(actor, []) == list(range(n)), (actor, n, seqs.get(actor))
    assert set(seqs) <= set(expected_counts)


def publisher_for(cfg: TrainConfig, env: Any) -> tuple[Any, Any, int]:
    from silo.distributed.weights_service import WeightPublisher, serve_weights

    agent = SiloAgent.for_env(cfg, env)
    pub = WeightPublisher(config_json=json.dumps(cfg.to_dict()))
    weights = agent.inference_weights()
    weights.update(control_tensors(0.5, False, 7))
    pub.publish(weights, learner_step=0)
    server, port = serve_weights(pub, token="")
    return pub, server, port


# -- fast tests ------------------------------------------------------------------------------
def test_control_tensors_demos_and_outcomes(tmp_path: Path) -> None:
    w = control_tensors(0.25, True, 12)
    state = read_control(w)
    assert (state.epsilon, state.random_actions, state.episodes) == (0.25, True, 12)
    assert read_control({}).epsilon == 1.0
    agent = SiloAgent(TrainConfig(), 6, 3, 25)
    agent.load_weights({**agent.inference_weights(), **w}, strict=False)  # control keys are ignored

    demos = point_demos(3, 0)
    path = save_demo_positions(tmp_path / "d.npz", demos)
    back = load_demo_positions(path)
    assert len(back) == 3 and all(np.array_equal(a, b) for a, b in zip(demos, back, strict=True))
    with pytest.raises(FileNotFoundError):
        load_demo_positions(tmp_path / "missing.npz")
    real = ROOT / "data" / "obstacle-push-test.h5"  # made by `make data`; HDF5 goes through silo.demos.format
    if real.is_file():
        positions = load_demo_positions(real)
        assert positions and all(p.ndim == 2 and p.shape[1] == 3 for p in positions)

    from silo.rollout import rollout

    env = PointReachEnv()
    rng = np.random.default_rng(0)
    for demo in point_demos(5, 3):
        res = rollout(env, demo, agent.meta, agent.low, window_size=5, threshold_m=0.02, greedy=False, rng=rng)
        assert episode_outcome(res.meta) == (len(res.chosen), res.subgoals_reached, res.success)


def test_control_plane(redis_server: str) -> None:
    ctl = ControlPlane(connect(redis_server), "t")
    try:
        assert ctl.stop_requested() is None
        ctl.request_stop("because")
        assert ctl.stop_requested() == "because"
        ctl.r.hset("t:stats", "episodes", 10)
        assert ctl.lead() == 10
        ctl.set_progress(consumed_n=7, env_steps=70)
        assert ctl.lead() == 3 and ctl.progress()["env_steps"] == 70
        ctl.push_eval({"env_steps": 5, "success_rate": 0.5})
        assert ctl.evals(0) == [{"env_steps": 5, "success_rate": 0.5}] and ctl.evals(1) == []
        ctl.register_endpoint("actor-0", "127.0.0.1:1")
        ctl.reset(endpoints=False)
        assert ctl.stop_requested() is None and ctl.endpoints() == {"actor-0": "127.0.0.1:1"}
    finally:
        ctl.r.close()


class FlakyEnv(PointReachEnv):
    """PointReachEnv whose step raises on every 40th call of the process (a crashing simulator)."""

    calls = 0

    def step(self, action: np.ndarray) -> Any:
        FlakyEnv.calls += 1
        if FlakyEnv.calls % 40 == 0:
            raise RuntimeError("simulated MuJoCo instability")
        return super().step(action)


@pytest.mark.timeout(120)
def test_worker_stores_each_episode_once_through_a_redis_crash_and_env_failures(
    redis_proc: RedisProcess, redis_server: str, tmp_path: Path
) -> None:
    from services.actor import RolloutWorker

    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test)
    _pub, server, port = publisher_for(cfg, PointReachEnv())
    workers: list[RolloutWorker] = []
    try:
        w = RolloutWorker(
            cfg.to_dict(), 3, f"127.0.0.1:{port}", redis_server, "", 0, env_factory=FlakyEnv, weights_every=2
        )
        workers.append(w)
        assert w.start_seq == 0
        # control tensors arrive with the weights
        result: dict[str, Any] = {}
        t = threading.Thread(target=lambda: result.update(w.run(max_episodes=40)), daemon=True)
        t.start()
        wait_for("5 inserts", lambda: w.inserted >= 5, 60)
        redis_proc.restart(hard=True)  # kill -9 + restart: the AOF (appendfsync always) has every ack
        t.join(90)
        assert not t.is_alive()
        assert result["episodes"] == 40 and result["seq"] == 40
        assert result["env_failures"] >= 1  # the env was rebuilt and the episode redone
        assert w.control.epsilon == 0.5 and w.control.random_actions is False
        assert w.agent.learned_meta.epsilon == 0.5
        families = scrape(f"127.0.0.1:{w.metrics_port}")
        assert families["silo_actor_env_steps"].samples[0].value == result["env_steps"]
        assert "silo_actor_env_step_seconds" in families and "silo_actor_inference_seconds" in families
        writer = RedisReplayWriter(redis_server)
        try:
            assert_exactly_once(writer.stored_seqs(), {3: 40})
            assert writer.server_stats()["episodes"] == 40
            assert writer.next_seq(3) == 40
        finally:
            writer.close()
        assert w.run(max_episodes=1)["seq"] == 41  # run() again (as after a resubmit): no new weights needed
        # the same actor id started again continues the seq, with another random stream
        w2 = RolloutWorker(cfg.to_dict(), 3, f"127.0.0.1:{port}", redis_server, "", -1, env_factory=FAKE_ENV)
        workers.append(w2)
        assert w2.start_seq == 41
        assert w2.run(max_episodes=2)["seq"] == 43
    finally:
        for w in workers:
            w.close()
        server.stop(None)


# -- slow tests: the real system -------------------------------------------------------------
@pytest.fixture
def ray_local() -> Iterator[None]:
    import ray

    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), old or "") if p)
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        configure_logging=False,
        _node_ip_address="127.0.0.1",
    )
    try:
        yield
    finally:
        ray.shutdown()
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_killed_actor_is_restarted_by_ray_and_continues_its_seq(
    ray_local: None, redis_proc: RedisProcess, redis_server: str, tmp_path: Path
) -> None:
    import ray

    from services.actor import remote_worker_class

    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test)
    _pub, server, port = publisher_for(cfg, PointReachEnv())
    ctl = ControlPlane(connect(redis_server), "silo")
    actor = None
    try:
        actor = remote_worker_class(num_cpus=0.5).remote(
            cfg.to_dict(), 0, f"127.0.0.1:{port}", redis_server, "", -1, redis_password=redis_proc.password,
            env_factory=FAKE_ENV,
        )  # fmt: skip
        # A fresh Ray worker imports torch and, at the first optimiser, torch._dynamo (sympy): about
        # 20 s on an idle 2-core machine, over 120 s when training runs share it.
        first = ray.get(actor.info.remote(), timeout=300)
        assert first["start_seq"] == 0 and not first["reconstructed"]
        run_ref = actor.run.remote()
        wait_for("5 stored episodes", lambda: len(stored_seqs(ctl.r).get(0, [])) >= 5, 60)
        os.kill(first["pid"], signal.SIGKILL)
        second = wait_for("the restarted actor", lambda: ray.get(actor.info.remote(), timeout=10), 300)
        assert second["pid"] != first["pid"] and second["reconstructed"]
        assert second["start_seq"] >= 5
        n_then = len(stored_seqs(ctl.r)[0])
        wait_for("episodes after the restart", lambda: len(stored_seqs(ctl.r)[0]) >= n_then + 5, 60)
        ctl.request_stop("test")
        final = ray.get(run_ref, timeout=60)  # the retried run() returns with the new life's counters
        assert final["pid"] == second["pid"] and final["start_seq"] == second["start_seq"]
        assert_exactly_once(stored_seqs(ctl.r), {0: final["seq"]})
    finally:
        if actor is not None:
            with contextlib.suppress(Exception):
                ray.kill(actor, no_restart=True)
        ctl.r.close()
        server.stop(None)


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_end_to_end_obstacle_push_with_metrics(redis_proc: RedisProcess, redis_server: str, tmp_path: Path) -> None:
    """`python -m services.train` on the real task: final_eval.json, metrics.csv, TensorBoard, every
    metrics endpoint parsed while it runs, and every actor's episodes stored exactly once. It is
    warm-started (`--init-weights`) from full weights whose normalisers have seen 1000 inputs: the
    learner's last checkpoint must count on from them."""
    train, test = push_demo_files(tmp_path)
    source = SiloAgent.for_env(TrainConfig(), build_env("obstacle-push")).weights()
    for k in source:
        leaf = k.rsplit(".", 1)[-1]
        if leaf in ("count", "total_sq", "std"):
            source[k] = torch.full_like(source[k], 1000.0 if leaf != "std" else 1.0)
    save_file(source, str(tmp_path / "init.safetensors"))
    cfg = TrainConfig(
        task="obstacle-push",
        steps=400,
        updates_per_episode=5,
        batch_size=32,
        warmup_episodes=2,
        random_action_episodes=2,
        eval_every=150,
        eval_num=1,
        checkpoint_every=100,
        train_demos=str(train),
        eval_demos=str(test),
        init_weights=str(tmp_path / "init.safetensors"),
        learner_processes=2,  # the learner's meta steps in a child process (silo.meta_worker)
    )
    out = tmp_path / "run"
    args = [*cfg_flags(cfg), "--out", str(out), "--actors", "2", "--metrics-port", "0", "--grpc-port", "0"]
    args += ["--redis-url", redis_server, "--no-progress"]
    proc = driver(args, base_env(), tmp_path / "driver.log")
    ctl = ControlPlane(connect(redis_server), "silo")
    expected = {  # role -> a metric it must export from the start
        "learner": "silo_learner_updates",
        "replay": "silo_replay_episodes",
        "evaluator": "silo_eval_next_env_steps",
        "actor-0": "silo_actor_env_steps",
        "actor-1": "silo_actor_env_steps",
    }
    scraped: dict[str, dict[str, Any]] = {}
    workers_seen: set[int] = set()
    try:
        # scrape each endpoint as soon as it registers (the run is short: some finish early)
        deadline = time.monotonic() + 300
        while len(scraped) < len(expected) and proc.poll() is None and time.monotonic() < deadline:
            workers_seen |= meta_worker_pids(proc.pid)
            for role, address in ctl.endpoints().items():
                if role in expected and role not in scraped:
                    try:
                        scraped[role] = scrape(address)
                    except OSError as exc:
                        raise AssertionError(f"{role} at {address}: {exc}") from exc
            time.sleep(0.3)
        assert set(scraped) == set(expected), (sorted(scraped), (tmp_path / "driver.log").read_text()[-3000:])
        for role, name in expected.items():
            assert name in scraped[role], (role, sorted(scraped[role]))
        assert "silo_learner_replay_episodes" in scraped["learner"] and "silo_limiter_diff" in scraped["learner"]
        assert scraped["replay"]["silo_replay_up"].samples[0].value == 1.0
        assert "silo_actor_env_step_seconds" in scraped["actor-0"]
        while proc.poll() is None and time.monotonic() < deadline + 60:
            workers_seen |= meta_worker_pids(proc.pid)
            time.sleep(0.3)
        rc = proc.wait(360)
        assert rc == 0, (tmp_path / "driver.log").read_text()[-4000:]
        assert workers_seen, "no silo.meta_worker process ran beside the learner"
        assert not meta_worker_pids(proc.pid), "the learner's meta worker outlived the run"
    finally:
        kill_group(proc)
        kill_pid_files(out / "learner.pid")
    final = json.loads((out / "final_eval.json").read_text())
    assert final["num_demos"] == 2 and 0.0 <= final["success_rate"] <= 1.0
    rows = (out / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("env_steps,") and rows[-1].split(",")[12] == "final"
    assert list((out / "tb").glob("events.out.tfevents.*"))
    run = json.loads((out / "run.json").read_text())
    assert run["learner_env_steps"] >= cfg.steps and run["learner_restarts"] == 0
    # the local runner's rule: updates_per_episode * (episodes - warmup_episodes + 1)
    assert run["learner_episodes"] >= 8 and run["learner_updates"] == 5 * (run["learner_episodes"] - 2 + 1)
    counts = {a["index"]: a["seq"] for a in run["actors"]}
    assert sum(counts.values()) >= 8 and all(a["inserted"] == a["seq"] for a in run["actors"])
    assert_exactly_once(stored_seqs(ctl.r), counts)
    assert ctl.stop_requested() is not None
    ctl.r.close()
    final_weights = load_file(str(out / "checkpoint" / "weights.safetensors"))
    count = float(final_weights["low.actor.inputs.obs_norm.count"])
    assert count == 1000.0 + 2 * run["learner_env_steps"]  # observations twice: own goals + HER


def meta_worker_pids(sid: int) -> set[int]:
    """Pids of live `python -m silo.meta_worker` processes in session `sid` (a driver's: other
    runs on the machine have their own)."""
    pids = set()
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        pid = int(cmdline.parent.name)
        try:
            args = cmdline.read_bytes().split(b"\0")
            if b"silo.meta_worker" in args and os.getsid(pid) == sid and alive(pid):
                pids.add(pid)
        except (OSError, ProcessLookupError):
            continue
    return pids


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_learner_kill9_resumes_from_checkpoint_then_ctrl_c_and_resume(tmp_path: Path) -> None:
    """Embedded Redis + local Ray. kill -9 the learner mid-run: the driver restarts it, it resumes
    from its checkpoint with the replay rebuilt from Redis (sizes equal to the checkpoint's). Then
    Ctrl-C the driver (everything stops), `--resume` finishes the run; each episode stored once."""
    train, test = fake_demo_files(tmp_path)
    # enough steps that the run cannot end between the restart check and the Ctrl-C, even on a quiet machine
    cfg = fake_cfg(train, test, steps=15000, updates_per_episode=20, batch_size=64, checkpoint_every=400)
    out = tmp_path / "run"
    password = "kill9-test-password"
    env = base_env(SILO_REDIS_PASSWORD=password, SILO_GRPC_TOKEN="kill9-test-token")
    args = [*cfg_flags(cfg), "--out", str(out), "--actors", "2", "--no-evaluator", "--metrics-port", "0"]
    args += ["--grpc-port", "0", "--env-factory", FAKE_ENV, "--no-progress"]
    log = tmp_path / "driver.log"
    procs: list[subprocess.Popen[bytes]] = []
    redis_after: RedisProcess | None = None
    try:
        # started with SIGINT ignored (as under a non-interactive shell's `&`), which the driver must override
        procs.append(driver(args, env, log, sigint_ignored=True))

        def ckpt_state() -> dict[str, Any]:
            return json.loads((out / "checkpoint" / "state.json").read_text())

        wait_for("a checkpoint with 16 episodes", lambda: ckpt_state()["replay_episodes"] >= 16, 240, 0.5)
        pid = int((out / "learner.pid").read_text())
        redis_pid = int((out / "redis" / "redis.pid").read_text())  # Redis deletes it on a clean stop
        os.kill(pid, signal.SIGKILL)
        wait_for("the learner to die", lambda: not alive(pid), 30)
        line = wait_for("the resumed learner", lambda: (out / "resume.jsonl").read_text().splitlines(), 240, 0.5)
        info = json.loads(line[0])
        assert info["rebuilt_replay_episodes"] == info["checkpoint_replay_episodes"] >= 16
        assert info["rebuilt_replay_steps"] == info["checkpoint_replay_steps"]
        assert info["rebuilt_meta_transitions"] == info["checkpoint_meta_transitions"]
        assert info["rebuilt_last_id"] == info["checkpoint_last_id"]
        assert info["redis_stored"] >= info["checkpoint_replay_episodes"]
        new_pid = int((out / "learner.pid").read_text())
        assert new_pid != pid
        resumed_at = info["env_steps"]
        wait_for("progress after the restart", lambda: ckpt_state()["env_steps"] > resumed_at, 240, 0.5)

        # Ctrl-C: a clean shutdown of the whole tree
        os.kill(procs[0].pid, signal.SIGINT)
        try:
            code = procs[0].wait(180)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the driver did not stop within 180 s of SIGINT:\n{log.read_text()[-3000:]}")
        assert code == 130, log.read_text()[-3000:]
        assert not alive(new_pid)
        assert not alive(redis_pid)
        assert not (out / "final_eval.json").exists()

        # resume to a little past the checkpoint: what is tested is that it continues, not its speed
        resume_steps = int(ckpt_state()["env_steps"]) + 2000
        # how the updates run may change on a resume (RESUME_FIELDS): the meta steps in a child process
        resume_args = [*args, "--resume", "--steps", str(resume_steps), "--learner-processes", "2"]
        procs.append(driver(resume_args, env, log))
        workers_seen: set[int] = set()
        deadline = time.monotonic() + 360
        while procs[1].poll() is None and time.monotonic() < deadline:
            workers_seen |= meta_worker_pids(procs[1].pid)
            time.sleep(0.3)
        assert procs[1].wait(360) == 0, log.read_text()[-3000:]
        assert workers_seen, "the resumed learner ran no meta worker"
        assert json.loads((out / "checkpoint" / "config.json").read_text())["learner_processes"] == 2
    finally:
        for p in procs:
            kill_group(p)
        kill_pid_files(out / "learner.pid", out / "redis" / "redis.pid")
    lines = [json.loads(x) for x in (out / "resume.jsonl").read_text().splitlines()]
    assert len(lines) == 2
    for x in lines:
        assert x["rebuilt_replay_episodes"] == x["checkpoint_replay_episodes"]
        assert x["rebuilt_replay_steps"] == x["checkpoint_replay_steps"]
    final = json.loads((out / "final_eval.json").read_text())
    assert final["num_demos"] == 3
    run = json.loads((out / "run.json").read_text())
    assert run["learner_env_steps"] >= resume_steps
    assert 0 < run["start_env_steps"] < run["learner_env_steps"]  # the resume's rate counts its own steps only
    assert all(a["start_seq"] > 0 for a in run["actors"])  # the second run's actors continued their seqs
    # every acknowledged episode of both runs is in the (restarted) Redis exactly once
    try:
        redis_after = start_local_redis(dir=out / "redis", password=password)
        client = redis_after.client()
        counts = {a["index"]: a["seq"] for a in run["actors"]}
        assert_exactly_once(stored_seqs(client), counts)
        client.close()
    finally:
        if redis_after is not None:
            redis_after.stop()


def session_alive(sid: int) -> list[int]:
    """Pids of live (non-zombie) processes in session `sid`."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            with contextlib.suppress(OSError, ProcessLookupError):
                if os.getsid(int(d.name)) == sid and alive(int(d.name)):
                    pids.append(int(d.name))
    return pids


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_sigterm_stops_the_driver_and_everything_it_started(tmp_path: Path) -> None:
    """SIGTERM (`docker stop`, `ray job stop`, `kill`) to a running driver shuts it down as Ctrl-C
    does: exit 130, the learner, the redis-server and Ray's processes gone. (`ray.init` replaces
    the driver's SIGTERM handler with one that ends the process at once; the driver puts its own back.)"""
    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test, steps=15000, updates_per_episode=5, batch_size=32, checkpoint_every=200)
    out = tmp_path / "run"
    args = [*cfg_flags(cfg), "--out", str(out), "--actors", "1", "--no-evaluator", "--metrics-port", "0"]
    args += ["--grpc-port", "0", "--env-factory", FAKE_ENV, "--no-progress"]
    log = tmp_path / "driver.log"
    proc = driver(args, base_env(), log)
    try:
        wait_for("a checkpoint", lambda: (out / "checkpoint" / "state.json").is_file(), 240, 0.5)
        learner_pid = int((out / "learner.pid").read_text())
        redis_pid = int((out / "redis" / "redis.pid").read_text())
        os.kill(proc.pid, signal.SIGTERM)
        try:
            code = proc.wait(180)
        except subprocess.TimeoutExpired:
            pytest.fail(f"the driver did not stop within 180 s of SIGTERM:\n{log.read_text()[-3000:]}")
        assert code == 130, log.read_text()[-3000:]
        assert not alive(learner_pid)
        assert not alive(redis_pid)
        # the redis-server runs in a session of its own; Ray's processes share the driver's
        wait_for("Ray's processes to exit", lambda: not session_alive(proc.pid), 60, 0.5)
        assert not (out / "final_eval.json").exists()
    finally:
        kill_group(proc)
        kill_pid_files(out / "learner.pid", out / "redis" / "redis.pid")


@contextlib.contextmanager
def ray_head(tmp_path: Path, env: dict[str, str], out: Path) -> Iterator[str]:
    """A `ray start --head --block` with its dashboard (job API) on a free port; yields its address.
    On exit the head's process group is stopped and the run in `out` cleaned up."""
    gcs, dash = free_port(), free_port()
    head = subprocess.Popen(
        [RAY_BIN, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(gcs), "--num-cpus", "2"]
        + ["--include-dashboard", "true", "--dashboard-host", "127.0.0.1"]
        + ["--dashboard-port", str(dash), "--disable-usage-stats", "--block"]
        # its own agent ports: the defaults (52365, ...) may be held by another Ray on this host
        + ["--dashboard-agent-listen-port", str(free_port()), "--dashboard-agent-grpc-port", str(free_port())],
        cwd=tmp_path,
        env=env,
        stdout=(tmp_path / "head.log").open("wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    address = f"http://127.0.0.1:{dash}"
    try:
        wait_for("the Ray dashboard", lambda: http_answers(f"{address}/api/version"), 180, 1.0)
        yield address
    finally:
        kill_group(head, grace_s=20)
        kill_pid_files(out / "learner.pid", out / "redis" / "redis.pid")
        current = Path("/tmp/ray/ray_current_cluster")  # a bare ray.init() would try to join the dead head
        with contextlib.suppress(OSError):
            if current.read_text().strip().endswith(f":{gcs}"):
                current.unlink()


RAY_BIN = str(Path(PY).parent / "ray")


def job_env() -> dict[str, str]:
    env = base_env()
    env.pop("PYTHONPATH")  # the job finds the code through its working_dir
    env["PATH"] = f"{Path(PY).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


def submit(
    address: str, env: dict[str, str], train_args: list[str], wait: bool = True
) -> subprocess.CompletedProcess[str]:
    """The documented command: `silo job submit --address URL [--no-wait] -- TRAIN_ARGS` (it
    uploads only the silo and services packages, generated gRPC code included)."""
    silo = str(Path(PY).parent / "silo")
    cmd = [silo, "job", "submit", "--address", address, *([] if wait else ["--no-wait"]), "--", *train_args]
    done = subprocess.run(
        cmd, cwd=ROOT, env={**env, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


def job_args(cfg: TrainConfig, out: Path) -> list[str]:
    args = [*cfg_flags(cfg), "--out", str(out), "--ray-address", "auto", "--actors", "2", "--no-evaluator"]
    return args + ["--metrics-port", "0", "--grpc-port", "0", "--env-factory", FAKE_ENV, "--no-progress"]


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(420)
def test_ray_job_submit_to_a_ray_head(tmp_path: Path) -> None:
    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test, steps=300)
    env, out = job_env(), tmp_path / "run"
    with ray_head(tmp_path, env, out) as address:
        done = submit(address, env, job_args(cfg, out))
        job_id = re.search(r"Job '(raysubmit_\w+)' succeeded", done.stdout + done.stderr)
        assert job_id, done.stdout[-2000:]
        from ray.job_submission import JobStatus, JobSubmissionClient

        assert JobSubmissionClient(address).get_job_status(job_id.group(1)) == JobStatus.SUCCEEDED
        assert json.loads((out / "final_eval.json").read_text())["num_demos"] == 3


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ray_job_stop_then_resubmit_with_auto_resume(tmp_path: Path) -> None:
    """`ray job stop` (SIGTERM to the job's processes, SIGKILL after Ray's 3 s default): the
    learner checkpoints, the embedded redis-server flushes and exits, nothing is left running;
    resubmitting with `--auto-resume` continues from the checkpoint with the replay rebuilt whole."""
    from ray.job_submission import JobStatus, JobSubmissionClient

    train, test = fake_demo_files(tmp_path)
    cfg = fake_cfg(train, test, steps=15000, checkpoint_every=200)
    env, out = job_env(), tmp_path / "run"
    with ray_head(tmp_path, env, out) as address:
        client = JobSubmissionClient(address)
        done = submit(address, env, [*job_args(cfg, out), "--auto-resume"], wait=False)
        job_id = re.search(r"raysubmit_\w+", done.stdout + done.stderr)
        assert job_id, done.stdout[-2000:]

        def state() -> dict[str, Any]:
            return json.loads((out / "checkpoint" / "state.json").read_text())

        wait_for("a checkpoint with 8 episodes", lambda: state()["replay_episodes"] >= 8, 300, 0.5)
        learner_pid = int((out / "learner.pid").read_text())
        redis_pid = int((out / "redis" / "redis.pid").read_text())
        stop = subprocess.run(
            [RAY_BIN, "job", "stop", "--address", address, job_id.group(0)],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert stop.returncode == 0, stop.stdout[-2000:] + stop.stderr[-2000:]
        wait_for("the job to be stopped", lambda: client.get_job_status(job_id.group(0)) == JobStatus.STOPPED, 60)
        wait_for("the learner to exit", lambda: not alive(learner_pid), 30)
        wait_for("the redis-server to exit", lambda: not alive(redis_pid), 30)
        stopped_at = state()
        assert not (out / "final_eval.json").exists()

        resume_steps = int(stopped_at["env_steps"]) + 1000
        again = submit(address, env, [*job_args(cfg, out), "--auto-resume", "--steps", str(resume_steps)])
        assert re.search(r"Job 'raysubmit_\w+' succeeded", again.stdout + again.stderr), again.stdout[-3000:]
    lines = [json.loads(x) for x in (out / "resume.jsonl").read_text().splitlines()]
    assert lines, "the resubmitted job did not resume"
    assert lines[-1]["env_steps"] >= stopped_at["env_steps"]
    assert lines[-1]["rebuilt_replay_episodes"] == lines[-1]["checkpoint_replay_episodes"] >= 8
    assert json.loads((out / "run.json").read_text())["learner_env_steps"] >= resume_steps
    assert json.loads((out / "final_eval.json").read_text())["num_demos"] == 3


def test_cli_distributed_flags_parse() -> None:
    from services.cli import build_parser

    args = build_parser().parse_args(["train", "--out", "x", "--distributed", "--actors", "3", "--grpc-port", "0"])
    assert args.distributed and args.actors == 3 and args.grpc_port == 0 and args.metrics_port == 9100
    from services.driver.options import options_from_args

    opts = options_from_args(args)
    assert opts.actors == 3 and opts.redis_url is None and opts.ray_address is None


def test_learner_checkpoint_roundtrip_without_replay(tmp_path: Path) -> None:
    from silo.distributed.learner_checkpoint import load_learner_checkpoint, save_learner_checkpoint

    cfg = TrainConfig(seed=1)
    a = SiloAgent(cfg, 6, 3, 25)
    a.episodes, a.env_steps, a.updates = 4, 100, 9
    save_learner_checkpoint(a, tmp_path / "ck", {"mirror": {"last_id": "1-0", "last_n": 4}})
    assert not (tmp_path / "ck" / "replay.npz").exists()
    b = SiloAgent(dataclasses_replace(cfg, seed=2), 6, 3, 25)
    state = load_learner_checkpoint(b, tmp_path / "ck")
    assert state["mirror"]["last_n"] == 4 and (b.episodes, b.env_steps, b.updates) == (4, 100, 9)
    for k, v in a.weights().items():
        assert torch.equal(v, b.weights()[k]), k


def dataclasses_replace(cfg: TrainConfig, **kw: Any) -> TrainConfig:
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_learner_summary_rates_count_this_process_only() -> None:
    """A learner that got no new episode (a run resumed at its budget for its final evaluation)
    reports 0.0 rates, not the whole run's steps over no time; one that did counts its own steps."""
    from types import SimpleNamespace

    from services.learner.reporting import Throughput, summary

    counts = SimpleNamespace(env_steps=578_439, episodes=13_877, updates=692_900)
    clock = Throughput(start=time.monotonic(), start_steps=578_439, resumed=True)
    idle = summary(counts, clock, time.monotonic(), weights_version=7, redis_errors=0, mirror={})
    assert (idle["env_steps_per_s"], idle["updates_per_s"], idle["train_wall_s"]) == (0.0, 0.0, 0.0)
    assert idle["env_steps"] == 578_439
    clock.note_episode(time.monotonic() - 10.0, 578_439 - 1_000, 692_900 - 1_200)
    busy = summary(counts, clock, time.monotonic(), weights_version=7, redis_errors=0, mirror={})
    assert 90.0 < busy["env_steps_per_s"] <= 100.0 and 108.0 < busy["updates_per_s"] <= 120.0


def test_metrics_rows_of_earlier_weights_get_no_wall_time(tmp_path: Path) -> None:
    """After a resume, an evaluation of the previous learner's last weights (finished after it
    stopped) keeps its figures but gets blank `wall_s` / `steps_per_s`: the new process's clock and
    rate say nothing about those steps. Evaluations of this process's weights get both."""
    import csv
    from types import SimpleNamespace

    from services.learner.reporting import Throughput, eval_metrics_row
    from silo.metrics_csv import CSV_FIELDS, append_row, train_figures

    counts = SimpleNamespace(env_steps=401_000, episodes=9_000, updates=9_900)
    clock = Throughput(start=time.monotonic() - 10.0, start_steps=400_036, resumed=True)
    csv_path = tmp_path / "metrics.csv"
    result = {"success_rate": 0.5, "coverage": 0.4, "subgoal_reach_rate": 0.9, "mean_skip": 1.5}

    def row(version: int, env_steps: int) -> None:
        values = eval_metrics_row(
            result, "evaluator", version, env_steps, counts, clock, time.monotonic(), train_figures([]), {}
        )
        append_row(csv_path, values, CSV_FIELDS)

    row(9199, 400_036)  # the previous process's weights
    row(9300, 410_000)  # this process's
    clock = Throughput(start=clock.start, start_steps=0, resumed=False)  # a fresh run: every row is its own
    row(1, 10_000)
    rows = list(csv.DictReader(csv_path.open()))
    assert (rows[0]["wall_s"], rows[0]["steps_per_s"]) == ("", "")
    assert all(float(r["wall_s"]) >= 10.0 and float(r["steps_per_s"]) > 0 for r in rows[1:])
    assert [r["success_rate"] for r in rows] == ["0.5"] * 3 and rows[0]["weights_version"] == "9199"
