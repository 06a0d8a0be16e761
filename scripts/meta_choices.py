"""What does the learned meta policy pick at the obstacle, and what do its Q-values say?

    python scripts/meta_choices.py CHECKPOINT DEMOS [--num 100] [--meta-window W] [--out FILE]

For Obstacle push (and its real twin): every held-out episode is rolled out with greedy policies
and the evaluation's seeds; at each meta pick the window's candidate frames are classed by where
they put the block relative to the obstacle (xy, axis-aligned squares):
`infeasible` (no collision-free block centre within the sub-goal threshold), `behind` (feasible,
past the obstacle and in line with it: the way round and back behind it) or `clear`
(`silo.envs.geometry.obstacle_frame_class`).

Prints and writes, per class of the chosen frame, how often it was picked and reached; for the
windows that held both an infeasible and a feasible frame, how often the meta chose an
infeasible one; and the mean Q(o_t, o_g) of each class in those windows (the meta's estimate of
the sub-goals still to be reached after picking it). `--meta-window` picks from another window
than the run's (as `silo eval --meta-window`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.agent import SiloAgent
from silo.checkpoint import load_weights
from silo.demos.format import load_demos
from silo.embeddings import wrap_env
from silo.envs import make_task
from silo.envs.geometry import obstacle_frame_class
from silo.evaluate import EVAL_SEED_BASE
from silo.evaluate_cli import checkpoint_config
from silo.rollout import rollout
from silo.subgoals import demo_subgoals

CLASSES = ("infeasible", "behind", "clear")


class _Recording:
    """Meta wrapper recording each pick's candidates, mask, raw Q-values and choice."""

    def __init__(self, meta: Any) -> None:
        self.meta, self.picks = meta, []  # type: ignore[var-annotated]

    def select(self, obs: np.ndarray, cands: np.ndarray, mask: np.ndarray, *a: Any, **kw: Any) -> int:
        choice = int(self.meta.select(obs, cands, mask, *a, **kw))
        with torch.no_grad():
            q = self.meta.q.window(torch.as_tensor(obs[None]), torch.as_tensor(cands[None]))[0].numpy()
        n = int(mask.sum())
        self.picks.append({"cands": np.asarray(cands)[:n].copy(), "q": q[:n].copy(), "choice": choice})
        return choice


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--num", type=int, default=100)
    p.add_argument("--meta-window", type=int, default=None)
    p.add_argument("--out", default=None)
    a = p.parse_args()
    path, cfg = checkpoint_config(Path(a.checkpoint), a.meta_window)
    if cfg.meta != "learned":
        raise SystemExit(f"{path}: meta is {cfg.meta!r}; this analysis needs a learned meta policy")
    torch.set_num_threads(1)
    env = wrap_env(make_task(cfg.task), cfg)
    box = env.unwrapped.obstacle_box()
    if box is None:
        raise SystemExit(f"{cfg.task}: the task has no obstacle")
    centre_xy, half_xy = np.asarray(box[0][:2], dtype=float), np.asarray(box[1][:2], dtype=float)
    agent = SiloAgent.for_env(cfg, env)
    load_weights(agent, path)
    rng = np.random.default_rng(cfg.seed)
    chosen = {c: {"picked": 0, "reached": 0} for c in CLASSES}
    mixed = {"windows": 0, "chose_infeasible": 0}
    q_by_class: dict[str, list[float]] = {c: [] for c in CLASSES}
    best_q_gap: list[float] = []
    successes = 0
    demos = load_demos(a.demos)[: a.num]
    for i, d in enumerate(demos):
        meta = _Recording(agent.meta)
        sub = demo_subgoals(cfg.task, d.frames)
        r = rollout(
            env,
            sub,
            meta,
            agent.low,
            window_size=cfg.meta_window,
            threshold_m=cfg.threshold_m,
            greedy=True,
            rng=rng,
            seed=EVAL_SEED_BASE + i,
        )
        successes += int(r.success)
        for pick, g in zip(meta.picks, r.chosen, strict=True):
            classes = [obstacle_frame_class(c[:2], centre_xy, half_xy, cfg.threshold_m) for c in pick["cands"]]
            picked = classes[pick["choice"]]
            chosen[picked]["picked"] += 1
            chosen[picked]["reached"] += int(g in r.reached)
            if "infeasible" in classes and any(c != "infeasible" for c in classes):
                mixed["windows"] += 1
                mixed["chose_infeasible"] += int(picked == "infeasible")
                for c, q in zip(classes, pick["q"], strict=True):
                    q_by_class[c].append(float(q))
                feas = [float(q) for c, q in zip(classes, pick["q"], strict=True) if c != "infeasible"]
                infeas = [float(q) for c, q in zip(classes, pick["q"], strict=True) if c == "infeasible"]
                best_q_gap.append(max(infeas) - max(feas))
    env.close()
    out = {
        "checkpoint": a.checkpoint,
        "meta_window": cfg.meta_window,
        "episodes": len(demos),
        "success_rate": successes / max(len(demos), 1),
        "chosen_by_class": {
            c: {**v, "reach_rate": v["reached"] / v["picked"] if v["picked"] else None} for c, v in chosen.items()
        },
        "windows_with_infeasible_and_feasible": mixed,
        "mean_q_in_those_windows": {c: float(np.mean(v)) if v else None for c, v in q_by_class.items()},
        "best_infeasible_q_minus_best_feasible_q": {
            "mean": float(np.mean(best_q_gap)) if best_q_gap else None,
            "share_positive": float(np.mean(np.array(best_q_gap) > 0)) if best_q_gap else None,
        },
    }
    text = json.dumps(out, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
