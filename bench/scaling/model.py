"""The scaling model of the distributed runner: env steps/s with N actors and one learner, from measured parts.

With a = actor CPU s per env step, L = learner CPU s per env step (u gradient steps per env step
times the update cost, plus the per-episode cost / T steps per episode), r = redis-server CPU s
per env step (`predict`):

    env steps/s = min(N / a,                         actors, one core each
                      1 / L,                         learner, one core (learner_processes = 1)
                      T * redis episodes/s,          Redis: its CPU and its fsync-bound insert rate
                      link bytes/s / bytes per step, the learner's and Redis's network link
                      C / (a + L + r))               C cores shared by all of them (when given)

The replay ratio: `updates_per_episode` gradient steps per episode, enforced by the learner's
`SampleToInsertRatio` (samples_per_insert = updates_per_episode, error buffer the same) with the
actors held back by `max_lead` = max(8, 4 N) unconsumed episodes: the learner never runs ahead of
the episodes nor the actors far ahead of the learner, so the run's rate is the slower of the two
sides.

Arithmetic only: the parts come from `bench/scaling/measure.py`'s figures (`parts_of`), the check
runs from `bench/scaling/check_runs.py`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

LINK_BYTES_PER_S = 10e9 / 8
"""The assumed network link of the learner / Redis host: 10 Gbit/s."""


@dataclass(frozen=True)
class Parts:
    """The measured parts of the model (units in the names; "step" = one env step)."""

    actor_cpu_s_per_step: float
    learner_cpu_s_per_update: float
    learner_cpu_s_per_episode: float
    """Mirror + publish + one weight fetch served, per consumed episode."""
    updates_per_step: float
    steps_per_episode: float
    redis_cpu_s_per_episode: float
    """redis-server CPU of one insert plus one mirror read."""
    redis_episodes_per_s: float
    """Measured insert rate (appendfsync always, several clients): a lower bound of Redis's."""
    weight_fetch_bytes: float
    episode_bytes: float
    link_bytes_per_s: float = LINK_BYTES_PER_S

    @property
    def learner_cpu_s_per_step(self) -> float:
        return (
            self.updates_per_step * self.learner_cpu_s_per_update
            + self.learner_cpu_s_per_episode / self.steps_per_episode
        )

    @property
    def redis_cpu_s_per_step(self) -> float:
        return self.redis_cpu_s_per_episode / self.steps_per_episode

    @property
    def link_bytes_per_step(self) -> float:
        """Weights out (one fetch per episode: the learner publishes once per `updates_per_episode`
        gradient steps, i.e. per consumed episode, and each actor fetches at most once per own
        episode) plus each episode twice (actor -> Redis, Redis -> learner)."""
        return (self.weight_fetch_bytes + 2 * self.episode_bytes) / self.steps_per_episode


def predict(parts: Parts, actors: int, cores: float | None = None, without: tuple[str, ...] = ()) -> dict[str, Any]:
    """Env steps/s of `actors` actors and one learner, each limit's value and the bottleneck.

    cores: None: every process has a core of its own (and Redis one); a number: all of them
    (actors, learner, Redis) share that many cores, besides each being at most one core.
    without: limits left out (e.g. ("learner",): what would bound the run if the learner kept up).
    """
    if actors < 1:
        raise ValueError(f"actors must be >= 1, not {actors}")
    limits = {
        "actors": actors / parts.actor_cpu_s_per_step,
        "learner": 1.0 / parts.learner_cpu_s_per_step,
        "redis": parts.steps_per_episode * min(1.0 / parts.redis_cpu_s_per_episode, parts.redis_episodes_per_s),
        "network": parts.link_bytes_per_s / parts.link_bytes_per_step,
    }
    if cores is not None:
        if cores <= 0:
            raise ValueError(f"cores must be > 0, not {cores}")
        demand = parts.actor_cpu_s_per_step + parts.learner_cpu_s_per_step + parts.redis_cpu_s_per_step
        limits["shared cores"] = cores / demand
    for name in without:
        limits.pop(name)
    bottleneck = min(limits, key=lambda k: limits[k])
    return {
        "actors": actors,
        "cores": cores,
        "env_steps_per_s": limits[bottleneck],
        "bottleneck": bottleneck,
        "limits": limits,
    }


def crossover(parts: Parts, part: str, without: tuple[str, ...] = (), max_actors: int = 1 << 20) -> int | None:
    """The fewest actors at which `part` ("learner", "redis", "network") is the bottleneck (own
    cores; `without` as in `predict`); None if it is not by `max_actors`."""

    def is_it(n: int) -> bool:
        return bool(predict(parts, n, without=without)["bottleneck"] == part)

    n = 1
    while n <= max_actors:
        if is_it(n):
            lo, hi = max(1, n // 2), n
            while lo < hi:
                mid = (lo + hi) // 2
                if is_it(mid):
                    hi = mid
                else:
                    lo = mid + 1
            return lo
        n *= 2
    return None


def hours(steps: float, steps_per_s: float) -> float:
    return steps / steps_per_s / 3600.0


def run_updates_per_step(steps: int, updates_per_episode: int, warmup: int, steps_per_episode: float) -> float:
    """Gradient steps per env step of a run of `steps` env steps (the limiter's exact count after warm-up)."""
    episodes = math.ceil(steps / steps_per_episode)
    updates = updates_per_episode * max(0, episodes - max(1, warmup) + 1)
    return float(updates / (episodes * steps_per_episode))


def parts_of(m: dict[str, Any], updates_per_episode: int) -> Parts:
    spe = m["redis_bytes_per_episode"]["steps_per_episode"]
    ins = m["redis_insert"]
    return Parts(
        actor_cpu_s_per_step=m["actor"]["cpu_s_per_step"],
        learner_cpu_s_per_update=m["learner"]["cpu_s_per_update"],
        learner_cpu_s_per_episode=m["learner"]["cpu_s_per_episode"],
        updates_per_step=updates_per_episode / spe,
        steps_per_episode=spe,
        redis_cpu_s_per_episode=ins["cpu_s_per_insert"] + ins["cpu_s_per_mirrored_episode"],
        redis_episodes_per_s=max(ins["one_client_episodes_per_s"], ins["clients_episodes_per_s"]),
        weight_fetch_bytes=float(m["weights"]["grpc_message_bytes"]),
        episode_bytes=float(m["redis_bytes_per_episode"]["encoded_fields"]),
    )


def saturation(parts: Parts, part: str) -> dict[str, Any]:
    """A part's limit (env steps/s, own cores) and the actors whose steps reach it."""
    limit = predict(parts, 1)["limits"][part]
    return {"env_steps_per_s": limit, "actors_to_reach": math.ceil(limit * parts.actor_cpu_s_per_step)}


def check(parts: Parts, runs: list[dict[str, Any]], cpus: int, updates_per_episode: int, warmup: int) -> list[Any]:
    """Each check run against the model with the cores it could have had."""
    out = []
    for got in runs:
        if "errors" in got:  # a run that did not start (see `check_runs`)
            continue
        n = got["actors"]
        ratio = run_updates_per_step(got["learner_env_steps"], updates_per_episode, warmup, parts.steps_per_episode)
        run_parts = dataclasses.replace(parts, updates_per_step=ratio)
        row: dict[str, Any] = {"actors": n, "measured_env_steps_per_s": got["learner_env_steps_per_s"]}
        for name, cores in (
            ("machine", min(n + 1, cpus)),
            ("probe", min(n + 1, max(got["available_cores_before"], 0.05))),
            ("used", min(n + 1, max(got["cores_used"], 0.05))),
        ):
            p = predict(run_parts, n, cores)
            row[f"{name}_cores"] = cores
            row[f"{name}_predicted_env_steps_per_s"] = p["env_steps_per_s"]
            row[f"{name}_bottleneck"] = p["bottleneck"]
            row[f"{name}_measured_over_predicted"] = got["learner_env_steps_per_s"] / p["env_steps_per_s"]
        row["run"] = got
        out.append(row)
    return out
