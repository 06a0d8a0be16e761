"""Local training speed: `silo train` env steps/s with the meta steps in a second process or not.

Runs `silo.train.train` on the real Obstacle push task (robosuite, the Table 2 schedule: 50
gradient steps of each learner after each rollout) for `--steps` env steps, with
`learner_processes = 1` and `= 2` in turn over `--rounds` rounds, each run from the same seed into a
fresh folder. The rollouts run on one core either way; the updates run on one or two. Figures:
env steps/s of each (wall clock of the whole `train` call; its final evaluation is on one demo,
under a second), their median over rounds, the median of the per-round ratios two / one, and
whether the two runs of a round ended with the same weights (they must: the two-process update
computes the same numbers). Writes bench/results/train_speed.json.

    python bench/train_speed.py [--steps 3000] [--rounds 2] [--demos data/obstacle-push-train.h5]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from safetensors.torch import load_file

from silo.config import TrainConfig
from silo.demos.format import load_demos
from silo.subgoals import demo_subgoals
from silo.train import train


def timed_run(cfg: TrainConfig, out: Path, demos: list, eval_demo: list) -> float:
    """Env steps/s of one `train` call, wall clock, its final evaluation (one demo, <= 50 greedy
    env steps, under a second) included."""
    start = time.perf_counter()
    train(cfg, out, progress=False, train_demos=demos, eval_demos=eval_demo)
    return cfg.steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--demos", default="data/obstacle-push-train.h5")
    parser.add_argument("--out", default="bench/results/train_speed.json")
    args = parser.parse_args()
    demos = [demo_subgoals("obstacle-push", d.frames) for d in load_demos(args.demos)]
    base = TrainConfig(
        task="obstacle-push", meta="learned", seed=0, steps=args.steps, eval_every=10**9, checkpoint_every=10**9
    )
    rates: dict[int, list[float]] = {1: [], 2: []}
    same: list[bool] = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            weights = {}
            for processes in (1, 2) if r % 2 == 0 else (2, 1):  # alternate the order
                cfg = TrainConfig.from_dict({**base.to_dict(), "learner_processes": processes})
                out = Path(tmp) / f"r{r}-p{processes}"
                rates[processes].append(timed_run(cfg, out, demos, demos[:1]))
                weights[processes] = load_file(str(out / "checkpoint" / "weights.safetensors"))
                print(f"round {r} learner_processes={processes}: {rates[processes][-1]:.1f} env steps/s", flush=True)
            same.append(all(torch.equal(weights[1][k], weights[2][k]) for k in weights[1]))
    med = statistics.median
    result = {
        "env_steps_per_s_learner_processes_1": round(med(rates[1]), 1),
        "env_steps_per_s_learner_processes_2": round(med(rates[2]), 1),
        "ratio_two_over_one": round(med(b / a for a, b in zip(rates[1], rates[2], strict=True)), 3),
        "per_round": [[round(a, 1), round(b, 1)] for a, b in zip(rates[1], rates[2], strict=True)],
        "same_weights_each_round": same,
        "steps": args.steps,
        "rounds": args.rounds,
        "task": "obstacle-push",
    }
    for k, v in result.items():
        print(f"{k:40s} {v}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
