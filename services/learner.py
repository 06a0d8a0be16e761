"""The distributed learner: Redis mirror -> rate-limited gradient steps -> gRPC weights.

    python -m services.learner --out runs/x --redis-url redis://127.0.0.1:6379/0 [config flags]

One process (`Learner.run`), the counterpart of `silo.train.train`'s loop with the actor and the
replay moved out:

1. `RedisReplayMirror.sync` adds new episodes from the Redis stream to the agent's in-memory
   replays; its `on_episode` calls `SiloAgent.note_episode` (normalisers, counters, epsilon) and
   `SampleToInsertRatio.record_insert`. The mirror reads only as many episodes as the limiter
   admits (`insert_allowance`); the rest wait in Redis.
2. As many single gradient steps (`SiloAgent.update(1)`) as the limiter allows
   (`sample_allowance`), `record_sample` after each. With samples_per_insert =
   `updates_per_episode`, min_size = `warmup_episodes` and the default error buffer
   max(1, updates_per_episode), after E >= warmup episodes the learner has done exactly
   `updates_per_episode * (E - warmup + 1)` gradient steps, as the local runner.
3. `WeightPublisher.publish` of `inference_weights()` + the `control.*` exploration tensors
   (`silo.distributed.runtime`): at start, every `publish_every` gradient steps (default
   `updates_per_episode`) and when random-action exploration ends.
4. Every `checkpoint_every` env steps, at start and at the end: a checkpoint without the replay
   (`silo.distributed.learner_checkpoint`).
5. Training stops once the mirrored episodes reach `cfg.steps` env steps (and the steps they
   allow are done); the learner then sets `p:ctl:stop`, evaluates on every held-out
   demonstration (as `silo.train`), writes `final_eval.json`, a last checkpoint, and exits 0.

Restart: when `<out>/checkpoint` exists the learner resumes: weights, optimisers, counters,
RNGs and limiter counts come from the checkpoint; the replays are rebuilt from Redis with the
episodes up to the checkpoint's mirror position (their counters and normalisers are already in
the checkpoint, so only the replays are refilled), and mirroring continues from there. What the
crash loses: the gradient steps since the checkpoint (redone on the same data); no episode.
Each resume appends a line to `<out>/resume.jsonl` (replay sizes at checkpoint vs rebuilt).

Outputs in `<out>`: `metrics.csv` (one row per evaluation: the evaluator's, then the final one;
`wall_s` and `steps_per_s` are this learner process's, and blank for an evaluation of weights
from before it resumed),
`tb/` (TensorBoard), `checkpoint/`, `final_eval.json`, `learner_summary.json` (throughput of the
last learner process: env steps/s and updates/s from its first new episode to the end of
training), `learner.pid`, `resume.jsonl`.
Prometheus (`silo_*` on `--metrics-port`): `learner_*` (env steps, episodes, updates,
updates_per_s, episodes_per_s, replay sizes, epsilon, weights version, mirror lag, policy lag),
`low_*` / `meta_*` (losses, Q values, alpha, entropy), `limiter_*` (inserts, samples, diff,
allowances, seconds waiting for episodes, times an insert was held back), `mirror_*` (synced,
corrupt, rejected, missing, missed), `eval_*`, histograms `learner_update_seconds`,
`learner_sync_seconds`.

Exit codes: 0 finished; 2 bad configuration; 130 / 143 stopped by SIGINT / SIGTERM (after a
checkpoint).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import redis
import torch

from silo.agent import SiloAgent
from silo.checkpoint import init_from_weights
from silo.config import TrainConfig, for_resume, given_fields
from silo.distributed.control import ControlPlane
from silo.distributed.learner_checkpoint import load_learner_checkpoint, save_learner_checkpoint
from silo.distributed.rate_limiter import SampleToInsertRatio
from silo.distributed.replay_redis import DEFAULT_URL, RedisReplayMirror, ReplayKeys, connect, redact_url
from silo.distributed.runtime import (
    build_env,
    control_tensors,
    env_dims,
    episode_outcome,
    load_demo_positions,
    reachable_host,
)
from silo.distributed.weights_service import LearnerStatus, WeightPublisher, serve_weights
from silo.evaluate import evaluate
from silo.metrics import PrometheusWriter, TensorBoardWriter, serve_metrics, stop_metrics
from silo.wire import EpisodeRecord

log = logging.getLogger(__name__)

STAT_KEYS = (
    "low/q_loss",
    "low/actor_loss",
    "low/alpha",
    "low/q_mean",
    "low/entropy",
    "meta/q_loss",
    "meta/q_mean",
    "meta/epsilon",
)
CSV_FIELDS = (
    "env_steps",
    "episodes",
    "updates",
    "wall_s",
    "steps_per_s",
    "success_rate",
    "coverage",
    "subgoal_reach_rate",
    "mean_skip",
    "train_subgoal_success",
    "train_success",
    "weights_version",
    "source",
    *STAT_KEYS,
)
"""metrics.csv columns: silo.train's, plus the weights version evaluated and the row's source
("evaluator" or "final")."""


EVAL_FIGURES = ("success_rate", "coverage", "subgoal_reach_rate", "mean_skip")


class LearnerInterrupted(RuntimeError):
    """`Learner.run` was stopped (signal / `request_stop`) before `cfg.steps`; a checkpoint was written."""


@dataclass
class LearnerOptions:
    """How the learner process connects (everything else is the run's `TrainConfig`)."""

    redis_url: str = DEFAULT_URL
    redis_password: str | None = None
    """None: $SILO_REDIS_PASSWORD (or none)."""
    key_prefix: str = "silo"
    grpc_host: str = "127.0.0.1"
    grpc_port: int = 50051
    """0: a free port (printed in the log)."""
    token: str | None = None
    """gRPC bearer token; None: $SILO_GRPC_TOKEN; "": no authentication."""
    metrics_host: str = "127.0.0.1"
    metrics_port: int = 9100
    """Prometheus port; 0: a free one; -1: no endpoint."""
    advertise_host: str | None = None
    """Address registered for the metrics endpoint; None: `metrics_host`, or this node's IP for 0.0.0.0."""
    env_factory: str | None = None
    """"module:callable" building the env instead of `make_task(cfg.task)` (tests)."""
    publish_every: int | None = None
    """Gradient steps between weight publishes; None: max(1, updates_per_episode)."""
    error_buffer: float | None = None
    """Rate limiter error buffer in gradient steps; None: max(1, updates_per_episode)."""
    update_chunk: int = 10
    """Gradient steps between two checks of Redis / publishing / metrics."""
    report_every_s: float = 1.0
    """Seconds between metric exports, TensorBoard points and evaluation polls."""
    tensorboard: bool = True


def _csv_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


class Learner:
    """The distributed learner of one run folder (see the module docstring)."""

    def __init__(self, cfg: TrainConfig, out: Path, opts: LearnerOptions | None = None) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.opts = opts or LearnerOptions()
        self._interrupt = threading.Event()
        self.final: dict[str, Any] | None = None
        # read by the gRPC Status handler, which answers from before the end of `_setup`
        self.updates_per_s = self.episodes_per_s = self.steps_per_s = 0.0

    def request_stop(self) -> None:
        """Stop after the current gradient step, checkpoint and make `run` raise LearnerInterrupted."""
        self._interrupt.set()

    # -- setup -----------------------------------------------------------------------------
    def _setup(self) -> None:
        cfg, opts, out = self.cfg, self.opts, self.out
        torch.set_num_threads(cfg.torch_threads)
        out.mkdir(parents=True, exist_ok=True)
        (out / "learner.pid").write_text(str(os.getpid()))
        self.start = time.monotonic()
        self.env = build_env(cfg.task, opts.env_factory)
        _, _, self.max_len = env_dims(self.env)
        self.eval_demos = load_demo_positions(cfg.eval_demos, cfg.task)
        load_demo_positions(cfg.train_demos, cfg.task)  # fail here, not in every actor, when it is missing
        self.agent = SiloAgent.for_env(cfg, self.env)
        self.ckpt = out / "checkpoint"
        state: dict[str, Any] | None = None
        if (self.ckpt / "state.json").is_file():
            state = load_learner_checkpoint(self.agent, self.ckpt)
        elif cfg.init_weights:
            init_from_weights(self.agent, cfg.init_weights)
        self.resumed = state is not None

        spi = cfg.updates_per_episode
        self.limiter: SampleToInsertRatio | None = None
        if spi > 0:
            buffer = opts.error_buffer if opts.error_buffer is not None else max(1.0, float(spi))
            self.limiter = SampleToInsertRatio(spi, max(1, cfg.warmup_episodes), buffer)
            if state is not None and state.get("limiter"):
                self.limiter.load_state(state["limiter"])
        self.publish_every = opts.publish_every or max(1, spi)

        # once stopping, Redis commands fail at once instead of retrying ~10 s each (Redis may be gone)
        self.redis = connect(opts.redis_url, opts.redis_password, stop=self._interrupt)
        self.keys = ReplayKeys(opts.key_prefix)
        self.ctl = ControlPlane(self.redis, opts.key_prefix)
        self.recent: deque[tuple[int, int, bool]] = deque(maxlen=50)
        self.policy_lag: deque[int] = deque(maxlen=50)
        self._replayed_upto = 0
        self.rebuilt = 0
        self._first_episode_t: float | None = None
        self._first_episode_steps = self._first_episode_updates = 0
        self.mirror = RedisReplayMirror(
            key_prefix=opts.key_prefix,
            low_replay=self.agent.low_replay,
            meta_replay=self.agent.meta_replay,
            on_episode=self._on_episode,
            client=self.redis,
        )
        stored = int(self.redis.xlen(self.keys.stream))
        if state is None:
            if stored > 0:
                raise ValueError(
                    f"the replay at {redact_url(opts.redis_url)} (prefix {opts.key_prefix!r}) already holds {stored} "
                    f"episodes but {out} has no checkpoint: use an empty Redis, another key prefix, or the run "
                    "folder that made it"
                )
            self.ctl.reset(endpoints=False)
        else:
            self.ctl.clear_stop()
            self._rebuild(state, stored)

        self.publisher = WeightPublisher(
            config_json=json.dumps(cfg.to_dict()), initial_version=int(state.get("weights_version", 0)) if state else 0
        )
        self._published_exploring: bool | None = None
        self._since_publish = 0
        self.publishes = 0
        self._publish()
        self.server, self.grpc_port = serve_weights(
            self.publisher, opts.grpc_host, opts.grpc_port, opts.token, status_fn=self._status
        )
        self.prom = PrometheusWriter()
        self.metrics_port = -1
        self.tb = TensorBoardWriter(out / "tb") if opts.tensorboard else None
        self.csv_path = out / "metrics.csv"
        self.eval_cursor = sum(1 for r in _csv_rows(self.csv_path) if r.get("source") == "evaluator")
        self.stats: dict[str, float] = {}
        self.redis_errors = 0
        self.sample_idle_s = 0.0
        self.insert_held = 0
        self._rate_mark = (time.monotonic(), self.agent.updates, self.agent.episodes, self.agent.env_steps)
        self._start_steps = self.agent.env_steps
        self.next_ckpt = (self.agent.env_steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        self._set_progress()
        if not self.resumed:
            self._checkpoint()
        self._report()  # every metric exists before the endpoint is announced
        if opts.metrics_port >= 0:
            self.metrics_port = serve_metrics(self.prom.registry, port=opts.metrics_port, host=opts.metrics_host)
            host = reachable_host(opts.metrics_host, opts.advertise_host)
            self.ctl.register_endpoint("learner", f"{host}:{self.metrics_port}")
        log.info(
            "learner up: pid %d, gRPC %s:%d, metrics %d, redis %s, resumed=%s, env_steps=%d, replay=%d",
            os.getpid(),
            opts.grpc_host,
            self.grpc_port,
            self.metrics_port,
            redact_url(opts.redis_url),
            self.resumed,
            self.agent.env_steps,
            len(self.agent.low_replay),
        )

    def _rebuild(self, state: dict[str, Any], stored: int) -> None:
        """Refill the replays with the stored episodes up to the checkpoint's mirror position."""
        mirror_state = state.get("mirror") or {}
        target = int(mirror_state.get("last_n", 0))
        self._replayed_upto = target
        t = time.monotonic()
        if target > 0:
            self.mirror.sync(max_episodes=1)
            while self.mirror.last_n < target:
                before = self.mirror.last_n
                self.mirror.sync(max_episodes=target - self.mirror.last_n)
                if self.mirror.last_n == before:
                    break
        info = {
            "time": time.time(),
            "checkpoint_replay_episodes": state.get("replay_episodes"),
            "rebuilt_replay_episodes": len(self.agent.low_replay),
            "checkpoint_replay_steps": state.get("replay_steps"),
            "rebuilt_replay_steps": self.agent.low_replay.num_steps,
            "checkpoint_meta_transitions": state.get("meta_transitions"),
            "rebuilt_meta_transitions": len(self.agent.meta_replay),
            "checkpoint_last_id": mirror_state.get("last_id"),
            "rebuilt_last_id": self.mirror.last_id,
            "rebuilt_new_episodes": self.mirror.synced - self.rebuilt,
            "redis_stored": stored,
            "env_steps": self.agent.env_steps,
            "updates": self.agent.updates,
            "seconds": round(time.monotonic() - t, 3),
        }
        with (self.out / "resume.jsonl").open("a") as f:
            f.write(json.dumps(info) + "\n")
        log.info("resumed from %s: %s", self.ckpt, info)

    # -- callbacks -------------------------------------------------------------------------
    def _on_episode(self, rec: EpisodeRecord) -> None:
        if self.mirror.last_n <= self._replayed_upto:  # already counted in the checkpoint
            self.rebuilt += 1
            return
        self.agent.note_episode(rec.low, rec.meta, rec.env_steps)
        if self._first_episode_t is None:
            self._first_episode_t = time.monotonic()
            self._first_episode_steps = self.agent.env_steps - rec.env_steps
            self._first_episode_updates = self.agent.updates
        if self.limiter is not None:
            self.limiter.record_insert(1)
        self.recent.append(episode_outcome(rec.meta))
        self.policy_lag.append(max(0, self.publisher.version - rec.policy_version) if self._has_publisher() else 0)

    def _has_publisher(self) -> bool:
        return hasattr(self, "publisher")

    def _status(self) -> LearnerStatus:
        return {
            "env_steps": self.agent.env_steps,
            "replay_size": len(self.agent.low_replay),
            "updates_per_s": self.updates_per_s,
            "task": self.cfg.task,
            "meta": self.cfg.meta,
        }

    # -- pieces of the loop ----------------------------------------------------------------
    def _publish(self) -> None:
        weights = self.agent.inference_weights()
        weights.update(control_tensors(self.agent.epsilon(), self.agent.exploring(), self.agent.episodes))
        self.publisher.publish(weights, learner_step=self.agent.updates)
        self._since_publish = 0
        self._published_exploring = self.agent.exploring()
        self.publishes += 1

    def _set_progress(self) -> None:
        try:
            self.ctl.set_progress(
                consumed_n=self.mirror.last_n,
                env_steps=self.agent.env_steps,
                episodes=self.agent.episodes,
                updates=self.agent.updates,
                version=self.publisher.version if self._has_publisher() else 0,
                steps=self.cfg.steps,
                pid=os.getpid(),
            )
        except redis.RedisError:
            self.redis_errors += 1

    def _sync(self, allow: int, block_ms: int) -> int:
        before = self.mirror.last_n
        t = time.perf_counter()
        try:
            got = self.mirror.sync(block_ms=block_ms, max_episodes=allow)
        except redis.RedisError as exc:
            self.redis_errors += 1
            log.warning("replay sync failed (%s); retrying", exc)
            self._interrupt.wait(0.5)
            return 0
        self.prom.observe("learner/sync_seconds", time.perf_counter() - t)
        if self.mirror.last_n != before:
            self._set_progress()
        return got

    def _checkpoint(self) -> None:
        extra = {
            "mirror": self.mirror.state(),
            "limiter": self.limiter.state() if self.limiter is not None else None,
            "weights_version": self.publisher.version,
            "replay_episodes": len(self.agent.low_replay),
            "replay_steps": self.agent.low_replay.num_steps,
            "meta_transitions": len(self.agent.meta_replay),
            "saved_at": time.time(),
        }
        save_learner_checkpoint(self.agent, self.ckpt, extra)

    def _train_figures(self) -> dict[str, float]:
        if not self.recent:
            return {"train_subgoal_success": 0.0, "train_success": 0.0}
        return {
            "train_subgoal_success": float(np.mean([r[1] / max(r[0], 1) for r in self.recent])),
            "train_success": float(np.mean([r[2] for r in self.recent])),
        }

    def _row(
        self,
        result: dict[str, Any],
        source: str,
        version: int,
        env_steps: int,
        episodes: int | None = None,
        updates: int | None = None,
    ) -> None:
        # An evaluation of weights from before this process started (a resumed run: the previous
        # learner's last weights, evaluated after it stopped) gets no wall time or rate: this
        # process's clock says nothing about when those steps were made.
        earlier = source == "evaluator" and self.resumed and env_steps <= self._start_steps
        elapsed = time.monotonic() - self.start
        row: dict[str, Any] = {
            "env_steps": env_steps,
            "episodes": self.agent.episodes if episodes is None else episodes,
            "updates": self.agent.updates if updates is None else updates,
            "wall_s": "" if earlier else round(elapsed, 1),
            "steps_per_s": "" if earlier else round((self.agent.env_steps - self._start_steps) / max(elapsed, 1e-9), 1),
            "success_rate": result["success_rate"],
            "coverage": result["coverage"],
            "subgoal_reach_rate": result["subgoal_reach_rate"],
            "mean_skip": result["mean_skip"],
            **{k: round(v, 5) for k, v in self._train_figures().items()},
            "weights_version": version,
            "source": source,
            **{k: round(v, 5) for k, v in self.stats.items() if k in STAT_KEYS},
        }
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(CSV_FIELDS), restval="", extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)
        figures = {f"eval/{k}": float(result[k]) for k in EVAL_FIGURES}
        if self.tb is not None:
            self.tb.scalars(env_steps, figures)
        self.prom.scalars(env_steps, {**figures, "eval/env_steps": env_steps, "eval/weight_version": version})

    def _poll_evals(self) -> None:
        try:
            entries = self.ctl.evals(self.eval_cursor)
        except redis.RedisError:
            self.redis_errors += 1
            return
        for e in entries:
            self._row(
                e,
                "evaluator",
                int(e.get("version", 0)),
                int(e.get("env_steps", 0)),
                episodes=int(e["episodes"]) if e.get("episodes") else None,
                updates=int(e["learner_step"]) if "learner_step" in e else None,
            )
            self.eval_cursor += 1

    def _report(self) -> None:
        now = time.monotonic()
        t0, u0, e0, s0 = self._rate_mark
        dt = now - t0
        if dt > 0:
            self.updates_per_s = (self.agent.updates - u0) / dt
            self.episodes_per_s = (self.agent.episodes - e0) / dt
            self.steps_per_s = (self.agent.env_steps - s0) / dt
        self._rate_mark = (now, self.agent.updates, self.agent.episodes, self.agent.env_steps)
        try:
            lag = float(self.mirror.lag())
        except redis.RedisError:
            self.redis_errors += 1
            lag = float("nan")
        values: dict[str, float] = {
            "learner/env_steps_total": self.agent.env_steps,
            "learner/episodes_total": self.agent.episodes,
            "learner/updates_total": self.agent.updates,
            "learner/updates_per_s": self.updates_per_s,
            "learner/episodes_per_s": self.episodes_per_s,
            "learner/env_steps_per_s": self.steps_per_s,
            "learner/replay_episodes": len(self.agent.low_replay),
            "learner/replay_steps": self.agent.low_replay.num_steps,
            "learner/meta_transitions": len(self.agent.meta_replay),
            "learner/epsilon": self.agent.epsilon(),
            "learner/weights_version": self.publisher.version,
            "learner/weights_publishes_total": self.publishes,
            "learner/mirror_lag_episodes": lag,
            "learner/policy_lag_versions": float(np.mean(self.policy_lag)) if self.policy_lag else 0.0,
            "learner/redis_errors_total": self.redis_errors,
            "learner/target_env_steps": self.cfg.steps,
            **{f"mirror/{k}_total": float(v) for k, v in self.mirror.counters().items()},
            **{f"learner/{k}": v for k, v in self._train_figures().items()},
            **self.stats,
        }
        if self.limiter is not None:
            st = self.limiter.stats()
            values.update(
                {
                    "limiter/inserts_total": st["inserts"],
                    "limiter/samples_total": st["samples"],
                    "limiter/diff": st["diff"],
                    "limiter/sample_allowance": self.limiter.sample_allowance(),
                    "limiter/insert_allowance": self.limiter.insert_allowance(),
                    "limiter/sample_wait_seconds_total": self.sample_idle_s,
                    "limiter/insert_held_total": self.insert_held,
                }
            )
        self.prom.scalars(self.agent.env_steps, values)
        if self.tb is not None:
            tb_values = {k: v for k, v in values.items() if not k.endswith("_total")}
            tb_values["rollout/subgoal_success"] = self._train_figures()["train_subgoal_success"]
            tb_values["rollout/episodes"] = self.agent.episodes
            self.tb.scalars(self.agent.env_steps, {k: v for k, v in tb_values.items() if np.isfinite(v)})
        self._set_progress()

    # -- the loop --------------------------------------------------------------------------
    def _loop(self) -> bool:
        """Train until `cfg.steps` (True) or an interrupt (False)."""
        cfg, lim = self.cfg, self.limiter
        last_report = 0.0
        while not self._interrupt.is_set():
            t_iter = time.monotonic()
            allow = 0
            if self.agent.env_steps < cfg.steps:
                allow = lim.insert_allowance() if lim is not None else self.mirror.batch_size
                # never read past the episode that crosses cfg.steps (as the local runner stops there)
                allow = min(allow, self.mirror.batch_size, max(1, (cfg.steps - self.agent.env_steps) // self.max_len))
                if allow > 0:
                    idle = lim is None or lim.sample_allowance() == 0
                    self._sync(allow, block_ms=50 if idle else 0)
                elif self.mirror.last_n < self._stored_hint():
                    self.insert_held += 1
            k = min(lim.sample_allowance(), self.opts.update_chunk) if lim is not None else 0
            if k > 0:
                # One call for the chunk: the same numbers as k calls of update(1), and with
                # learner_processes = 2 one round trip to the meta worker instead of k.
                t = time.perf_counter()
                self.stats = self.agent.update(k)
                per_step = (time.perf_counter() - t) / k
                for _ in range(k):
                    self.prom.observe("learner/update_seconds", per_step)
                assert lim is not None
                lim.record_sample(k)
            self._since_publish += k
            if self._since_publish >= self.publish_every or self.agent.exploring() != self._published_exploring:
                self._publish()
            if k == 0:
                self.sample_idle_s += time.monotonic() - t_iter
            now = time.monotonic()
            if now - last_report >= self.opts.report_every_s:
                last_report = now
                self._report()
                self._poll_evals()
            if self.agent.env_steps >= self.next_ckpt:
                self.next_ckpt = (self.agent.env_steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                self._checkpoint()
            if self.agent.env_steps >= cfg.steps and k == 0:
                return True
        return False

    def _stored_hint(self) -> int:
        """Cheap upper bound of the stored episodes' last `n` (the Redis stats), 0 on error."""
        try:
            return int(self.redis.hget(self.keys.stats, "episodes") or 0)
        except redis.RedisError:
            return 0

    def _summary(self) -> dict[str, Any]:
        """Throughput of this learner process: from its first new episode to the end of training
        (rates 0.0 when none came, e.g. a run resumed at its budget for its final evaluation)."""
        now = time.monotonic()
        if self._first_episode_t is None:
            t0, steps, updates = now, 0, 0
        else:
            t0 = self._first_episode_t
            steps = self.agent.env_steps - self._first_episode_steps
            updates = self.agent.updates - self._first_episode_updates
        wall = now - t0
        return {
            "env_steps": self.agent.env_steps,
            "episodes": self.agent.episodes,
            "updates": self.agent.updates,
            "setup_s": round(t0 - self.start, 3),
            "train_wall_s": round(wall, 3),
            "env_steps_per_s": round(steps / wall, 2) if wall > 0 else 0.0,
            "updates_per_s": round(updates / wall, 2) if wall > 0 else 0.0,
            "resumed": self.resumed,
            "weights_version": self.publisher.version,
            "redis_errors": self.redis_errors,
            "mirror": self.mirror.counters(),
        }

    def _finish(self) -> dict[str, Any]:
        summary = self._summary()
        try:
            self.ctl.request_stop("learner finished")
        except redis.RedisError:
            self.redis_errors += 1
        self._publish()
        self._poll_evals()
        final = evaluate(
            self.env,
            self.eval_demos,
            self.agent.meta,
            self.agent.low,
            window_size=self.cfg.meta_window,
            threshold_m=self.cfg.threshold_m,
            seed=self.cfg.seed,
        )
        self._row(final, "final", self.publisher.version, self.agent.env_steps)
        self._report()
        self._checkpoint()
        (self.out / "learner_summary.json").write_text(json.dumps(summary, indent=2))
        (self.out / "final_eval.json").write_text(json.dumps(final, indent=2))
        self.final = final
        return final

    def _teardown(self) -> None:
        for fn in (
            lambda: self.server.stop(1.0),
            lambda: self.publisher.close(),
            lambda: stop_metrics(self.metrics_port) if self.metrics_port >= 0 else None,
            lambda: self.tb.close() if self.tb is not None else None,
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
            self._checkpoint()
            raise LearnerInterrupted(f"stopped at {self.agent.env_steps} env steps (checkpoint written)")
        finally:
            self._teardown()


# -- command line ----------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from silo.cli import _add_config_flags

    p = argparse.ArgumentParser(prog="python -m services.learner", description=__doc__.split("\n\n")[0])
    _add_config_flags(p)
    p.add_argument("--out", required=True, help="run folder; resumed when it holds a checkpoint")
    p.add_argument("--redis-url", default=os.environ.get("SILO_REDIS_URL", DEFAULT_URL))
    p.add_argument("--key-prefix", default="silo")
    p.add_argument("--grpc-host", default="127.0.0.1", help="interface of the weight server (0.0.0.0: all)")
    p.add_argument("--grpc-port", type=int, default=50051)
    p.add_argument("--metrics-host", default="127.0.0.1")
    p.add_argument("--metrics-port", type=int, default=9100, help="0: a free port, -1: none")
    p.add_argument("--advertise-host", default=None, help="address others reach this process at")
    p.add_argument("--env-factory", default=None, help=argparse.SUPPRESS)
    p.add_argument("--publish-every", type=int, default=None, help="gradient steps between weight publishes")
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--log-level", default="INFO")
    return p


def config_for(args: argparse.Namespace, out: Path) -> TrainConfig:
    """The run's config: the checkpoint's when resuming (the flags of `RESUME_FIELDS` on top:
    --steps and how the updates run), else `<out>/config.json` (as the driver writes it) with the
    flags given on top, else the flags'."""
    from silo.checkpoint import read_config
    from silo.cli import _config_from_args

    given = given_fields(args)
    if (out / "checkpoint" / "config.json").is_file():
        return for_resume(read_config(out / "checkpoint"), given)
    if (out / "config.json").is_file():
        return dataclasses.replace(TrainConfig.from_dict(json.loads((out / "config.json").read_text())), **given)
    return _config_from_args(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    try:
        cfg = config_for(args, out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    opts = LearnerOptions(
        redis_url=args.redis_url,
        key_prefix=args.key_prefix,
        grpc_host=args.grpc_host,
        grpc_port=args.grpc_port,
        metrics_host=args.metrics_host,
        metrics_port=args.metrics_port,
        advertise_host=args.advertise_host,
        env_factory=args.env_factory,
        publish_every=args.publish_every,
        tensorboard=not args.no_tensorboard,
    )
    learner = Learner(cfg, out, opts)
    got: dict[str, int] = {}

    def on_signal(signum: int, _frame: Any) -> None:
        got["signal"] = signum
        learner.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        final = learner.run()
    except LearnerInterrupted as exc:
        log.info("%s", exc)
        return 128 + got.get("signal", signal.SIGTERM)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: final[k] for k in ("success_rate", "coverage", "subgoal_reach_rate", "num_demos")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
