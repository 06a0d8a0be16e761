"""Flat baseline: Stable-Baselines3 SAC + HER towards a demonstration's final frame, scored like SILO.

The agent a user would pick instead of SILO: one goal-conditioned SAC policy whose goal is the
block's xyz at the last frame of a demonstration (`FlatGoalEnv` in `bench/_flat_goal_env.py`).
Training goals: the final frames of the 20 train demos (data/<task>-train.h5), one drawn per
episode. Evaluation: held-out demo i (data/<task>-test.h5) from env seed EVAL_SEED_BASE + i with
the deterministic policy, as `silo.evaluate` runs SILO; the episode ends when the block is
within the task's `threshold_m` of the final frame (success) or the task ends it (50 steps).
Coverage is the in-order chain of the demo's frames the block passed (`chain_coverage`), over
the demo's frame count, SILO's denominator.

Settings (silo.config.TrainConfig defaults, paper Table 2, where SB3 has them): lr 3e-4,
batch 256, gamma 0.99, tau 0.005, 2 x 128 MLPs, automatic entropy temperature (target -|A|,
SB3's default and SILO's). HER: `goal_selection_strategy="future"`, `n_sampled_goal=4`, i.e. a
relabel probability 4 / (4 + 1) = 0.8 = her_p. `train_freq=(1, "episode")` with
`gradient_steps=50`: 50 updates after each episode, SILO's `updates_per_episode` (one update per
env step for the 50-step episodes). `learning_starts=1000` = warmup_episodes (20) x 50 steps: SB3
acts uniformly at random below `learning_starts` and trains above it, so this one knob gives
SILO's 20 random-action episodes and its 20-episode warm-up (SB3's first update comes after the
21st episode: it trains once `num_timesteps > learning_starts`). Inputs are normalised by
`VecNormalize` (observations and goals, clipped to 5 std, rewards untouched) as SILO's
normalisers do; `--no-normalize` turns it off. Replay: 1M transitions (SILO keeps every episode;
no run here fills 1M). SILO's target-value clip to [-1/(1-gamma), 0] has no SB3 counterpart.

`--time-budget` counts training time only (env steps and updates); the evaluations are timed
apart (`eval_wall_s`), so how often one evaluates does not change how long one trains. Writes
DIR/metrics.csv (one row per evaluation), config.json, final_eval.json (all held-out demos) and
info.json (command, machine, load), and prints the figures.

    python bench/peer_flat_her.py --task pick-and-place --seed 0 --time-budget 1200 \
        --eval-every 5000 --eval-num 20 --out runs/flat-her/pick-and-place-s0
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import sys
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, NoReturn

import numpy as np
import stable_baselines3
import torch
from _flat_goal_env import FlatGoalEnv, chain_coverage
from stable_baselines3 import SAC, HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from silo.arrays import FloatArray
from silo.demos.format import DemoFileError, load_demos
from silo.envs import make_task
from silo.evaluate import EVAL_SEED_BASE
from silo.metrics_csv import append_row
from silo.subgoals import demo_subgoals
from silo.tasks import task_spec

TASKS = ("pick-and-place", "obstacle-push")
WARMUP_EPISODES = 20
UPDATES_PER_EPISODE = 50


def sac_settings(seed: int, episode_steps: int) -> dict[str, Any]:
    """SAC + HER keyword arguments (see the module docstring for where each comes from)."""
    return {
        "learning_rate": 3e-4,
        "buffer_size": 1_000_000,
        "learning_starts": WARMUP_EPISODES * episode_steps,
        "batch_size": 256,
        "tau": 0.005,
        "gamma": 0.99,
        "train_freq": (1, "episode"),
        "gradient_steps": UPDATES_PER_EPISODE,
        "ent_coef": "auto",
        "replay_buffer_kwargs": {"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        "policy_kwargs": {"net_arch": [128, 128]},
        "seed": seed,
    }


def evaluate(
    model: BaseAlgorithm, env: FlatGoalEnv, norm: VecNormalize | None, demos: list[FloatArray], threshold_m: float
) -> dict[str, Any]:
    """Deterministic episodes on `demos` ((T, 3) sub-goals each), demo i from EVAL_SEED_BASE + i."""
    reached, success, final_m = [], [], []
    for i, frames in enumerate(demos):
        obs, _ = env.reset(seed=EVAL_SEED_BASE + i, options={"goal": frames[-1]})
        path = [obs["achieved_goal"]]
        over = False
        while not over and not env.is_success(obs["achieved_goal"], frames[-1]):
            action, _ = model.predict(norm.normalize_obs(obs) if norm else obs, deterministic=True)
            obs, _, terminated, truncated, _ = env.step(action)
            path.append(obs["achieved_goal"])
            over = terminated or truncated
        hit, ok = chain_coverage(np.asarray(path), frames, threshold_m)
        reached.append(len(hit) / len(frames))
        success.append(ok)
        final_m.append(float(np.linalg.norm(path[-1] - frames[-1])))
    return {
        "num_demos": len(demos),
        "success_rate": float(np.mean(success)),
        "coverage": float(np.mean(reached)),
        "final_distance_m": float(np.mean(final_m)),
    }


class EvalAndBudget(BaseCallback):
    """Evaluates every `eval_every` env steps (timed apart) and stops at the training-time budget."""

    def __init__(self, args: argparse.Namespace, eval_env: FlatGoalEnv, demos: list[FloatArray], thr: float) -> None:
        super().__init__()
        self.args, self.eval_env, self.demos, self.thr = args, eval_env, demos, thr
        self.start = time.monotonic()
        self.eval_s = 0.0
        self.episodes = 0
        self.recent: deque[bool] = deque(maxlen=50)
        self._ep_success = False

    def train_wall_s(self) -> float:
        return time.monotonic() - self.start - self.eval_s

    def run_eval(self, num: int) -> dict[str, Any]:
        t0 = time.monotonic()
        norm = self.model.get_vec_normalize_env()
        result = evaluate(self.model, self.eval_env, norm, self.demos[:num], self.thr)
        self.eval_s += time.monotonic() - t0
        train_s = self.train_wall_s()
        row = {
            "env_steps": self.num_timesteps,
            "episodes": self.episodes,
            "updates": self.model._n_updates,
            "wall_s": round(time.monotonic() - self.start, 1),
            "train_wall_s": round(train_s, 1),
            "eval_wall_s": round(self.eval_s, 1),
            "steps_per_s": round(self.num_timesteps / max(train_s, 1e-9), 2),
            **{k: round(v, 5) if isinstance(v, float) else v for k, v in result.items()},
            "train_success": round(float(np.mean(self.recent)) if self.recent else 0.0, 4),
        }
        append_row(self.args.out / "metrics.csv", row)
        print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
        return row

    def _on_step(self) -> bool:
        self._ep_success = self._ep_success or bool(self.locals["infos"][0].get("is_success", False))
        if self.locals["dones"][0]:
            self.episodes += 1
            self.recent.append(self._ep_success)
            self._ep_success = False
        if self.num_timesteps % self.args.eval_every == 0:
            self.run_eval(self.args.eval_num)
        budget = self.args.time_budget
        return budget is None or self.train_wall_s() < budget


def machine_info() -> dict[str, Any]:
    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if ln.startswith("model name")
        ),
        platform.processor(),
    )
    return {
        "nproc": len(os.sched_getaffinity(0)),
        "cpu_model": cpu,
        "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "load_average": list(os.getloadavg()),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "stable_baselines3": stable_baselines3.__version__,
    }


def fail(message: str) -> NoReturn:
    """Exit with status 2 and `message` as one line on stderr (nothing written yet)."""
    print(f"peer_flat_her: {message}", file=sys.stderr)
    raise SystemExit(2)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--task", required=True, help=f"one of {', '.join(TASKS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--time-budget", type=float, default=None, help="training seconds (evaluation excluded)")
    p.add_argument("--steps", type=int, default=None, help="env steps (whichever of the two comes first)")
    p.add_argument("--eval-every", type=int, default=5000, help="env steps between evaluations")
    p.add_argument("--eval-num", type=int, default=20, help="held-out demos per periodic evaluation")
    p.add_argument("--normalize", action=argparse.BooleanOptionalAction, default=True, help="VecNormalize inputs")
    p.add_argument("--train-demos", type=Path, default=None, help="default data/<task>-train.h5")
    p.add_argument("--test-demos", type=Path, default=None, help="default data/<task>-test.h5")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    budget = args.time_budget
    problems = [
        (args.task not in TASKS, f"unknown task {args.task!r} (expected one of {', '.join(TASKS)})"),
        (budget is None and args.steps is None, "give --time-budget or --steps"),
        (budget is not None and not budget > 0, f"--time-budget must be > 0 (got {budget})"),
        (args.steps is not None and args.steps <= 0, f"--steps must be > 0 (got {args.steps})"),
        (args.eval_every <= 0, f"--eval-every must be > 0 (got {args.eval_every})"),
        (args.eval_num <= 0, f"--eval-num must be > 0 (got {args.eval_num})"),
        ((args.out / "metrics.csv").exists(), f"{args.out} already holds a run (metrics.csv); pick another --out"),
    ]
    for bad, message in problems:
        if bad:
            fail(message)
    args.train_demos = args.train_demos or Path(f"data/{args.task}-train.h5")
    args.test_demos = args.test_demos or Path(f"data/{args.task}-test.h5")
    return args


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    try:
        train = [demo_subgoals(args.task, d.frames) for d in load_demos(args.train_demos, args.task)]
        test = [demo_subgoals(args.task, d.frames) for d in load_demos(args.test_demos, args.task)]
    except DemoFileError as exc:
        fail(str(exc))
    torch.set_num_threads(1)
    spec = task_spec(args.task)
    goals = [frames[-1] for frames in train]

    def make(seed: int) -> FlatGoalEnv:
        return FlatGoalEnv(make_task(args.task), goals, spec.threshold_m, seed=seed)

    vec: DummyVecEnv | VecNormalize = DummyVecEnv([lambda: make(args.seed)])
    if args.normalize:
        vec = VecNormalize(vec, norm_obs=True, norm_reward=False, clip_obs=5.0, gamma=0.99)
    eval_env = make(args.seed + 1)
    settings = sac_settings(args.seed, spec.max_episode_steps)
    model = SAC("MultiInputPolicy", vec, replay_buffer_class=HerReplayBuffer, device="cpu", verbose=0, **settings)
    args.out.mkdir(parents=True, exist_ok=True)
    config = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    config.update(
        sac=settings,
        threshold_m=spec.threshold_m,
        episode_steps=spec.max_episode_steps,
        eval_seed_base=EVAL_SEED_BASE,
        num_train_demos=len(train),
        num_test_demos=len(test),
    )
    (args.out / "config.json").write_text(json.dumps(config, indent=2, default=str))
    info = {"command": shlex.join([sys.executable, *sys.argv]), "seed": args.seed, "machine": machine_info()}
    (args.out / "info.json").write_text(json.dumps(info, indent=2))
    callback = EvalAndBudget(args, eval_env, test, spec.threshold_m)
    model.learn(total_timesteps=args.steps or 10**12, callback=callback)
    final = callback.run_eval(len(test))
    (args.out / "final_eval.json").write_text(json.dumps(final, indent=2))
    info["machine_at_end"] = {"load_average": list(os.getloadavg()), "date_utc": machine_info()["date_utc"]}
    (args.out / "info.json").write_text(json.dumps(info, indent=2))
    print(
        f"final ({len(test)} held-out demos): success_rate={final['success_rate']:.3f} "
        f"coverage={final['coverage']:.3f} env_steps={final['env_steps']} train_wall_s={final['train_wall_s']} "
        f"steps_per_s={final['steps_per_s']}"
    )
    vec.close()
    eval_env.close()
    return final


if __name__ == "__main__":
    main()
