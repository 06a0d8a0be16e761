"""A position predictor's error on the frames a policy really meets, by height and grasp.

    python scripts/predictor_in_rollouts.py CHECKPOINT DEMOS --predictor DIR [--num 30] [--out FILE] [--any-embedding]

Runs CHECKPOINT's greedy policies on the first `--num` held-out demonstrations (the evaluation's
seeds) with sub-goals checked on the *true* object position, as `silo eval` does for a
state-embedding policy, and at every reset and step renders DIR's camera and predicts the
object's xyz. The trajectories are therefore the state policy's own, and the predictor is only
watched. Prints and writes the predictor's error (mm) over those frames, by the object's height
above its resting height and by whether the gripper holds it (the object centre within
`HELD_M` of the end-effector, `info["eef_pos"]`). This is the distribution a predictor meets in
the loop, unlike the held-out split of `silo embeddings collect`, which also places blocks in the
air with no gripper near them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config
from silo.demos.format import load_demos
from silo.embeddings.dataset import SceneCamera
from silo.embeddings.position_predictor import PositionPredictor, error_stats_mm, load_predictor
from silo.envs import geometry as geo
from silo.envs import make_task
from silo.evaluate import evaluate
from silo.evaluate_cli import _resolve
from silo.subgoals import demo_subgoals

HELD_M = 0.02
"""Object centre within this of the end-effector (m): the gripper holds it."""
HEIGHT_BINS_CM = ((-10.0, 0.5), (0.5, 2.0), (2.0, 5.0), (5.0, 10.0), (10.0, 100.0))


class _Watch(gym.Wrapper[np.ndarray, np.ndarray, np.ndarray, np.ndarray]):
    """Records (true xyz, predicted xyz, eef xyz) at every reset and step; changes nothing."""

    def __init__(self, env: Any, predictor: PositionPredictor) -> None:
        super().__init__(env)
        self.predictor = predictor
        self.camera = SceneCamera(env.unwrapped.scene, predictor.camera, predictor.model.size)
        self.rows: list[np.ndarray] = []

    @property
    def max_episode_steps(self) -> int:
        return int(getattr(self.env, "max_episode_steps"))  # noqa: B009

    def _see(self, info: dict[str, Any]) -> None:
        guess = self.predictor.predict(self.camera.render())
        self.rows.append(np.concatenate([info["achieved_goal"], guess, info["eef_pos"]]))

    def reset(self, **kw: Any) -> Any:
        obs, info = self.env.reset(**kw)
        self._see(info)
        return obs, info

    def step(self, action: np.ndarray) -> Any:
        out = self.env.step(action)
        self._see(out[4])
        return out

    def close(self) -> None:
        self.camera.close()
        super().close()


def _stats(true: np.ndarray, guess: np.ndarray, sel: np.ndarray) -> dict[str, Any]:
    stats: dict[str, Any] = error_stats_mm(guess[sel], true[sel])
    stats["frames"] = int(sel.sum())
    stats["within_2cm"] = float(np.mean(np.linalg.norm(guess[sel] - true[sel], axis=1) < 0.02))
    stats["z_mean_mm"] = float(np.mean(np.abs(guess[sel, 2] - true[sel, 2])) * 1000.0)
    stats["bias_xyz_mm"] = [float(v) for v in np.mean(guess[sel] - true[sel], axis=0) * 1000.0]
    return stats


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint")
    p.add_argument("demos")
    p.add_argument("--predictor", required=True)
    p.add_argument("--num", type=int, default=30)
    p.add_argument("--out", default=None)
    p.add_argument(
        "--any-embedding",
        action="store_true",
        help="also take a policy trained on another embedding (a position predictor): it is still rolled out "
        "with sub-goals checked on the true position, as `silo eval --embedding state` does",
    )
    a = p.parse_args()
    path = _resolve(Path(a.checkpoint))
    cfg = read_config(path)
    if cfg.embedding != "state" and not a.any_embedding:
        raise SystemExit(
            f"{a.checkpoint}: needs a state-embedding policy, got {cfg.embedding!r} (--any-embedding to take it)"
        )
    predictor = load_predictor(a.predictor)
    if predictor.task != cfg.task:
        raise SystemExit(f"{a.predictor} is a {predictor.task!r} predictor; the policy is {cfg.task!r}")
    torch.set_num_threads(1)
    demos = load_demos(a.demos)[: a.num]
    env = _Watch(make_task(cfg.task), predictor)
    agent = SiloAgent.for_env(cfg, env.env)
    load_weights(agent, path)
    figures = evaluate(
        env,
        [demo_subgoals(cfg.task, d.frames) for d in demos],
        agent.meta,
        agent.low,
        window_size=cfg.meta_window,
        threshold_m=cfg.threshold_m,
        seed=cfg.seed,
    )
    env.close()
    rows = np.stack(env.rows)
    true, guess, eef = rows[:, 0:3], rows[:, 3:6], rows[:, 6:9]
    height_cm = (true[:, 2] - geo.BLOCK_REST_Z) * 100.0
    held = np.linalg.norm(true - eef, axis=1) < HELD_M
    out: dict[str, Any] = {
        "checkpoint": a.checkpoint,
        "trained_embedding": cfg.embedding,
        "predictor": a.predictor,
        "episodes": len(demos),
        "success_rate_true_check": float(figures["success_rate"]),
        "all": _stats(true, guess, np.ones(len(rows), dtype=bool)),
        "held": _stats(true, guess, held) if held.any() else None,
        "not_held": _stats(true, guess, ~held) if (~held).any() else None,
        "by_height": {},
    }
    for lo, hi in HEIGHT_BINS_CM:
        sel = (height_cm >= lo) & (height_cm < hi)
        if sel.any():
            key = f"{max(lo, 0.0):g}-{hi:g} cm" if lo >= 0 else f"<{hi:g} cm"
            out["by_height"][key] = _stats(true, guess, sel)
    for k in ("all", "held", "not_held"):
        s = out[k]
        if s:
            print(
                f"{k:>9}: {s['frames']:6d} frames, mean {s['mean_mm']:.1f} mm, median {s['median_mm']:.1f}, "
                f"p90 {s['p90_mm']:.1f}, within 2 cm {s['within_2cm']:.2f}"
            )
    for key, s in out["by_height"].items():
        print(
            f"height {key:>9}: {s['frames']:6d} frames, mean {s['mean_mm']:.1f} mm, median {s['median_mm']:.1f}, "
            f"p90 {s['p90_mm']:.1f}, |z| {s['z_mean_mm']:.1f}, bias xyz {np.round(s['bias_xyz_mm'], 1)}"
        )
    text = json.dumps(out, indent=1)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
