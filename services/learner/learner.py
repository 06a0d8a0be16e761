"""`Learner`: the distributed learner of one run folder, composed of its parts.

Each loop iteration: take the episodes the rate limiter admits from the Redis mirror
(`feed.ReplayFeed`) and do the gradient steps it allows (`training.Trainer`), publish
(`publishing.PolicyPublisher`), report (`reporting` values written by `outputs.Outputs`) and
checkpoint when due (`checkpointing`).
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import redis
import torch

from services.learner import checkpointing, reporting
from services.learner.feed import ReplayFeed
from services.learner.options import LearnerOptions
from services.learner.outputs import EVALUATOR, Outputs
from services.learner.publishing import PolicyPublisher
from services.learner.training import Trainer
from silo.agent import SiloAgent
from silo.checkpoint import init_from_weights
from silo.config import TrainConfig
from silo.distributed.control import ControlPlane
from silo.distributed.rate_limiter import SampleToInsertRatio
from silo.distributed.replay_redis import connect, redact_url
from silo.distributed.runtime import build_env, env_dims, load_demo_positions, reachable_host
from silo.distributed.weights_service import LearnerStatus, serve_weights
from silo.evaluate import evaluate
from silo.metrics import serve_metrics, stop_metrics
from silo.metrics_csv import train_figures
from silo.time_budget import Deadline

log = logging.getLogger("services.learner")


class LearnerInterrupted(RuntimeError):
    """`Learner.run` was stopped (signal / `request_stop`) before `cfg.steps`; a checkpoint was written."""


class Learner:
    """The distributed learner of one run folder (see `services.learner`)."""

    def __init__(self, cfg: TrainConfig, out: Path, opts: LearnerOptions | None = None) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.opts = opts or LearnerOptions()
        self._interrupt = threading.Event()
        self.final: dict[str, Any] | None = None
        self.publisher: PolicyPublisher | None = None
        self.deadline: Deadline | None = None
        # read by the gRPC Status handler, which answers from before the end of `_setup`
        self.rates = reporting.Rates()

    def request_stop(self) -> None:
        """Stop after the current gradient step, checkpoint and make `run` raise LearnerInterrupted."""
        self._interrupt.set()

    # -- setup -----------------------------------------------------------------------------
    def _setup(self) -> None:
        cfg, opts, out = self.cfg, self.opts, self.out
        torch.set_num_threads(cfg.torch_threads)
        out.mkdir(parents=True, exist_ok=True)
        (out / "learner.pid").write_text(str(os.getpid()))
        start = time.monotonic()
        self.env = build_env(cfg.task, opts.env_factory)
        _, _, self.max_len = env_dims(self.env)
        self.eval_demos = load_demo_positions(cfg.eval_demos, cfg.task)
        load_demo_positions(cfg.train_demos, cfg.task)  # fail here, not in every actor, when it is missing
        self.agent = SiloAgent.for_env(cfg, self.env)
        self.ckpt = out / "checkpoint"
        state = checkpointing.load(self.agent, self.ckpt)
        if state is None and cfg.init_weights:
            init_from_weights(self.agent, cfg.init_weights)
        self.clock = reporting.Throughput(start, self.agent.env_steps, resumed=state is not None)
        self.limiter = self._limiter(state)
        self._connect(state)
        self.publisher = PolicyPublisher(
            json.dumps(cfg.to_dict()),
            int(state.get("weights_version", 0)) if state else 0,
            opts.publish_every or max(1, cfg.updates_per_episode),
        )
        self.publisher.publish(self.agent)
        self.server, self.grpc_port = serve_weights(
            self.publisher.weights, opts.grpc_host, opts.grpc_port, opts.token, status_fn=self._status
        )
        self.outputs = Outputs(out, opts.tensorboard)
        self.trainer = Trainer(
            self.agent, self.limiter, self.feed, self.outputs.prom, cfg.steps, self.max_len, opts.update_chunk
        )
        self.metrics_port = -1
        self.redis_errors = 0
        self._worker_restarts_counted = 0
        self._rate_mark = (time.monotonic(), self.agent.updates, self.agent.episodes, self.agent.env_steps)
        self.schedule = checkpointing.CheckpointSchedule(
            cfg.checkpoint_every, self.agent.env_steps, cfg.checkpoint_every_s
        )
        self._set_progress()
        if state is None:
            self.checkpoint()
        self._report()  # every metric exists before the endpoint is announced
        self._serve_metrics()
        log.info(
            "learner up: pid %d, gRPC %s:%d, metrics %d, redis %s, resumed=%s, env_steps=%d, replay=%d",
            os.getpid(),
            opts.grpc_host,
            self.grpc_port,
            self.metrics_port,
            redact_url(opts.redis_url),
            self.clock.resumed,
            self.agent.env_steps,
            len(self.agent.low_replay),
        )

    def _limiter(self, state: dict[str, Any] | None) -> SampleToInsertRatio | None:
        """samples_per_insert = `updates_per_episode`, min_size = `warmup_episodes`; None for 0 updates."""
        spi = self.cfg.updates_per_episode
        if spi <= 0:
            return None
        buffer = self.opts.error_buffer if self.opts.error_buffer is not None else max(1.0, float(spi))
        limiter = SampleToInsertRatio(spi, max(1, self.cfg.warmup_episodes), buffer)
        if state is not None and state.get("limiter"):
            limiter.load_state(state["limiter"])
        return limiter

    def _connect(self, state: dict[str, Any] | None) -> None:
        """Redis, the control keys and the replay feed; a resume rebuilds the replays from Redis."""
        opts = self.opts
        # once stopping, Redis commands fail at once instead of retrying ~10 s each (Redis may be gone)
        self.redis = connect(opts.redis_url, opts.redis_password, stop=self._interrupt)
        self.ctl = ControlPlane(self.redis, opts.key_prefix)
        self.feed = ReplayFeed(
            self.agent, self.limiter, self.redis, opts.key_prefix, self.clock, self._version, self._interrupt
        )
        stored = self.feed.stored()
        if state is None:
            if stored > 0:
                raise ValueError(
                    f"the replay at {redact_url(opts.redis_url)} (prefix {opts.key_prefix!r}) already holds {stored} "
                    f"episodes but {self.out} has no checkpoint: use an empty Redis, another key prefix, or the run "
                    "folder that made it"
                )
            self.ctl.reset(endpoints=False)
        else:
            self.ctl.clear_stop()
            info = self.feed.rebuild(state, stored)
            reported = self.ctl.progress()
            steps_before = self.agent.env_steps
            info["caught_up_episodes"] = self.feed.catch_up(int(reported.get("consumed_n", 0)))
            info["caught_up_env_steps"] = self.agent.env_steps - steps_before
            info["reported_env_steps"] = int(reported.get("env_steps", 0))
            checkpointing.record_resume(self.out, info)
            log.info("resumed from %s: %s", self.ckpt, info)
        self.deadline = self._deadline()

    def _deadline(self) -> Deadline | None:
        """The run's deadline (the driver's, or one from now when this learner is the first to
        set it), with the cost of a greedy episode timed here; None without a time budget."""
        if not self.cfg.time_budget_s:
            return None
        at = self.ctl.set_deadline(time.time() + self.cfg.time_budget_s)
        deadline = Deadline(at, len(self.eval_demos), clock=time.time)
        t = time.monotonic()
        self._evaluate(self.eval_demos[:1])
        deadline.note_eval(time.monotonic() - t, 1)
        log.info("deadline in %.0f s; the final evaluation is kept %.0f s", deadline.left_s(), deadline.reserve_s())
        return deadline

    def _evaluate(self, demos: list[Any]) -> dict[str, Any]:
        """The greedy held-out evaluation of the current networks on `demos`."""
        return evaluate(
            self.env,
            demos,
            self.agent.meta,
            self.agent.low,
            window_size=self.cfg.meta_window,
            threshold_m=self.cfg.threshold_m,
            seed=self.cfg.seed,
        )

    def _serve_metrics(self) -> None:
        if self.opts.metrics_port < 0:
            return
        prom = self.outputs.prom
        self.metrics_port = serve_metrics(prom.registry, port=self.opts.metrics_port, host=self.opts.metrics_host)
        host = reachable_host(self.opts.metrics_host, self.opts.advertise_host)
        self.ctl.register_endpoint("learner", f"{host}:{self.metrics_port}")

    # -- state others read -----------------------------------------------------------------
    def _version(self) -> int:
        return self.publisher.version if self.publisher is not None else 0

    def _status(self) -> LearnerStatus:
        return {
            "env_steps": self.agent.env_steps,
            "replay_size": len(self.agent.low_replay),
            "updates_per_s": self.rates.updates_per_s,
            "task": self.cfg.task,
            "meta": self.cfg.meta,
        }

    def _set_progress(self) -> None:
        try:
            self.ctl.set_progress(
                consumed_n=self.feed.mirror.last_n,
                env_steps=self.agent.env_steps,
                episodes=self.agent.episodes,
                updates=self.agent.updates,
                version=self._version(),
                steps=self.cfg.steps,
                pid=os.getpid(),
            )
        except redis.RedisError:
            self.redis_errors += 1

    def _redis_errors(self) -> int:
        return self.redis_errors + self.feed.redis_errors

    # -- checkpoint ------------------------------------------------------------------------
    def checkpoint(self) -> None:
        """A learner checkpoint of the current state (agent without replays, mirror position, limiter)."""
        limiter_state = self.limiter.state() if self.limiter is not None else None
        extra = checkpointing.checkpoint_extra(self.agent, self.feed.mirror, limiter_state, self._version())
        checkpointing.save(self.agent, self.ckpt, extra)
        self.schedule.saved(self.agent.env_steps)

    # -- reports ---------------------------------------------------------------------------
    def _eval_row(self, result: dict[str, Any], source: str, version: int, env_steps: int, **counts: Any) -> None:
        row = reporting.eval_metrics_row(
            result,
            source,
            version,
            env_steps,
            self.agent,
            self.clock,
            time.monotonic(),
            train_figures(self.feed.recent),
            self.trainer.stats,
            **counts,
        )
        self.outputs.eval_row(row, result, version)

    def _poll_evals(self) -> None:
        try:
            entries = self.outputs.new_evals(self.ctl)
        except redis.RedisError:
            self.redis_errors += 1
            return
        for e in entries:
            self._eval_row(
                e,
                EVALUATOR,
                int(e.get("version", 0)),
                int(e.get("env_steps", 0)),
                episodes=int(e["episodes"]) if e.get("episodes") else None,
                updates=int(e["learner_step"]) if "learner_step" in e else None,
            )
            self.outputs.eval_cursor += 1

    def _report(self) -> None:
        agent, now = self.agent, time.monotonic()
        self.rates = reporting.rates_between(self._rate_mark, now, agent, self.rates)
        self._rate_mark = (now, agent.updates, agent.episodes, agent.env_steps)
        lag = self.feed.lag()
        train = train_figures(self.feed.recent)
        assert self.publisher is not None
        values = reporting.learner_values(
            agent,
            self.rates,
            reporting.ReplaySizes(len(agent.low_replay), agent.low_replay.num_steps, len(agent.meta_replay)),
            epsilon=agent.epsilon(),
            weights_version=self.publisher.version,
            publishes=self.publisher.publishes,
            mirror_lag=lag,
            policy_lag=self.feed.policy_lag,
            redis_errors=self._redis_errors(),
            target_env_steps=self.cfg.steps,
            mirror=self.feed.mirror.counters(),
            train=train,
            stats=self.trainer.stats,
        )
        if self.limiter is not None:
            lim = self.limiter
            values.update(
                reporting.limiter_values(
                    lim.stats(),
                    lim.sample_allowance(),
                    lim.insert_allowance(),
                    self.trainer.sample_idle_s,
                    self.trainer.insert_held,
                )
            )
        values["learner/meta_worker_restarts_total"] = agent.meta_worker_restarts
        tb = reporting.tensorboard_values(values, train, agent.episodes) if self.outputs.tb is not None else None
        self.outputs.values(agent.env_steps, values, tb)
        self._set_progress()
        self._count_worker_restarts()

    def _count_worker_restarts(self) -> None:
        """Add the meta worker restarts not counted yet to the control plane's restart counts."""
        new = self.agent.meta_worker_restarts - self._worker_restarts_counted
        if new > 0:
            try:
                self.ctl.count_restart("meta_worker", new)
                self._worker_restarts_counted += new
            except redis.RedisError:
                self.redis_errors += 1

    # -- the loop --------------------------------------------------------------------------
    def _loop(self) -> bool:
        """Train until `cfg.steps` (True) or an interrupt (False)."""
        assert self.publisher is not None
        last_report = 0.0
        while not self._interrupt.is_set():
            k = self.trainer.round(on_new=self._set_progress)
            self.publisher.after_updates(self.agent, k)
            now = time.monotonic()
            if now - last_report >= self.opts.report_every_s:
                last_report = now
                self._report()
                self._poll_evals()
            if self.schedule.due(self.agent.env_steps):
                self.checkpoint()
            if self.trainer.done(k):
                return True
            if self.deadline is not None and self.deadline.reached():
                log.info("time budget: stopping at %d env steps", self.agent.env_steps)
                return True
        return False

    # -- the end ---------------------------------------------------------------------------
    def _finish(self) -> dict[str, Any]:
        assert self.publisher is not None
        summary = reporting.summary(
            self.agent,
            self.clock,
            time.monotonic(),
            self.publisher.version,
            self._redis_errors(),
            self.feed.mirror.counters(),
        )
        try:
            self.ctl.request_stop("learner finished")
        except redis.RedisError:
            self.redis_errors += 1
        self.publisher.publish(self.agent)
        self._poll_evals()
        final = self._evaluate(self.eval_demos)
        final["stopped_by"] = "steps" if self.agent.env_steps >= self.cfg.steps else "time_budget"
        final["time_budget_s"] = self.cfg.time_budget_s
        self._eval_row(final, "final", self.publisher.version, self.agent.env_steps)
        self._report()
        self.checkpoint()
        (self.out / "learner_summary.json").write_text(json.dumps(summary, indent=2))
        (self.out / "final_eval.json").write_text(json.dumps(final, indent=2))
        self.final = final
        return final

    def _teardown(self) -> None:
        publisher = self.publisher
        for fn in (
            lambda: self.server.stop(1.0),
            lambda: publisher.close() if publisher is not None else None,
            lambda: stop_metrics(self.metrics_port) if self.metrics_port >= 0 else None,
            lambda: self.outputs.close(),
            lambda: self.env.close(),
            lambda: self.agent.close(),
            lambda: self.redis.close(),
        ):
            try:
                fn()
            except Exception:  # one failing release must not skip the others
                log.debug("learner teardown step failed", exc_info=True)

    def run(self) -> dict[str, Any]:
        """Train, evaluate, write final_eval.json; returns the final evaluation.

        Raises LearnerInterrupted (after a checkpoint) when stopped early, ValueError for a run
        folder / replay mismatch, redis.RedisError if Redis is unreachable at start.
        """
        self._setup()
        try:
            if self._loop():
                return self._finish()
            self.checkpoint()
            raise LearnerInterrupted(f"stopped at {self.agent.env_steps} env steps (checkpoint written)")
        finally:
            self._teardown()
