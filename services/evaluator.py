"""`Evaluator`: periodic held-out evaluation of the learner's latest weights (a Ray actor).

Every `poll_s` seconds it asks the learner for its status (gRPC GetStatus: no weights). Once the
learner's env steps pass the next multiple of `cfg.eval_every`, it fetches the latest weights and
runs `silo.evaluate.evaluate` (greedy, the same start states every time) on the first
`cfg.eval_num` held-out demonstrations (`cfg.eval_demos`), then:

- appends the result to the control plane's `p:ctl:evals` list (JSON: `env_steps` = the learner's
  env steps when the weights were fetched, `version`, `learner_step`, `episodes` (the learner's,
  same moment), `eval_seconds`, and
  `success_rate`, `coverage`, `subgoal_reach_rate`, `mean_skip`, `subgoals_reached`,
  `num_demos`); the learner turns each entry into a metrics.csv row and TensorBoard scalars;
- sets its Prometheus gauges `silo_eval_success_rate`, `silo_eval_coverage`,
  `silo_eval_subgoal_reach_rate`, `silo_eval_mean_skip`, `silo_eval_env_steps`,
  `silo_eval_weight_version`, `silo_eval_seconds`, `silo_eval_next_env_steps` (when the next one is
due), and the counter `silo_eval_runs_total`.

Unlike the local runner, which evaluates exactly at the step that crosses each multiple, the
evaluation runs beside training, so it scores the weights of a slightly later moment (the row's
`env_steps` says which). After a restart it continues after the last entry of `p:ctl:evals`.
The final evaluation on all held-out demonstrations is the learner's (final_eval.json).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Any

import grpc
import redis
import torch

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.distributed.control import ControlPlane
from silo.distributed.replay_redis import connect
from silo.distributed.runtime import (
    announce_process,
    build_env,
    load_demo_positions,
    ray_actor_restarted,
    reachable_host,
)
from silo.distributed.weights_client import WeightClient
from silo.evaluate import evaluate
from silo.metrics import PrometheusWriter, serve_metrics, stop_metrics

log = logging.getLogger(__name__)

SCALARS = ("success_rate", "coverage", "subgoal_reach_rate", "mean_skip", "subgoals_reached", "num_demos")
"""The `silo.evaluate.evaluate` figures an evaluation entry carries."""
FIGURES = ("success_rate", "coverage", "subgoal_reach_rate", "mean_skip")
"""The figures exported as `silo_eval_*` gauges."""


class Evaluator:
    """Evaluates the learner's weights every `cfg.eval_every` env steps (see the module docstring).

    Arguments as `services.actor.RolloutWorker`; `poll_s` is the status polling period (seconds).
    """

    def __init__(
        self,
        cfg_dict: dict[str, Any],
        grpc_target: str,
        redis_url: str,
        token: str | None,
        metrics_port: int,
        *,
        key_prefix: str = "silo",
        redis_password: str | None = None,
        env_factory: str | None = None,
        metrics_host: str = "127.0.0.1",
        advertise_host: str | None = None,
        poll_s: float = 1.0,
    ) -> None:
        self.cfg = TrainConfig.from_dict(dict(cfg_dict))
        torch.set_num_threads(self.cfg.torch_threads)
        self.poll_s = poll_s
        self.ctl = ControlPlane(connect(redis_url, redis_password, socket_timeout_s=10.0, retries=2), key_prefix)
        self.client = WeightClient(grpc_target, token=token)
        self.env = build_env(self.cfg.task, env_factory)
        self.demos = load_demo_positions(self.cfg.eval_demos, self.cfg.task)[: self.cfg.eval_num]
        self.agent = SiloAgent.for_env(self.cfg, self.env)
        self.prom = PrometheusWriter()
        self.metrics_port = -1
        self.next_eval = self.cfg.eval_every
        try:
            done = self.ctl.evals()
            if done:
                last = int(done[-1]["env_steps"])
                self.next_eval = (last // self.cfg.eval_every + 1) * self.cfg.eval_every
        except redis.RedisError:
            pass
        self.runs = 0
        self._stop = threading.Event()
        self.prom.scalars(0, {"eval/runs_total": 0, "eval/next_env_steps": self.next_eval})
        if metrics_port >= 0:  # after the first metrics: none is missing from the first scrape
            try:
                self.metrics_port = serve_metrics(self.prom.registry, port=metrics_port, host=metrics_host)
            except OSError:
                self.metrics_port = serve_metrics(self.prom.registry, port=0, host=metrics_host)
            try:
                host = reachable_host(metrics_host, advertise_host)
                self.ctl.register_endpoint("evaluator", f"{host}:{self.metrics_port}")
            except redis.RedisError:
                pass
        announce_process(self.ctl, "evaluator", "evaluator", ray_actor_restarted())

    def _stopped(self) -> bool:
        if self._stop.is_set():
            return True
        try:
            return self.ctl.stop_requested() is not None
        except redis.RedisError:
            return False

    def evaluate_now(self) -> dict[str, Any]:
        """Fetch the latest weights, evaluate them, publish the entry; returns it."""
        got = self.client.fetch()
        status = self.client.status()
        try:
            episodes = int(self.ctl.progress().get("episodes", 0))
        except redis.RedisError:
            episodes = 0
        self.agent.load_weights(got.weights, strict=False)
        t = time.perf_counter()
        result = evaluate(
            self.env,
            self.demos,
            self.agent.meta,
            self.agent.low,
            window_size=self.cfg.meta_window,
            threshold_m=self.cfg.threshold_m,
            seed=self.cfg.seed,
        )
        entry: dict[str, Any] = {
            "env_steps": int(status.env_steps),
            "version": int(got.version),
            "learner_step": int(got.learner_step),
            "episodes": episodes,
            "eval_seconds": round(time.perf_counter() - t, 3),
            **{k: result[k] for k in SCALARS},
        }
        self.ctl.push_eval(entry)
        self.runs += 1
        self.prom.scalars(
            entry["env_steps"],
            {
                **{f"eval/{k}": float(entry[k]) for k in FIGURES},
                "eval/env_steps": entry["env_steps"],
                "eval/weight_version": entry["version"],
                "eval/seconds": entry["eval_seconds"],
                "eval/runs_total": self.runs,
                "eval/next_env_steps": self.next_eval,
            },
        )
        return entry

    def run(self) -> dict[str, Any]:
        """Evaluate whenever due until the run stops; returns `info()`."""
        while not self._stopped():
            try:
                status = self.client.status()
                if status.version >= 1 and status.env_steps >= self.next_eval:
                    entry = self.evaluate_now()
                    self.next_eval = (entry["env_steps"] // self.cfg.eval_every + 1) * self.cfg.eval_every
                    self.prom.scalars(entry["env_steps"], {"eval/next_env_steps": self.next_eval})
                    log.info("evaluation at %d env steps: %s", entry["env_steps"], entry)
            except (grpc.RpcError, redis.RedisError, ValueError) as exc:
                log.info("evaluator: learner or Redis not reachable (%s); retrying", type(exc).__name__)
            self._stop.wait(self.poll_s)
        return self.info()

    def stop(self) -> None:
        self._stop.set()

    def pid(self) -> int:
        return os.getpid()

    def info(self) -> dict[str, Any]:
        return {"pid": os.getpid(), "runs": self.runs, "next_eval": self.next_eval, "metrics_port": self.metrics_port}

    def close(self) -> None:
        self._stop.set()
        self.client.close()
        self.ctl.r.close()
        if self.metrics_port >= 0:
            stop_metrics(self.metrics_port)
        try:
            self.env.close()
        except Exception:
            pass


def remote_evaluator_class(num_cpus: float = 1.0) -> Any:
    """`Evaluator` as a Ray actor class, restarted after a crash and threaded like the rollout workers."""
    import ray

    return ray.remote(Evaluator).options(num_cpus=num_cpus, max_restarts=-1, max_task_retries=-1, max_concurrency=4)
