"""`run_distributed`: one distributed run, as the wiring of the driver's named steps."""

from __future__ import annotations

import json
import logging
import os
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.driver.fleet import place_actors
from services.driver.learner_process import LearnerProcess
from services.driver.local_redis import start_run_redis
from services.driver.options import DistributedOptions
from services.driver.ports import plan_ports
from services.driver.project import ROOT, ensure_generated_code
from services.driver.prometheus_sd import write_targets
from services.driver.ray_cluster import advertise_host, start_ray
from services.driver.redis_watch import RedisWatch
from services.driver.run_folder import check_options, prepare_run_folder
from services.driver.run_status import finished_run
from services.driver.shutdown import Started, shutdown
from services.driver.summary import run_summary, write_run_json
from services.driver.supervisor import Supervisor
from services.learner.options import LearnerOptions
from silo.config import TrainConfig
from silo.distributed.auth import TOKEN_ENV
from silo.distributed.control import ControlPlane
from silo.distributed.replay_redis import PASSWORD_ENV, connect
from silo.distributed.runtime import reachable_host

log = logging.getLogger("services.train")


@dataclass(frozen=True)
class Network:
    """Where the run's servers listen and what they advertise."""

    host: str
    """The address others reach this node's servers at."""
    bind: str
    """The interface the learner's gRPC server and the local Redis bind (loopback on one node)."""
    public: str | None
    """What a wildcard metrics bind advertises (None: the metrics host itself)."""

    @staticmethod
    def of(opts: DistributedOptions) -> Network:
        host = advertise_host(opts)
        bind = "127.0.0.1" if host in ("127.0.0.1", "localhost") else "0.0.0.0"
        return Network(host, bind, host if opts.metrics_host in ("0.0.0.0", "::") else None)


@dataclass(frozen=True)
class Secrets:
    """The run's gRPC token and Redis password, and whether this driver generated them (only
    generated ones are handed to the actors: the others are in every node's environment)."""

    token: str
    password: str | None
    token_generated: bool
    password_generated: bool

    @staticmethod
    def of(opts: DistributedOptions) -> Secrets:
        token, password = os.environ.get(TOKEN_ENV), os.environ.get(PASSWORD_ENV) or None
        local_redis = opts.redis_url is None
        return Secrets(
            token=token or secrets.token_hex(16),
            password=password or (secrets.token_hex(16) if local_redis else None),
            token_generated=not token,
            password_generated=password is None and local_redis,
        )

    def child_env(self) -> dict[str, str]:
        """This process's environment with the secrets and the project on PYTHONPATH (the learner's)."""
        env = dict(os.environ)
        env[TOKEN_ENV] = self.token
        if self.password:
            env[PASSWORD_ENV] = self.password
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
        return env


def start_replay(
    run: Started,
    out: Path,
    opts: DistributedOptions,
    net: Network,
    keys: Secrets,
    resume: bool,
    deadline_unix: float | None = None,
) -> str:
    """The replay's Redis (the local one started, or `--redis-url`) and the run's control keys
    (a new run's reset; a resumed run's old "stop" and deadline cleared; `deadline_unix`, when
    the run has a time budget, set for the learner); returns the Redis URL."""
    if opts.redis_url is None:
        assert keys.password is not None
        run.redis_proc, redis_url = start_run_redis(out, keys.password, net.host, net.bind)
    else:
        redis_url = opts.redis_url
    client = connect(redis_url, keys.password, socket_timeout_s=10.0, stop=run.stopping)
    run.ctl = ctl = ControlPlane(client, opts.key_prefix)
    if resume:
        run.ctl.clear_stop()  # the previous driver's "stop" must not stop the new actors
        run.ctl.clear_deadline()
    else:
        run.ctl.reset()
    if deadline_unix is not None:
        run.ctl.set_deadline(deadline_unix)
    if run.redis_proc is not None:
        run.redis_watch = RedisWatch(run.redis_proc, lambda _down_s: ctl.count_restart("redis")).start()
    return redis_url


def serve_replay_stats(
    run: Started, redis_url: str, keys: Secrets, opts: DistributedOptions, port: int, net: Network
) -> str:
    """The replay stats Prometheus exporter, in this process (`port` < 0: none); returns its address."""
    assert run.ctl is not None
    if port >= 0:
        from silo.distributed.replay_metrics import serve_replay_metrics

        run.replay_metrics_port = serve_replay_metrics(
            redis_url, keys.password, opts.key_prefix, host=opts.metrics_host, port=port
        )
    addr = f"{reachable_host(opts.metrics_host, net.public)}:{run.replay_metrics_port}"
    if run.replay_metrics_port >= 0:
        run.ctl.register_endpoint("replay", addr)
    return addr


def start_learner(
    out: Path, opts: DistributedOptions, ports: dict[str, int], net: Network, redis_url: str, keys: Secrets
) -> LearnerProcess:
    """The learner process of the run (it reads the run's config from `<out>/config.json`)."""
    learner_opts = LearnerOptions(
        redis_url=redis_url,
        key_prefix=opts.key_prefix,
        grpc_host=net.bind,
        grpc_port=ports["grpc"],
        metrics_host=opts.metrics_host,
        metrics_port=ports["learner_metrics"],
        advertise_host=reachable_host(opts.metrics_host, net.public),
        env_factory=opts.env_factory,
    )
    learner = LearnerProcess(out, learner_opts, keys.child_env(), f"{net.host}:{ports['grpc']}", keys.token)
    learner.start()
    return learner


def finish(
    run: Started,
    supervisor: Supervisor,
    out: Path,
    opts: DistributedOptions,
    *,
    redis_url: str,
    replay_addr: str,
    ports: dict[str, int],
    t_start: float,
    start_env_steps: int,
) -> dict[str, Any]:
    """Stop the actors' work, write `run.json`; returns `final_eval.json` with the "distributed" summary."""
    assert run.ctl is not None and run.learner is not None
    final: dict[str, Any] = json.loads((out / "final_eval.json").read_text())
    run.ctl.request_stop("done")
    supervisor.drain()
    infos = [supervisor.returned.get(("actor", i), {}) for i in range(len(run.fleet.actors))]
    summary = run_summary(
        infos,
        run.ctl.progress(),
        supervisor.restarts,
        supervisor.resubmits,
        time.monotonic() - t_start,
        start_env_steps,
    )
    summary["restarts"] = run.ctl.restarts()
    if run.redis_watch is not None:
        summary["redis_worst_down_s"] = round(run.redis_watch.worst_down_s, 3)
    endpoints = write_targets(out, run.ctl, replay_addr, opts.prometheus_sd)
    write_run_json(out, run.learner.target, redis_url, opts.ray_address, ports, endpoints, summary)
    return {**final, "distributed": summary}


def run_distributed(
    cfg: TrainConfig, out: Path, opts: DistributedOptions | None = None, resume: bool = False
) -> dict[str, Any]:
    """Train `cfg` with the distributed system until `cfg.steps` or `cfg.time_budget_s` (counted
    from this call; the learner keeps the deadline, `silo.time_budget`); returns the final evaluation.

    The returned dict is `final_eval.json` plus a "distributed" entry (actors' counters, learner
    restarts, wall seconds, env steps/s). `resume` continues the run in `out` (its checkpoint's
    config is used, with `cfg`'s `RESUME_FIELDS`); without it `out` must not hold a run. Raises
    FileExistsError / FileNotFoundError for the run folder, RuntimeError when the learner fails
    more than `learner_restarts` times, KeyboardInterrupt on Ctrl-C (after the shutdown).
    A resumed run that has already finished at `cfg.steps` or more returns its final_eval.json
    at once (with "distributed": {"finished_already": True}); nothing is started.
    """
    t0_unix = time.time()
    ensure_generated_code()
    opts = opts or DistributedOptions()
    check_options(cfg, opts.actors)
    out = Path(out).resolve()
    cfg, start_env_steps = prepare_run_folder(cfg, out, resume)
    if resume and (done := finished_run(out, cfg.steps, cfg.time_budget_s)) is not None:
        # a restarted container / resubmitted job on a run that ended: no second final evaluation
        log.info("%s finished at %d env steps (final_eval.json); nothing to do", out, start_env_steps)
        return {**done, "distributed": {"finished_already": True}}
    run = Started()
    t_start = time.monotonic()
    ports = plan_ports(opts)
    keys = Secrets.of(opts)
    try:
        run.started_ray = start_ray(opts)
        net = Network.of(opts)
        deadline = t0_unix + cfg.time_budget_s if cfg.time_budget_s else None
        redis_url = start_replay(run, out, opts, net, keys, resume, deadline)
        replay_addr = serve_replay_stats(run, redis_url, keys, opts, ports["replay_metrics"], net)
        run.learner = learner = start_learner(out, opts, ports, net, redis_url, keys)
        place_actors(
            run.fleet,
            cfg,
            opts,
            ports,
            learner.target,
            redis_url,
            token=keys.token if keys.token_generated else None,
            redis_password=keys.password if keys.password_generated else None,
        )
        learner.wait_ready(opts.startup_timeout_s)
        if learner.running():
            log.info("learner ready on %s (pid %d)", learner.target, learner.pid)
        assert run.ctl is not None
        supervisor = Supervisor(learner, run.fleet, run.ctl, opts, out, cfg.steps, replay_addr)
        supervisor.watch()
        return finish(
            run,
            supervisor,
            out,
            opts,
            redis_url=redis_url,
            replay_addr=replay_addr,
            ports=ports,
            t_start=t_start,
            start_env_steps=start_env_steps,
        )
    finally:
        shutdown(run, "driver exiting")
