"""Algorithm 1 (ROLLOUT): one hierarchical episode following one demonstration.

Used unchanged by every runner (local training, evaluation, Ray actors). The meta policy picks
a frame g among the w frames after the last reached frame i (Eq. 1); the low-level policy acts
until the embedding phi(o_t) = info["achieved_goal"] is within `threshold_m` of frame g or the
env episode ends. Reached: meta reward +1, next pick; the episode ends when g is the last
frame. Not reached: meta reward 0 and the episode is over (its time ran out).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from silo.agents.meta import MetaPolicy, window
from silo.arrays import FloatArray
from silo.replay import LowEpisode, MetaTransition


class LowPolicy(Protocol):
    def act(self, obs: FloatArray, goal: FloatArray, deterministic: bool) -> FloatArray: ...


@dataclass
class RolloutResult:
    """What one episode produced: replay items and the evaluation figures."""

    low: LowEpisode
    meta: list[MetaTransition]
    reached: list[int] = field(default_factory=list)
    """0-based demo frame indices reached, in order."""
    chosen: list[int] = field(default_factory=list)
    """0-based demo frame indices picked as sub-goals, in order (the last may be unreached)."""
    num_frames: int = 0
    env_steps: int = 0
    goal_distance_m: list[float] = field(default_factory=list)
    """Per chosen sub-goal: distance from the block to it when it was picked."""
    true_distance_m: list[float] = field(default_factory=list)
    """Per reached sub-goal: the *true* block position's distance to it when the embedding said
    reached (`info["true_achieved_goal"]`, set by a learned embedding such as the position
    predictor; the embedding's own distance when the env has no such key)."""
    threshold_m: float = 0.0
    """The sub-goal threshold the episode was run with (metres)."""
    embedding_checked: bool = False
    """The env reports `true_achieved_goal`: sub-goal checks are made on a learned embedding."""

    @property
    def success(self) -> bool:
        """Reached the demonstration's final frame."""
        return bool(self.reached) and self.reached[-1] == self.num_frames - 1

    @property
    def coverage(self) -> float:
        """Fraction of demonstration frames reached."""
        return len(self.reached) / self.num_frames

    @property
    def subgoals_reached(self) -> int:
        return len(self.reached)

    @property
    def reached_confirmed(self) -> list[bool]:
        """Per reached sub-goal: whether the true position was also within the threshold."""
        return [d < self.threshold_m for d in self.true_distance_m]

    @property
    def confirmed_success(self) -> bool:
        """Succeeded and the true position was within the threshold of the final frame too."""
        return self.success and self.reached_confirmed[-1]

    @property
    def confirmed_coverage(self) -> float:
        """Fraction of demonstration frames reached by the true position's check as well."""
        return sum(self.reached_confirmed) / self.num_frames


def _distance(env_info: dict[str, Any], goal: FloatArray, key: str = "achieved_goal") -> float:
    """Distance (m) from `env_info[key]` (`achieved_goal` where the key is absent) to `goal`."""
    return float(np.linalg.norm(np.asarray(env_info.get(key, env_info["achieved_goal"])) - goal))


def rollout(
    env: Any,
    demo_positions: FloatArray,
    meta: MetaPolicy,
    low: LowPolicy,
    *,
    window_size: int,
    threshold_m: float,
    greedy: bool,
    rng: np.random.Generator,
    seed: int | None = None,
    random_actions: bool = False,
) -> RolloutResult:
    """Run one episode of Algorithm 1 on `env` following `demo_positions` (T, goal_dim).

    `greedy` makes the meta policy greedy and the low-level deterministic (evaluation);
    `random_actions` replaces low-level actions with uniform ones (initial exploration).
    """
    demo = np.asarray(demo_positions, dtype=np.float32)
    num_frames = demo.shape[0]
    obs, info = env.reset(seed=seed)
    observations, achieved = [obs], [np.asarray(info["achieved_goal"], dtype=np.float32)]
    goals: list[FloatArray] = []
    actions: list[FloatArray] = []
    metas: list[MetaTransition] = []
    result = RolloutResult(
        low=None,  # type: ignore[arg-type]
        meta=metas,
        num_frames=num_frames,
        threshold_m=threshold_m,
        embedding_checked="true_achieved_goal" in info,
    )
    last, terminated, over = -1, False, False

    while not over:
        cands, mask = window(demo, last, window_size)
        k = meta.select(obs, cands, mask, greedy, rng)
        g = last + 1 + k
        goal = demo[g]
        obs_t0 = obs
        result.chosen.append(g)
        result.goal_distance_m.append(_distance(info, goal))
        reached = _distance(info, goal) < threshold_m
        while not reached and not over:
            if random_actions:
                action = rng.uniform(-1.0, 1.0, size=env.action_space.shape).astype(np.float32)
            else:
                action = low.act(obs, goal, deterministic=greedy)
            obs, _, terminated, truncated, info = env.step(action)
            observations.append(obs)
            achieved.append(np.asarray(info["achieved_goal"], dtype=np.float32))
            goals.append(goal)
            actions.append(np.asarray(action, dtype=np.float32))
            reached = _distance(info, goal) < threshold_m
            over = bool(terminated or truncated)
        if reached:
            result.reached.append(g)
            result.true_distance_m.append(_distance(info, goal, "true_achieved_goal"))
            last = g
        over = over or not reached or g == num_frames - 1
        next_cands, next_mask = window(demo, last, window_size)
        metas.append(
            MetaTransition(
                obs=obs_t0,
                cands=cands,
                mask=mask,
                choice=k,
                reward=1.0 if reached else 0.0,
                next_obs=obs,
                next_cands=next_cands,
                next_mask=next_mask,
                done=over,
            )
        )

    if not actions:  # every frame was reached without moving: keep one no-op step for the replay
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        obs, _, terminated, _, info = env.step(action)
        observations.append(obs)
        achieved.append(np.asarray(info["achieved_goal"], dtype=np.float32))
        goals.append(demo[-1])
        actions.append(action)
    result.low = LowEpisode(
        obs=np.asarray(observations, dtype=np.float32),
        achieved=np.asarray(achieved, dtype=np.float32),
        goals=np.asarray(goals, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        terminated=bool(terminated),
    )
    result.env_steps = len(actions)
    return result
