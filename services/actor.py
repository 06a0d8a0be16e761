"""`RolloutWorker`: one rollout actor of the distributed runner (a Ray actor, or a plain object).

Each worker builds the task env and a `SiloAgent` used only for inference, follows the learner's
weights over gRPC (`WeightSubscriber`), runs Algorithm 1 (`silo.rollout.rollout`, unchanged) on
randomly drawn training demonstrations and inserts every episode into the Redis replay as
`EpisodeRecord(actor_id=index, seq=...)`:

- weights: fetched when the WatchWeights stream reports a version not applied yet, and at least
  every `weights_every` episodes (a polling fallback while the stream is down); the exploration
  schedule (meta epsilon, random low-level actions) comes with them as `control.*` tensors
  (`silo.distributed.runtime`); the worker waits for the first version before its first episode;
- seq: continues from `RedisReplayWriter.next_seq(index)` (highest seq stored + 1), so a worker
  restarted by Ray (`max_restarts=-1`) never reuses a stored (actor, seq); an insert that fails
  (Redis down) is retried with the same seq until it is stored, which the insert script makes
  idempotent: every episode an actor reports is stored exactly once;
- seeds: numpy and torch generators seeded with `cfg.seed + index` on the first start; after a
  restart (start seq s > 0) with `[cfg.seed + index, s]`, so a restarted worker does not replay
  the episodes of its previous life;
- env failures: an exception out of `rollout` (a failed `step` / `reset`, e.g. a MuJoCo
  instability) discards the partial episode, closes and rebuilds the env and carries on; after
  `max_env_failures` failures in a row it raises;
- back-pressure: with `max_lead` > 0 the worker pauses while the replay holds `max_lead` or more
  episodes the learner has not consumed yet (`ControlPlane.lead`), so actors cannot run far ahead
  of a slower learner (and push unread episodes out of the replay's capacity);
- stop: the worker returns from `run` when `p:ctl:stop` is set (the learner sets it when it has
  reached `cfg.steps`), when `stop()` is called, or after `max_episodes`.

Prometheus (`silo_actor_*` on `metrics_port`): `env_steps_total`, `episodes_total`,
`subgoals_chosen_total`, `subgoals_reached_total`, `successes_total`, `inserted_total`,
`duplicates_total`, `env_failures_total`, `redis_errors_total`, `weight_version`, `weight_lag`
(versions behind the newest known), `weight_fetches_total`, `epsilon`, `random_actions`, `seq`,
`backpressure_wait_seconds_total`, `env_time_seconds_total` / `inference_time_seconds_total`
(wall seconds in env.step/reset vs in the policies), and histograms `env_step_seconds`
(per env.step), `inference_seconds` (per low-level action), `episode_seconds`, `insert_seconds`.

Memory (`lean`, on by default; `bench/actor_memory.py` measures it against `lean=False`): the
agent is built for inference only, without the learner's replay buffers (`replay_episodes=1`
for the agent; the replay is Redis); the C heap's free pages are handed back to the OS after
the env is built and after the first episode, and MuJoCo's asset cache emptied (building the
robosuite scene leaves a few hundred MB of decoded meshes and freed compiler memory); and
`remote_worker_class` starts the actor with `MALLOC_ARENA_MAX=2` (glibc's per-thread arenas
otherwise each keep their own free memory).
"""

from __future__ import annotations

import ctypes
import dataclasses
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import redis
import torch

from silo.agent import SiloAgent
from silo.arrays import FloatArray
from silo.config import TrainConfig
from silo.distributed.control import ControlPlane
from silo.distributed.replay_redis import RedisReplayWriter, connect
from silo.distributed.runtime import (
    ControlState,
    announce_process,
    build_env,
    load_demo_positions,
    ray_actor_restarted,
    reachable_host,
    read_control,
)
from silo.distributed.weights_client import WeightClient, WeightSubscriber
from silo.metrics import PrometheusWriter, serve_metrics, stop_metrics
from silo.rollout import RolloutResult, rollout
from silo.wire import EpisodeRecord

log = logging.getLogger(__name__)

EnvFactory = str | Callable[[], Any] | None
"""A "module:callable" name (anything that crosses a process boundary), or, in-process only, a callable."""


class TimedEnv:
    """Proxy of an env that adds the wall time of every `reset` / `step` to `seconds` (and a histogram)."""

    def __init__(self, env: Any, observe: Callable[[float], None] | None = None) -> None:
        self.env = env
        self.observe = observe
        self.seconds = 0.0
        self.steps = 0

    def reset(self, **kwargs: Any) -> Any:
        t = time.perf_counter()
        try:
            return self.env.reset(**kwargs)
        finally:
            self.seconds += time.perf_counter() - t

    def step(self, action: FloatArray) -> Any:
        t = time.perf_counter()
        try:
            return self.env.step(action)
        finally:
            dt = time.perf_counter() - t
            self.seconds += dt
            self.steps += 1
            if self.observe is not None:
                self.observe(dt)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)


class TimedPolicy:
    """Proxy of a low-level policy (`act`) or a meta policy (`select`) that accumulates their wall time."""

    def __init__(self, policy: Any, observe: Callable[[float], None] | None = None) -> None:
        self.policy = policy
        self.observe = observe
        self.seconds = 0.0

    def act(self, obs: FloatArray, goal: FloatArray, deterministic: bool) -> FloatArray:
        t = time.perf_counter()
        out: FloatArray = self.policy.act(obs, goal, deterministic)
        dt = time.perf_counter() - t
        self.seconds += dt
        if self.observe is not None:
            self.observe(dt)
        return out

    def select(self, obs: FloatArray, cands: FloatArray, mask: FloatArray, greedy: bool, rng: Any) -> int:
        t = time.perf_counter()
        out = self.policy.select(obs, cands, mask, greedy, rng)
        self.seconds += time.perf_counter() - t
        return int(out)


def _make_env(task: str, env_factory: EnvFactory) -> Any:
    if callable(env_factory):
        return env_factory()
    return build_env(task, env_factory)


def release_build_memory() -> None:
    """Give back what building the env left behind: MuJoCo's asset cache (the decoded meshes of
    the model just compiled, ~140 MB for the Sawyer scenes; an env rebuilt after a failure
    decodes them again) and the C heap's free pages (glibc `malloc_trim(0)`). Safe anywhere: each
    part is skipped where it does not apply (no MuJoCo loaded, not glibc)."""
    mujoco = sys.modules.get("mujoco")
    if mujoco is not None and hasattr(mujoco, "mj_clearCache"):
        mujoco.mj_clearCache(mujoco.mj_getCache())
    if not sys.platform.startswith("linux"):
        return
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # not glibc (e.g. musl has no malloc_trim)
        pass


class RolloutWorker:
    """One rollout actor (see the module docstring for the contract).

    cfg_dict: `TrainConfig.to_dict()` of the run. index: the actor id (>= 0, unique in the run).
    grpc_target: "host:port" of the learner's weight service. redis_url: the replay's Redis
    (password: `redis_password`, else $SILO_REDIS_PASSWORD). token: the gRPC bearer token (None:
    $SILO_GRPC_TOKEN; "": none). metrics_port: Prometheus port (0: a free one; -1: no endpoint).
    """

    def __init__(
        self,
        cfg_dict: dict[str, Any],
        index: int,
        grpc_target: str,
        redis_url: str,
        token: str | None,
        metrics_port: int,
        *,
        key_prefix: str = "silo",
        redis_password: str | None = None,
        env_factory: EnvFactory = None,
        weights_every: int = 10,
        max_lead: int = 0,
        metrics_host: str = "127.0.0.1",
        advertise_host: str | None = None,
        max_env_failures: int = 5,
        first_weights_timeout_s: float = 600.0,
        lean: bool = True,
    ) -> None:
        if index < 0:
            raise ValueError(f"actor index must be >= 0, not {index}")
        self.cfg = TrainConfig.from_dict(dict(cfg_dict))
        self.index = int(index)
        self.key_prefix = key_prefix
        self.env_factory = env_factory
        self.weights_every = int(weights_every)
        self.max_lead = int(max_lead)
        self.max_env_failures = int(max_env_failures)
        self.first_weights_timeout_s = float(first_weights_timeout_s)
        self.reconstructed = ray_actor_restarted()
        self.lean = bool(lean)
        torch.set_num_threads(self.cfg.torch_threads)

        self.writer = RedisReplayWriter(
            redis_url, redis_password, key_prefix, capacity_episodes=self.cfg.replay_episodes
        )
        self.ctl = ControlPlane(connect(redis_url, redis_password, socket_timeout_s=10.0, retries=2), key_prefix)
        self.start_seq = self.writer.next_seq(self.index)
        self.seq = self.start_seq
        base = self.cfg.seed + self.index
        if self.start_seq == 0:
            self.rng = np.random.default_rng(base)
            torch.manual_seed(base)
        else:
            ss = np.random.SeedSequence([base, self.start_seq])
            self.rng = np.random.default_rng(ss)
            torch.manual_seed(int(ss.generate_state(1, dtype=np.uint64)[0] % (2**63)))

        self.train_demos = load_demo_positions(self.cfg.train_demos, self.cfg.task)
        self.prom = PrometheusWriter()
        step_hist = self.prom.histograms.histogram("actor/env_step_seconds")
        act_hist = self.prom.histograms.histogram("actor/inference_seconds")
        self._observe_step = step_hist.observe
        self._observe_act = act_hist.observe
        self.env = TimedEnv(_make_env(self.cfg.task, env_factory), self._observe_step)
        # the agent only acts: its own replay buffers are the learner's, not used here
        agent_cfg = dataclasses.replace(self.cfg, replay_episodes=1) if self.lean else self.cfg
        self.agent = SiloAgent.for_env(agent_cfg, self.env)
        self.low = TimedPolicy(self.agent.low, self._observe_act)
        self.meta = TimedPolicy(self.agent.meta)
        self.control = ControlState()
        self.version = 0

        self.client = WeightClient(grpc_target, token=token)
        self.sub = WeightSubscriber(self.client, self._apply).start()
        self._stop = threading.Event()
        self.episodes = self.env_steps = self.subgoals_chosen = self.subgoals_reached = self.successes = 0
        self.inserted = self.duplicates = self.env_failures = self.redis_errors = 0
        self.backpressure_s = 0.0
        self.inference_s = 0.0
        self.env_s = 0.0
        self.episode_wall_s = 0.0
        self._consecutive_failures = 0
        self.metrics_port = -1
        self._export()  # every metric exists before the endpoint is announced
        if metrics_port >= 0:
            try:
                self.metrics_port = serve_metrics(self.prom.registry, port=metrics_port, host=metrics_host)
            except OSError as exc:  # the port of a previous life may still be held: take any
                log.warning("actor %d: metrics port %d busy (%s); using a free one", self.index, metrics_port, exc)
                self.metrics_port = serve_metrics(self.prom.registry, port=0, host=metrics_host)
            try:
                self.ctl.register_endpoint(
                    f"actor-{self.index}", f"{reachable_host(metrics_host, advertise_host)}:{self.metrics_port}"
                )
            except redis.RedisError:
                pass
        if self.lean:
            release_build_memory()
        announce_process(self.ctl, f"actor-{self.index}", "actor", self.reconstructed)
        log.info(
            "actor %d up (pid %d, seq from %d, restarted=%s)", self.index, os.getpid(), self.seq, self.reconstructed
        )

    # -- weights ---------------------------------------------------------------------------
    def _apply(self, version: int, weights: dict[str, torch.Tensor]) -> None:
        self.agent.load_weights(weights, strict=False)
        self.control = read_control(weights, self.control)
        self.agent.learned_meta.epsilon = self.control.epsilon
        self.version = int(version)

    def _wait_for_weights(self) -> bool:
        deadline = time.monotonic() + self.first_weights_timeout_s
        while not self._stopped():
            if self.version >= 1 or self.sub.update_now():  # applied already (an earlier run() call)
                return True
            if time.monotonic() > deadline:
                raise TimeoutError(
                    f"actor {self.index}: no weights from the learner in {self.first_weights_timeout_s} s"
                )
            self.sub.wait_for_version(1, 0.5)
        return False

    # -- control ---------------------------------------------------------------------------
    def _stopped(self) -> bool:
        if self._stop.is_set():
            return True
        try:
            return self.ctl.stop_requested() is not None
        except redis.RedisError:
            self.redis_errors += 1
            return False

    def _backpressure(self) -> bool:
        """True (after a short wait) while the learner is `max_lead` or more episodes behind."""
        if self.max_lead <= 0:
            return False
        try:
            lead = self.ctl.lead()
        except redis.RedisError:
            self.redis_errors += 1
            return False
        if lead < self.max_lead:
            return False
        t = time.perf_counter()
        self._stop.wait(0.05)
        self.backpressure_s += time.perf_counter() - t
        return True

    # -- one episode -----------------------------------------------------------------------
    def _rebuild_env(self) -> None:
        try:
            self.env.env.close()
        except Exception:
            log.exception("actor %d: closing the failed env raised", self.index)
        self.env.env = _make_env(self.cfg.task, self.env_factory)

    def _rollout(self) -> RolloutResult | None:
        demo = self.train_demos[int(self.rng.integers(len(self.train_demos)))]
        try:
            res = rollout(
                self.env,
                demo,
                self.meta,
                self.low,
                window_size=self.cfg.meta_window,
                threshold_m=self.cfg.threshold_m,
                greedy=False,
                rng=self.rng,
                seed=int(self.rng.integers(2**31)),
                random_actions=self.control.random_actions,
            )
        except Exception as exc:
            self.env_failures += 1
            self._consecutive_failures += 1
            log.warning("actor %d: episode failed (%s: %s); rebuilding the env", self.index, type(exc).__name__, exc)
            if self._consecutive_failures >= self.max_env_failures:
                raise RuntimeError(
                    f"actor {self.index}: {self._consecutive_failures} failed episodes in a row"
                ) from exc
            self._rebuild_env()
            return None
        self._consecutive_failures = 0
        return res

    def _insert(self, rec: EpisodeRecord) -> bool:
        """Store `rec`, retrying through Redis outages; False only if stopped before it was stored."""
        backoff = 0.2
        while True:
            t = time.perf_counter()
            try:
                n = self.writer.insert(rec)
            except redis.AuthenticationError:
                raise
            except redis.RedisError as exc:
                self.redis_errors += 1
                log.warning("actor %d: insert of seq %d failed (%s); retrying", self.index, rec.seq, exc)
                if self._stop.wait(backoff):
                    return False
                backoff = min(2.0, backoff * 2)
                continue
            self.prom.observe("actor/insert_seconds", time.perf_counter() - t)
            if n == 0:
                self.duplicates += 1  # an earlier attempt was stored; its reply was lost
            else:
                self.inserted += 1
            return True

    # -- the loop --------------------------------------------------------------------------
    def run(self, max_episodes: int | None = None) -> dict[str, Any]:
        """Roll out and insert episodes until stopped (see the module docstring); returns `info()`."""
        if not self._wait_for_weights():
            return self.info()
        done = 0
        while max_episodes is None or done < max_episodes:
            if self._stopped():
                break
            if self._backpressure():
                continue
            self.sub.maybe_update(every_k_episodes=self.weights_every)
            t0 = time.perf_counter()
            env_s0, inf_s0 = self.env.seconds, self.low.seconds + self.meta.seconds
            res = self._rollout()
            if res is None:
                continue
            rec = EpisodeRecord(
                actor_id=self.index,
                seq=self.seq,
                low=res.low,
                meta=res.meta,
                env_steps=res.env_steps,
                policy_version=self.version,
            )
            if not self._insert(rec):
                break
            self.seq += 1
            done += 1
            dt = time.perf_counter() - t0
            self.episode_wall_s += dt
            self.env_s += self.env.seconds - env_s0
            self.inference_s += self.low.seconds + self.meta.seconds - inf_s0
            self.episodes += 1
            self.env_steps += res.env_steps
            self.subgoals_chosen += len(res.chosen)
            self.subgoals_reached += res.subgoals_reached
            self.successes += int(res.success)
            self.prom.observe("actor/episode_seconds", dt)
            self._export()
            if self.lean and self.episodes == 1:
                release_build_memory()  # what the first episode's warm-up (JIT, first contacts) freed
        self._export()
        return self.info()

    def _export(self) -> None:
        self.prom.scalars(
            self.env_steps,
            {
                "actor/env_steps_total": self.env_steps,
                "actor/episodes_total": self.episodes,
                "actor/subgoals_chosen_total": self.subgoals_chosen,
                "actor/subgoals_reached_total": self.subgoals_reached,
                "actor/successes_total": self.successes,
                "actor/inserted_total": self.inserted,
                "actor/duplicates_total": self.duplicates,
                "actor/env_failures_total": self.env_failures,
                "actor/redis_errors_total": self.redis_errors,
                "actor/weight_fetches_total": self.sub.fetches,
                "actor/weight_version": self.version,
                "actor/weight_lag": self.sub.lag,
                "actor/epsilon": self.control.epsilon,
                "actor/random_actions": float(self.control.random_actions),
                "actor/seq": self.seq,
                "actor/backpressure_wait_seconds_total": self.backpressure_s,
                "actor/env_time_seconds_total": self.env_s,
                "actor/inference_time_seconds_total": self.inference_s,
            },
        )

    # -- queries (callable while `run` runs: the Ray actor has max_concurrency > 1) --------------
    def stop(self) -> None:
        """Make `run` return after the current episode (and stop waiting on Redis)."""
        self._stop.set()

    def pid(self) -> int:
        return os.getpid()

    def info(self) -> dict[str, Any]:
        """Counters of this process's life (JSON-able). `start_seq` > 0 after a restart."""
        return {
            "index": self.index,
            "pid": os.getpid(),
            "start_seq": self.start_seq,
            "seq": self.seq,
            "reconstructed": self.reconstructed,
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "inserted": self.inserted,
            "duplicates": self.duplicates,
            "env_failures": self.env_failures,
            "redis_errors": self.redis_errors,
            "weight_version": self.version,
            "weight_fetches": self.sub.fetches,
            "metrics_port": self.metrics_port,
            "env_seconds": round(self.env_s, 4),
            "inference_seconds": round(self.inference_s, 4),
            "episode_seconds": round(self.episode_wall_s, 4),
            "backpressure_seconds": round(self.backpressure_s, 4),
            "env_steps_per_s": round(self.env_steps / self.episode_wall_s, 2) if self.episode_wall_s else 0.0,
        }

    def close(self) -> None:
        """Release the env, the gRPC channel, Redis connections and the metrics port."""
        self._stop.set()
        self.sub.close()
        self.client.close()
        self.writer.close()
        self.ctl.r.close()
        if self.metrics_port >= 0:
            stop_metrics(self.metrics_port)
        try:
            self.env.env.close()
        except Exception:
            pass


LEAN_ENV_VARS = {"MALLOC_ARENA_MAX": "2"}
"""The actor process's environment additions (read by glibc at the process's start)."""


def remote_worker_class(num_cpus: float = 1.0, max_concurrency: int = 4, lean: bool = True) -> Any:
    """`RolloutWorker` as a Ray actor class: restarted forever after a crash (`max_restarts=-1`),
    its pending `run` retried (`max_task_retries=-1`); threaded so `info` / `stop` answer while
    `run` runs. `lean`: its process starts with `LEAN_ENV_VARS` (see the module docstring)."""
    import ray

    extra: dict[str, Any] = {"runtime_env": {"env_vars": dict(LEAN_ENV_VARS)}} if lean else {}
    return ray.remote(RolloutWorker).options(
        num_cpus=num_cpus, max_restarts=-1, max_task_retries=-1, max_concurrency=max_concurrency, **extra
    )
