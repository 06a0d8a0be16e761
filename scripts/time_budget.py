"""Is the episode's step limit what ends the chains? Steps spent per pick on held-out demos.

    python scripts/time_budget.py CHECKPOINT DEMOS [--num 100] [--out FILE]

Every miss in Algorithm 1 ends at the env's step limit (or an early termination), so a low
reach rate for long picks can mean "stuck" or "too slow for the steps left". For each held-out
episode (greedy policies, the evaluation's seeds) this records, per pick: the distance to the
sub-goal when picked (m), the steps it took (reached) or the steps that were left (missed), and
the object's speed over the reached picks (m per step). Prints and writes the summary as JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config
from silo.demos.format import load_demos
from silo.embeddings import wrap_env
from silo.envs import make_task
from silo.evaluate import EVAL_SEED_BASE
from silo.evaluate_cli import _resolve
from silo.rollout import rollout
from silo.subgoals import demo_subgoals


class _Counting:
    """Env wrapper counting steps since reset (the rollout's clock)."""

    def __init__(self, env: Any) -> None:
        self.env, self.t = env, 0
        self.action_space = env.action_space

    def reset(self, **kw: Any) -> Any:
        self.t = 0
        return self.env.reset(**kw)

    def step(self, action: np.ndarray) -> Any:
        self.t += 1
        return self.env.step(action)


class _Clocked:
    """Meta wrapper recording the env step at which each pick is made."""

    def __init__(self, meta: Any, env: _Counting) -> None:
        self.meta, self.env, self.times = meta, env, []  # type: ignore[var-annotated]

    def select(self, *a: Any, **kw: Any) -> int:
        self.times.append(self.env.t)
        return int(self.meta.select(*a, **kw))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    path = _resolve(Path(a.checkpoint))
    cfg = read_config(path)
    torch.set_num_threads(1)
    demos = load_demos(a.demos)[: a.num]
    env = _Counting(wrap_env(make_task(cfg.task), cfg))
    agent = SiloAgent.for_env(cfg, env.env)
    load_weights(agent, path)
    limit = int(env.env.unwrapped.max_episode_steps)
    rng = np.random.default_rng(cfg.seed)
    picks: list[dict[str, Any]] = []
    episodes: list[dict[str, Any]] = []
    for i, d in enumerate(demos):
        clock = _Clocked(agent.meta, env)
        sub = demo_subgoals(cfg.task, d.frames)
        r = rollout(
            env,
            sub,
            clock,
            agent.low,
            window_size=cfg.meta_window,
            threshold_m=cfg.threshold_m,
            greedy=True,
            rng=rng,
            seed=EVAL_SEED_BASE + i,
        )
        ends = [*clock.times[1:], env.t]
        for g, dist, t0, t1 in zip(r.chosen, r.goal_distance_m, clock.times, ends, strict=True):
            pick = {"dist": dist, "reached": g in r.reached, "steps": t1 - t0, "left": limit - t0}
            if not pick["reached"]:
                pick.update(
                    demo=i,
                    frame=g,
                    goal=sub[g].tolist(),
                    object_end=r.low.achieved[-1].tolist(),
                    gripper_end=r.low.obs[-1][7:10].tolist(),
                )
            picks.append(pick)
        episodes.append({"success": r.success, "steps": env.t, "terminated": bool(r.low.terminated)})
    env.env.close()
    reached = [q for q in picks if q["reached"] and q["steps"] > 0]
    missed = [q for q in picks if not q["reached"]]
    speed = np.array([q["dist"] / q["steps"] for q in reached])
    succ_steps = [e["steps"] for e in episodes if e["success"]]
    by_bin: dict[str, Any] = {}
    for lo, hi in ((0.0, 0.04), (0.04, 0.06), (0.06, 0.08), (0.08, 0.12), (0.12, 1.0)):
        rs = [q["steps"] for q in reached if lo <= q["dist"] < hi]
        ms = [q["left"] for q in missed if lo <= q["dist"] < hi]
        by_bin[f"{lo:.2f}-{hi:.2f}"] = {
            "reached": len(rs),
            "median_steps_when_reached": float(np.median(rs)) if rs else None,
            "max_steps_when_reached": int(max(rs)) if rs else None,
            "missed": len(ms),
            "median_steps_left_when_missed": float(np.median(ms)) if ms else None,
        }
    out = {
        "checkpoint": a.checkpoint,
        "episodes": len(episodes),
        "step_limit": limit,
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "terminated_early": int(sum(e["terminated"] for e in episodes)),
        "steps_used_by_successes": {
            "median": float(np.median(succ_steps)) if succ_steps else None,
            "max": int(max(succ_steps)) if succ_steps else None,
        },
        "missed_picks": len(missed),
        "missed_with_under_5_steps_left": int(sum(q["left"] < 5 for q in missed)),
        "missed_with_over_20_steps_left": int(sum(q["left"] > 20 for q in missed)),
        "object_speed_m_per_step": {
            "median": float(np.median(speed)) if speed.size else None,
            "p90": float(np.percentile(speed, 90)) if speed.size else None,
        },
        "by_distance_m": by_bin,
        "missed_detail": missed,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
