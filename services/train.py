"""The distributed SILO driver: Redis + learner process + Ray rollout actors + evaluator.

    python -m services.train --task obstacle-push --steps 200000 --actors 4 --out runs/push-d
    python -m services.train --out runs/push-d --resume                  # after a crash / Ctrl-C
    silo train --distributed --actors 4 --out runs/push-d ...             # the same
    ray job submit --address http://HEAD:8265 --working-dir . -- \\
        python -m services.train --ray-address auto --out /shared/runs/x ...

Takes every `silo train` config flag. What it runs:

1. Redis: with no `--redis-url`, a private `redis-server` in `<out>/redis` (AOF, `appendfsync
   always`, a random password unless $SILO_REDIS_PASSWORD is set; `start_local_redis`); a
   stale one left by a killed driver is stopped first (pid file). With `--redis-url` that
   server (password from $SILO_REDIS_PASSWORD).
2. Ray: with no `--ray-address`, a local Ray (`ray.init(num_cpus=..., include_dashboard=False)`);
   with one (`auto`, `ray://...`, `127.0.0.1:6379`) that cluster, e.g. from `ray job submit`.
3. The learner: `python -m services.learner` as a child process (log: `<out>/learner.log`),
   restarted up to `--learner-restarts` times when it dies (it resumes from its checkpoint and
   rebuilds its replay from Redis). It dies with the driver (PR_SET_PDEATHSIG).
4. `--actors` `RolloutWorker` Ray actors and one `Evaluator` (unless `--no-evaluator`), all
   restarted by Ray after a crash.
5. The replay stats Prometheus exporter (in this process).

It ends when the learner has trained `cfg.steps` env steps and written `final_eval.json`, or
on Ctrl-C / SIGINT / SIGTERM (also when started with SIGINT ignored, as `cmd &` in a script);
either way it stops the actors, the learner (which checkpoints), Ray (if it started it) and
Redis (if it started it: SIGTERM, so the AOF is flushed), in that order. The local redis-server
runs in a session of its own, so a terminal's Ctrl-C (sent to the whole process group) does not
stop it before the others; once the shutdown starts, no Redis command is retried (each step has
a bounded wait: actors 10 + 15 s, learner 60 s, Redis 30 s, then SIGKILL).

Ports (`--metrics-port` P, default 9100; P = 0 gives free ports everywhere): learner P, replay
stats P + 1, evaluator P + 2, actor i P + 10 + i; gRPC weights `--grpc-port` (default 50051,
0 = free). `<out>/run.json` lists what was used; `<out>/prometheus_targets.json` is a Prometheus
`file_sd_configs` file of the endpoints.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from silo.config import RESUME_FIELDS, TrainConfig, for_resume, given_fields
from silo.distributed.auth import TOKEN_ENV
from silo.distributed.control import ControlPlane
from silo.distributed.redis_server import RedisProcess, start_local_redis
from silo.distributed.replay_redis import PASSWORD_ENV, connect, redact_url
from silo.distributed.runtime import free_port, reachable_host

log = logging.getLogger("services.train")

ROOT = Path(__file__).resolve().parent.parent
"""The project root (what Ray workers need on their path in a local Ray)."""


@dataclass
class DistributedOptions:
    """How the distributed run is deployed (the learning itself is the `TrainConfig`)."""

    actors: int = 2
    metrics_port: int = 9100
    """Learner's Prometheus port P; replay stats P+1, evaluator P+2, actor i P+10+i; 0: free ports."""
    grpc_port: int = 50051
    """The learner's weight service port; 0: a free port (fixed for the run, so restarts reuse it)."""
    redis_url: str | None = None
    """None: start a local redis-server in <out>/redis."""
    ray_address: str | None = None
    """None: start a local Ray; else `ray.init(address=...)` (e.g. "auto" inside `ray job submit`)."""
    key_prefix: str = "silo"
    evaluator: bool = True
    env_factory: str | None = None
    """"module:callable" env for every process instead of `make_task(cfg.task)` (tests)."""
    actor_cpus: float | None = None
    """Ray CPUs per actor / evaluator; None: 1, or less so that all of them fit the cluster."""
    max_lead: int = 0
    """Actors pause while this many stored episodes are not consumed yet; 0: max(8, 4 * actors); -1: off."""
    weights_every: int = 10
    """Actors fetch weights at least every this many episodes (besides the watch stream)."""
    learner_restarts: int = 3
    """How often a learner that died is started again (it resumes from its checkpoint)."""
    host: str | None = None
    """Address the actors use for the learner and the local Redis; None: 127.0.0.1 on one node,
    else this node's IP (the servers then bind every interface)."""
    metrics_host: str = "127.0.0.1"
    """Interface the Prometheus endpoints bind (0.0.0.0 for a Prometheus on another host)."""
    progress: bool = True
    startup_timeout_s: float = 300.0
    """Seconds the learner may take to come up (torch import, env build, replay rebuild)."""
    prometheus_sd: str | None = None
    """Also write the Prometheus file_sd targets to this file (e.g. a volume Prometheus reads)."""


class _Run:
    """Everything one `run_distributed` call started, for a clean shutdown in reverse order."""

    def __init__(self) -> None:
        self.redis_proc: RedisProcess | None = None
        self.learner: subprocess.Popen[bytes] | None = None
        self.learner_log: Any = None
        self.actors: list[Any] = []
        self.evaluator: Any = None
        self.started_ray = False
        self.replay_metrics_port = -1
        self.ctl: ControlPlane | None = None
        self.pending: dict[Any, tuple[str, int]] = {}
        """Running `run()` calls: object ref -> ("actor", index) or ("evaluator", 0)."""
        self.stopping = threading.Event()
        """Set when the shutdown starts: the driver's Redis client stops retrying failed commands."""


def ensure_generated_code() -> None:
    """Generate the gRPC modules (`scripts/gen_proto.py`) when this checkout lacks them.

    `silo/_proto/silo/` is git-ignored, so `ray job submit --working-dir .` does not upload it;
    the job's driver generates it into the unpacked working dir, which the Ray workers of the same
    node share (other nodes: see docs/distributed.md). Needs grpcio-tools; raises ImportError
    with the generator's output if it cannot.
    """
    try:
        import silo._proto.silo.v1.weights_pb2  # noqa: F401

        return
    except ImportError:
        pass
    script = ROOT / "scripts" / "gen_proto.py"
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=str(ROOT))
    if done.returncode != 0:
        raise ImportError(f"generated gRPC code is missing and {script} failed:\n{done.stdout}{done.stderr}")
    import importlib

    importlib.invalidate_caches()
    log.info("generated the gRPC code into %s", ROOT / "silo" / "_proto")


def _pdeathsig() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _stop_stale_redis(data_dir: Path) -> None:
    """SIGTERM a redis-server left running on `data_dir` by a driver that was killed."""
    pidfile = data_dir / "redis.pid"
    try:
        pid = int(pidfile.read_text().strip())
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (OSError, ValueError):
        return
    if b"redis-server" not in cmdline:
        return
    log.warning("stopping a stale redis-server (pid %d) on %s", pid, data_dir)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    for _ in range(200):
        if not Path(f"/proc/{pid}").exists():
            return
        time.sleep(0.05)
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGKILL)


def _log_tail(path: Path, n: int = 30) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def _ray_init(opts: DistributedOptions, run: _Run) -> None:
    """Start (or join) Ray, keeping the caller's SIGTERM handler.

    `ray.init` replaces the driver's SIGTERM handler (Python's and, through its C++ core, the
    process's): a `docker stop` / `ray job stop` / `kill` would then end the driver on the spot and
    leave the redis-server, learner and actors it started behind. The handler that was set
    before (`sigterm_as_interrupt`'s, under the CLI) is put back once Ray is up.
    """
    import ray

    if ray.is_initialized():
        return
    saved = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
    try:
        if opts.ray_address:
            ray.init(address=opts.ray_address, log_to_driver=False)
            return
        # local Ray: workers must import `silo` and `services` from this checkout
        path = os.environ.get("PYTHONPATH", "")
        if str(ROOT) not in path.split(os.pathsep):
            os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), path) if p)
        ray.init(
            address="local",  # a new local instance, never a cluster some earlier `ray start` left behind
            num_cpus=max(os.cpu_count() or 1, opts.actors + int(opts.evaluator)),
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
            _node_ip_address="127.0.0.1",  # the embedded default stays on loopback
        )
        run.started_ray = True
    finally:
        if saved is not None:  # None: off the main thread, or a handler not set from Python
            signal.signal(signal.SIGTERM, saved)


def _advertise_host(opts: DistributedOptions) -> str:
    if opts.host:
        return opts.host
    import ray

    alive = [n for n in ray.nodes() if n.get("Alive")]
    if len(alive) <= 1:
        return "127.0.0.1"
    return str(ray.util.get_node_ip_address())


def _actor_cpus(opts: DistributedOptions) -> float:
    if opts.actor_cpus is not None:
        return opts.actor_cpus
    import ray

    total = float(ray.cluster_resources().get("CPU", 1.0))
    wanted = opts.actors + int(opts.evaluator)
    return round(min(1.0, total / max(wanted, 1)), 3)


def _ports(opts: DistributedOptions) -> dict[str, int]:
    p = opts.metrics_port
    return {
        "grpc": opts.grpc_port or free_port(),
        "learner_metrics": p if p < 0 else (p or free_port()),
        "replay_metrics": p if p < 0 else (p + 1 if p else 0),
        "evaluator_metrics": p if p < 0 else (p + 2 if p else 0),
        "actor_metrics_base": p if p < 0 else (p + 10 if p else 0),
    }


def _start_learner(out: Path, env: dict[str, str], args: list[str]) -> tuple[subprocess.Popen[bytes], Any]:
    logf = (out / "learner.log").open("ab")
    cmd = [sys.executable, "-m", "services.learner", "--out", str(out), *args]
    proc = subprocess.Popen(cmd, env=env, stdout=logf, stderr=subprocess.STDOUT, cwd=str(ROOT), preexec_fn=_pdeathsig)
    return proc, logf


def _wait_learner_ready(proc: subprocess.Popen[bytes], target: str, token: str, out: Path, timeout_s: float) -> None:
    """Return once the learner serves weights, or once it has exited (whatever its code: the
    caller's loop restarts a crashed learner and gives up on a configuration error or after
    `learner_restarts`); raise TimeoutError if it does neither within `timeout_s`.

    An exit is not an error here: the learner can be ready (and checkpointing) before this loop
    sees it, so a crash right then (a kill -9, the OOM killer) is an ordinary restartable crash.
    """
    import grpc

    from silo.distributed.weights_client import WeightClient

    deadline = time.monotonic() + timeout_s
    with WeightClient(target, token=token) as client:
        while True:
            if proc.poll() is not None:
                if proc.returncode != 0:
                    log.warning("the learner (pid %d) exited with %s while starting", proc.pid, proc.returncode)
                return
            try:
                if client.status(timeout_s=2.0).version >= 1:
                    return
            except grpc.RpcError:
                pass
            if time.monotonic() > deadline:
                raise TimeoutError(f"the learner did not come up in {timeout_s} s:\n{_log_tail(out / 'learner.log')}")
            time.sleep(0.2)


def _stop_learner(run: _Run, timeout_s: float = 60.0) -> None:
    proc = run.learner
    if proc is not None and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("the learner did not stop in %.0f s of SIGTERM; killing it", timeout_s)
            proc.kill()
            proc.wait(10.0)
    if run.learner_log is not None:
        run.learner_log.close()
        run.learner_log = None


def _shutdown(run: _Run, reason: str) -> None:
    """Stop everything `run` started (each step independent of the others' failures).

    A Ctrl-C / SIGTERM during the shutdown cuts only the step it interrupts short (the others
    still run, so Redis and Ray are not left behind); KeyboardInterrupt is raised at the end.
    """
    run.stopping.set()  # one attempt per Redis command from here on: Redis may be gone already
    steps: list[tuple[str, Callable[[], None]]] = []
    if run.ctl is not None:
        ctl = run.ctl
        steps.append(("stop key", lambda: ctl.request_stop(reason)))
    if run.actors or run.evaluator is not None:

        def stop_actors() -> None:
            import ray

            handles = [*run.actors, *([run.evaluator] if run.evaluator is not None else [])]
            with contextlib.suppress(Exception):
                ray.get([h.stop.remote() for h in handles], timeout=10)
            if run.pending:  # let each run() finish its episode and return before the kill
                with contextlib.suppress(Exception):
                    ray.wait(list(run.pending), num_returns=len(run.pending), timeout=15)
            for h in handles:
                with contextlib.suppress(Exception):
                    ray.kill(h, no_restart=True)
            run.actors, run.evaluator = [], None

        steps.append(("actors", stop_actors))
    steps.append(("learner", lambda: _stop_learner(run)))
    if run.replay_metrics_port >= 0:
        from silo.metrics import stop_metrics

        port = run.replay_metrics_port
        steps.append(("replay metrics", lambda: stop_metrics(port)))
    if run.started_ray:

        def stop_ray() -> None:
            import ray

            ray.shutdown()
            run.started_ray = False

        steps.append(("ray", stop_ray))
    if run.ctl is not None:
        ctl = run.ctl
        steps.append(("redis client", lambda: ctl.r.close()))
    if run.redis_proc is not None:
        rp = run.redis_proc
        steps.append(("redis", lambda: rp.stop(timeout_s=30.0)))
    interrupted = False
    for name, fn in steps:
        t = time.monotonic()
        try:
            fn()
        except KeyboardInterrupt:
            interrupted = True
            log.warning("shutdown step %r interrupted; going on with the next one", name)
        except Exception:
            log.warning("shutdown step %r failed", name, exc_info=True)
        log.info("shutdown step %r took %.1f s", name, time.monotonic() - t)
    if interrupted:
        raise KeyboardInterrupt


def _write_targets(out: Path, ctl: ControlPlane, replay: str | None, extra: str | None = None) -> dict[str, str]:
    """Write `<out>/prometheus_targets.json` (and `extra`, if given) in Prometheus file_sd format,
    atomically (Prometheus re-reads the file when it changes); returns role -> address."""
    endpoints = ctl.endpoints()
    if replay:
        endpoints["replay"] = replay
    groups = [{"targets": [addr], "labels": {"job": "silo", "role": role}} for role, addr in sorted(endpoints.items())]
    text = json.dumps(groups, indent=2)
    for path in [out / "prometheus_targets.json", *([Path(extra)] if extra else [])]:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return endpoints


def run_distributed(
    cfg: TrainConfig, out: Path, opts: DistributedOptions | None = None, resume: bool = False
) -> dict[str, Any]:
    """Train `cfg` with the distributed system until `cfg.steps`; returns the final evaluation.

    The returned dict is `final_eval.json` plus a "distributed" entry (actors' counters, learner
    restarts, wall seconds, env steps/s). `resume` continues the run in `out` (its checkpoint's
    config is used, with `cfg.steps`); without it `out` must not hold a run. Raises
    FileExistsError / FileNotFoundError for the run folder, RuntimeError when the learner fails
    more than `learner_restarts` times, KeyboardInterrupt on Ctrl-C (after the shutdown).
    """
    import ray

    ensure_generated_code()
    from services.actor import remote_worker_class
    from services.evaluator import remote_evaluator_class
    from silo.checkpoint import init_weights_file, read_config, read_state

    opts = opts or DistributedOptions()
    start_env_steps = 0  # where this driver's run starts counting env steps (a resume: the checkpoint's)
    if opts.actors < 1:
        raise ValueError(f"--actors must be >= 1, got {opts.actors}")
    if cfg.embedding_refresh_every > 0:
        raise ValueError(
            "config field 'embedding_refresh_every': refreshing the position predictor is a local-runner "
            "feature (`silo train` without --distributed); the distributed actors' frames do not reach the learner"
        )
    out = Path(out).resolve()
    ckpt = out / "checkpoint"
    if resume:
        if not (ckpt / "config.json").is_file():
            raise FileNotFoundError(f"{out} holds no checkpoint to resume")
        cfg = dataclasses.replace(read_config(ckpt), **{k: getattr(cfg, k) for k in RESUME_FIELDS})
        start_env_steps = int(read_state(ckpt)["env_steps"])
    elif ckpt.exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or pick another --out")
    elif cfg.init_weights:  # the learner (another process, cwd) reads it: check it here, absolute
        cfg = dataclasses.replace(cfg, init_weights=str(init_weights_file(cfg.init_weights).resolve()))
    out.mkdir(parents=True, exist_ok=True)
    # demo paths are read by other processes (other cwd, other nodes): make them absolute
    cfg = dataclasses.replace(
        cfg, train_demos=str(Path(cfg.train_demos).resolve()), eval_demos=str(Path(cfg.eval_demos).resolve())
    )
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    for path in (cfg.train_demos, cfg.eval_demos):
        if not Path(path).is_file():
            raise FileNotFoundError(f"demonstration file {path} not found (make it with `silo demos generate`)")

    run = _Run()
    t_start = time.monotonic()
    ports = _ports(opts)
    token = os.environ.get(TOKEN_ENV) or secrets.token_hex(16)
    try:
        _ray_init(opts, run)
        host = _advertise_host(opts)
        bind = "127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0"
        public = host if opts.metrics_host in ("0.0.0.0", "::") else None  # what a wildcard metrics bind advertises
        password = os.environ.get(PASSWORD_ENV) or None
        if opts.redis_url is None:
            password = password or secrets.token_hex(16)
            data = out / "redis"
            data.mkdir(parents=True, exist_ok=True)
            _stop_stale_redis(data)
            run.redis_proc = start_local_redis(
                dir=data,
                password=password,
                appendfsync="always",
                extra_config={"pidfile": str(data / "redis.pid"), "bind": bind},
                new_session=True,  # a Ctrl-C to the terminal's process group must not stop it first
            )
            redis_url = f"redis://{host}:{run.redis_proc.port}/0"
        else:
            redis_url = opts.redis_url
        run.ctl = ControlPlane(connect(redis_url, password, socket_timeout_s=10.0, stop=run.stopping), opts.key_prefix)
        if resume:
            run.ctl.clear_stop()  # the previous driver's "stop" must not stop the new actors
        else:
            run.ctl.reset()
        replay_host = opts.metrics_host
        if ports["replay_metrics"] >= 0:
            from silo.distributed.replay_metrics import serve_replay_metrics

            run.replay_metrics_port = serve_replay_metrics(
                redis_url, password, opts.key_prefix, host=replay_host, port=ports["replay_metrics"]
            )
        replay_addr = f"{reachable_host(opts.metrics_host, public)}:{run.replay_metrics_port}"
        if run.replay_metrics_port >= 0:
            run.ctl.register_endpoint("replay", replay_addr)

        env = dict(os.environ)
        env[TOKEN_ENV] = token
        if password:
            env[PASSWORD_ENV] = password
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
        learner_args = [
            "--redis-url",
            redis_url,
            "--key-prefix",
            opts.key_prefix,
            "--grpc-host",
            bind,
            "--grpc-port",
            str(ports["grpc"]),
            "--metrics-host",
            opts.metrics_host,
            "--metrics-port",
            str(ports["learner_metrics"]),
            "--advertise-host",
            reachable_host(opts.metrics_host, public),
            "--steps",
            str(cfg.steps),
            # how the updates run may change on a resume (RESUME_FIELDS): the learner takes it from here
            "--torch-threads",
            str(cfg.torch_threads),
            "--learner-threads",
            str(cfg.learner_threads),
            "--learner-processes",
            str(cfg.learner_processes),
        ]
        if opts.env_factory:
            learner_args += ["--env-factory", opts.env_factory]
        target = f"{host}:{ports['grpc']}"
        run.learner, run.learner_log = _start_learner(out, env, learner_args)

        # actors and evaluator start beside the learner (their first episode waits for its weights)
        cpus = _actor_cpus(opts)
        max_lead = opts.max_lead if opts.max_lead != 0 else max(8, 4 * opts.actors)
        worker_cls = remote_worker_class(num_cpus=cpus)
        cfg_dict = cfg.to_dict()
        # Secrets from the environment are read by the actors from theirs (set them on every node);
        # only secrets this driver generated travel as constructor arguments (Ray keeps those in its GCS).
        actor_token = None if os.environ.get(TOKEN_ENV) else token
        common: dict[str, Any] = {
            "key_prefix": opts.key_prefix,
            "redis_password": None if os.environ.get(PASSWORD_ENV) else password,
            "env_factory": opts.env_factory,
            "metrics_host": opts.metrics_host,
            "advertise_host": None,  # each process advertises its own node's address
        }
        for i in range(opts.actors):
            mport = ports["actor_metrics_base"] + i if ports["actor_metrics_base"] > 0 else ports["actor_metrics_base"]
            run.actors.append(
                worker_cls.remote(
                    cfg_dict,
                    i,
                    target,
                    redis_url,
                    actor_token,
                    mport,
                    weights_every=opts.weights_every,
                    max_lead=max(0, max_lead),
                    **common,
                )
            )
        pending = run.pending
        pending.update({a.run.remote(): ("actor", i) for i, a in enumerate(run.actors)})
        if opts.evaluator:
            ev_cls = remote_evaluator_class(num_cpus=cpus)
            run.evaluator = ev_cls.remote(
                cfg_dict, target, redis_url, actor_token, ports["evaluator_metrics"], **common
            )
            pending[run.evaluator.run.remote()] = ("evaluator", 0)
        _wait_learner_ready(run.learner, target, token, out, opts.startup_timeout_s)
        if run.learner.poll() is None:
            log.info("learner ready on %s (pid %d)", target, run.learner.pid)

        restarts, resubmits = 0, 0
        returned: dict[tuple[str, int], Any] = {}  # what each run() returned (its actor's counters)
        bar = None
        if opts.progress:
            from tqdm import tqdm

            bar = tqdm(total=cfg.steps, unit="step", smoothing=0.05, desc="env steps (learner)")
        targets_at = time.monotonic() - 8.0
        while True:
            rc = run.learner.poll()
            if rc is not None:
                if rc == 0:
                    break
                if rc == 2 or restarts >= opts.learner_restarts:  # 2: a configuration error, not a crash
                    raise RuntimeError(f"the learner exited with {rc}:\n{_log_tail(out / 'learner.log')}")
                restarts += 1
                log.warning("the learner exited with %s; restart %d of %d", rc, restarts, opts.learner_restarts)
                if run.learner_log is not None:
                    run.learner_log.close()
                run.learner, run.learner_log = _start_learner(out, env, learner_args)
                _wait_learner_ready(run.learner, target, token, out, opts.startup_timeout_s)
                if run.learner.poll() is None:
                    log.info("restarted learner ready on %s (pid %d)", target, run.learner.pid)
                continue
            done = ray.wait(list(pending), num_returns=len(pending), timeout=0)[0] if pending else []
            for ref in done:
                kind, i = pending.pop(ref)
                try:
                    returned[(kind, i)] = ray.get(ref)
                    stopped = run.ctl.stop_requested() is not None
                except Exception as exc:  # an application error in run(); Ray restarts crashed processes itself
                    log.warning("%s %d failed: %s", kind, i, exc)
                    stopped = False
                if not stopped and resubmits < 10 * (opts.actors + 1):
                    resubmits += 1
                    handle = run.actors[i] if kind == "actor" else run.evaluator
                    pending[handle.run.remote()] = (kind, i)
            if time.monotonic() - targets_at > 10.0:  # endpoints move when processes restart
                with contextlib.suppress(Exception):
                    _write_targets(out, run.ctl, replay_addr, opts.prometheus_sd)
                targets_at = time.monotonic()
            if bar is not None:
                with contextlib.suppress(Exception):
                    steps = int(run.ctl.progress().get("env_steps", 0))
                    bar.update(max(0, min(steps, cfg.steps) - bar.n))
            time.sleep(0.5)
        if bar is not None:
            bar.close()
        final: dict[str, Any] = json.loads((out / "final_eval.json").read_text())
        run.ctl.request_stop("done")
        # each run() returns after its current episode, with the actor's final counters
        for ref, (kind, i) in pending.items():
            try:
                returned[(kind, i)] = ray.get(ref, timeout=120)
            except Exception as exc:
                log.warning("%s %d did not stop cleanly: %s", kind, i, exc)
        infos: list[Any] = [returned.get(("actor", i), {}) for i in range(len(run.actors))]
        progress = run.ctl.progress()
        wall = time.monotonic() - t_start
        summary = {
            "actors": infos,
            "learner_restarts": restarts,
            "run_resubmits": resubmits,
            "wall_s": round(wall, 2),
            "learner_env_steps": int(progress.get("env_steps", 0)),
            "learner_episodes": int(progress.get("episodes", 0)),
            "learner_updates": int(progress.get("updates", 0)),
            "actor_env_steps": int(sum(i.get("env_steps", 0) for i in infos)),
            "start_env_steps": start_env_steps,
            # this driver's own steps: a resumed run's earlier steps took another driver's wall time
            "env_steps_per_s": round((float(progress.get("env_steps", 0)) - start_env_steps) / max(wall, 1e-9), 2),
        }
        endpoints = _write_targets(out, run.ctl, replay_addr, opts.prometheus_sd)
        (out / "run.json").write_text(
            json.dumps(
                {
                    "grpc": target,
                    "redis": redact_url(redis_url),
                    "ray_address": opts.ray_address or "local",
                    "ports": ports,
                    "endpoints": endpoints,
                    **summary,
                },
                indent=2,
            )
        )
        return {**final, "distributed": summary}
    finally:
        _shutdown(run, "driver exiting")


# -- command line ----------------------------------------------------------------------------
def add_distributed_flags(p: argparse.ArgumentParser, *, full: bool = True) -> None:
    """The deployment flags (`full=False`: the subset `silo train --distributed` offers)."""
    p.add_argument("--actors", type=int, default=2, help="rollout actors (default: 2)")
    p.add_argument("--metrics-port", type=int, default=9100, help="learner's Prometheus port P; see docs (0: free)")
    p.add_argument("--grpc-port", type=int, default=50051, help="learner's weight service port (0: free)")
    p.add_argument("--redis-url", default=None, help="replay Redis (default: a local redis-server in <out>/redis)")
    p.add_argument("--ray-address", default=None, help="Ray cluster to join, e.g. auto (default: a local Ray)")
    if not full:
        return
    p.add_argument("--key-prefix", default="silo", help="Redis key prefix of the run's replay")
    p.add_argument("--no-evaluator", action="store_true", help="no periodic evaluation actor")
    p.add_argument("--actor-cpus", type=float, default=None, help="Ray CPUs per actor (default: fit the cluster)")
    p.add_argument("--max-lead", type=int, default=0, help="actor back-pressure in episodes (0: auto, -1: off)")
    p.add_argument("--weights-every", type=int, default=10, help="actors poll weights every N episodes")
    p.add_argument("--learner-restarts", type=int, default=3)
    p.add_argument("--host", default=None, help="address actors use for the learner / local Redis")
    p.add_argument("--metrics-host", default="127.0.0.1", help="interface of the Prometheus endpoints")
    p.add_argument("--prometheus-sd", default=None, help="also write the Prometheus file_sd targets here")
    p.add_argument("--env-factory", default=None, help=argparse.SUPPRESS)


def options_from_args(args: argparse.Namespace) -> DistributedOptions:
    """`DistributedOptions` from `add_distributed_flags` flags (missing ones keep their defaults)."""
    d = DistributedOptions()

    def get(name: str, default: Any) -> Any:
        return getattr(args, name, default)

    return DistributedOptions(
        actors=int(args.actors),
        metrics_port=int(args.metrics_port),
        grpc_port=int(args.grpc_port),
        redis_url=args.redis_url,
        ray_address=args.ray_address,
        key_prefix=str(get("key_prefix", d.key_prefix)),
        evaluator=not get("no_evaluator", False),
        env_factory=get("env_factory", d.env_factory),
        actor_cpus=get("actor_cpus", d.actor_cpus),
        max_lead=int(get("max_lead", d.max_lead)),
        weights_every=int(get("weights_every", d.weights_every)),
        learner_restarts=int(get("learner_restarts", d.learner_restarts)),
        host=get("host", d.host),
        metrics_host=str(get("metrics_host", d.metrics_host)),
        progress=not get("no_progress", False),
        prometheus_sd=get("prometheus_sd", d.prometheus_sd),
    )


def build_parser() -> argparse.ArgumentParser:
    from silo.cli import _add_config_flags

    p = argparse.ArgumentParser(prog="python -m services.train", description=__doc__.split("\n\n")[0])
    _add_config_flags(p)
    p.add_argument("--out", required=True, help="run folder (metrics, TensorBoard, checkpoints, redis/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--auto-resume", action="store_true", help="continue the run in --out if it holds one, else start it"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_distributed_flags(p)
    return p


def config_from_args(args: argparse.Namespace) -> TrainConfig:
    """The flags' config; with --resume the checkpoint's, with the flags of `RESUME_FIELDS` (--steps,
    --torch-threads, --learner-threads, --learner-processes) on top."""
    from silo.checkpoint import read_config
    from silo.cli import _config_from_args

    if args.resume:
        ckpt = Path(args.out) / "checkpoint"
        # no checkpoint: run_distributed says so
        saved = read_config(ckpt) if (ckpt / "config.json").is_file() else TrainConfig()
        return for_resume(saved, given_fields(args))
    return _config_from_args(args)


def sigterm_as_interrupt() -> None:
    """Make SIGTERM (`docker stop`, `ray job stop`, `kill`) and SIGINT (Ctrl-C) raise
    KeyboardInterrupt in the main thread, so `run_distributed` shuts everything down.

    SIGINT is set explicitly too: Python keeps SIGINT ignored when the process inherits it
    ignored (a background job `cmd &` of a non-interactive shell: scripts, CI and job runners),
    and the driver would then ignore Ctrl-C / `kill -INT` and go on training to the end.
    """

    def on_sigterm(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    sigterm_as_interrupt()
    if args.auto_resume and (Path(args.out) / "checkpoint" / "config.json").is_file():
        args.resume = True
    try:
        result = run_distributed(config_from_args(args), Path(args.out), options_from_args(args), resume=args.resume)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    print(json.dumps({k: result[k] for k in ("success_rate", "coverage", "subgoal_reach_rate", "num_demos")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
