"""What the learner reports, as pure functions of its counters: metrics.csv rows, the Prometheus
and TensorBoard values, and `learner_summary.json`.

Times are `time.monotonic()` seconds, passed in (`now`), so each function gives the same answer
for the same inputs.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from silo.metrics_csv import eval_row


class Counts(Protocol):
    """The agent's counters (`SiloAgent`)."""

    env_steps: int
    episodes: int
    updates: int


@dataclass
class Throughput:
    """This process's clock: when it started, from which env step, and its first new episode.

    `start`: setup time; `start_steps`: env steps it started from (a resumed run: the
    checkpoint's); `resumed`: whether it resumed. `first_episode_*`: the time and counters just
    before the first episode this process mirrored (None / 0 before that).
    """

    start: float
    start_steps: int
    resumed: bool
    first_episode_t: float | None = None
    first_episode_steps: int = 0
    first_episode_updates: int = 0

    def note_episode(self, now: float, steps_before: int, updates: int) -> None:
        """Record the first new episode (`steps_before`: env steps before it); later ones change nothing."""
        if self.first_episode_t is None:
            self.first_episode_t, self.first_episode_steps, self.first_episode_updates = now, steps_before, updates


@dataclass
class Rates:
    """Updates, episodes and env steps per second over the last report interval."""

    updates_per_s: float = 0.0
    episodes_per_s: float = 0.0
    steps_per_s: float = 0.0


def rates_between(mark: tuple[float, int, int, int], now: float, counts: Counts, last: Rates) -> Rates:
    """The rates from `mark` = (time, updates, episodes, env steps) to `now`; `last` if no time passed."""
    t0, u0, e0, s0 = mark
    dt = now - t0
    if dt <= 0:
        return last
    return Rates((counts.updates - u0) / dt, (counts.episodes - e0) / dt, (counts.env_steps - s0) / dt)


def eval_metrics_row(
    result: Mapping[str, Any],
    source: str,
    version: int,
    env_steps: int,
    counts: Counts,
    clock: Throughput,
    now: float,
    train: Mapping[str, float],
    stats: Mapping[str, float],
    episodes: int | None = None,
    updates: int | None = None,
) -> dict[str, Any]:
    """The metrics.csv row of an evaluation of weights `version` at `env_steps` (`source`:
    "evaluator" or "final"); `episodes` / `updates`: the counters when the weights were taken
    (None: the current ones).

    An evaluation of weights from before this process started (a resumed run: the previous
    learner's last weights, evaluated after it stopped) gets no wall time or rate: this process's
    clock says nothing about when those steps were made.
    """
    earlier = source == "evaluator" and clock.resumed and env_steps <= clock.start_steps
    elapsed = now - clock.start
    counters = {
        "env_steps": env_steps,
        "episodes": counts.episodes if episodes is None else episodes,
        "updates": counts.updates if updates is None else updates,
        "wall_s": "" if earlier else round(elapsed, 1),
        "steps_per_s": "" if earlier else round((counts.env_steps - clock.start_steps) / max(elapsed, 1e-9), 1),
    }
    rounded = {k: round(v, 5) for k, v in train.items()}
    return eval_row(counters, result, rounded, stats, weights_version=version, source=source)


def summary(
    counts: Counts,
    clock: Throughput,
    now: float,
    weights_version: int,
    redis_errors: int,
    mirror: Mapping[str, int],
) -> dict[str, Any]:
    """`learner_summary.json`: throughput of this learner process, from its first new episode to
    `now` (rates 0.0 when none came, e.g. a run resumed at its budget for its final evaluation)."""
    if clock.first_episode_t is None:
        t0, steps, updates = now, 0, 0
    else:
        t0 = clock.first_episode_t
        steps = counts.env_steps - clock.first_episode_steps
        updates = counts.updates - clock.first_episode_updates
    wall = now - t0
    return {
        "env_steps": counts.env_steps,
        "episodes": counts.episodes,
        "updates": counts.updates,
        "setup_s": round(t0 - clock.start, 3),
        "train_wall_s": round(wall, 3),
        "env_steps_per_s": round(steps / wall, 2) if wall > 0 else 0.0,
        "updates_per_s": round(updates / wall, 2) if wall > 0 else 0.0,
        "resumed": clock.resumed,
        "weights_version": weights_version,
        "redis_errors": redis_errors,
        "mirror": dict(mirror),
    }


def mean_or_zero(values: Iterable[float]) -> float:
    items = list(values)
    return float(np.mean(items)) if items else 0.0


def limiter_values(
    limiter_stats: Mapping[str, float], sample_allowance: int, insert_allowance: int, wait_s: float, held: int
) -> dict[str, float]:
    """The `limiter/...` values: the limiter's counts and allowances, seconds the learner waited
    for episodes and times an insert was held back."""
    return {
        "limiter/inserts_total": limiter_stats["inserts"],
        "limiter/samples_total": limiter_stats["samples"],
        "limiter/diff": limiter_stats["diff"],
        "limiter/sample_allowance": sample_allowance,
        "limiter/insert_allowance": insert_allowance,
        "limiter/sample_wait_seconds_total": wait_s,
        "limiter/insert_held_total": held,
    }


def tensorboard_values(values: Mapping[str, float], train: Mapping[str, float], episodes: int) -> dict[str, float]:
    """What goes to TensorBoard of the Prometheus `values`: no `_total` counters, no NaN, plus the
    rollout figures the local runner plots (`rollout/subgoal_success`, `rollout/episodes`)."""
    tb = {k: v for k, v in values.items() if not k.endswith("_total")}
    tb["rollout/subgoal_success"] = train["train_subgoal_success"]
    tb["rollout/episodes"] = episodes
    return {k: v for k, v in tb.items() if np.isfinite(v)}


@dataclass
class ReplaySizes:
    episodes: int
    steps: int
    meta_transitions: int


def learner_values(
    counts: Counts,
    rates: Rates,
    replay: ReplaySizes,
    *,
    epsilon: float,
    weights_version: int,
    publishes: int,
    mirror_lag: float,
    policy_lag: Iterable[int],
    redis_errors: int,
    target_env_steps: int,
    mirror: Mapping[str, int],
    train: Mapping[str, float],
    stats: Mapping[str, float],
) -> dict[str, float]:
    """The `learner/...`, `mirror/...` and update (`low/...`, `meta/...`) values of one report."""
    return {
        "learner/env_steps_total": counts.env_steps,
        "learner/episodes_total": counts.episodes,
        "learner/updates_total": counts.updates,
        "learner/updates_per_s": rates.updates_per_s,
        "learner/episodes_per_s": rates.episodes_per_s,
        "learner/env_steps_per_s": rates.steps_per_s,
        "learner/replay_episodes": replay.episodes,
        "learner/replay_steps": replay.steps,
        "learner/meta_transitions": replay.meta_transitions,
        "learner/epsilon": epsilon,
        "learner/weights_version": weights_version,
        "learner/weights_publishes_total": publishes,
        "learner/mirror_lag_episodes": mirror_lag,
        "learner/policy_lag_versions": mean_or_zero(policy_lag),
        "learner/redis_errors_total": redis_errors,
        "learner/target_env_steps": target_env_steps,
        **{f"mirror/{k}_total": float(v) for k, v in mirror.items()},
        **{f"learner/{k}": v for k, v in train.items()},
        **stats,
    }
