"""Furniture-assembly env speed: env steps per CPU second of this process (target > 300).

Times `--steps` uniformly random actions on `FurnitureAssemblyEnv` (plain MuJoCo), resetting every
150 steps (the episode length; resets are inside the timed loop), and reports steps per second of
this process's CPU time (robust to other processes on the machine) and of wall-clock time.
Writes bench/results/furniture_speed.json; exits 1 when the CPU rate misses the target.

    python bench/furniture_speed.py [--steps 1500] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

from silo.envs.furniture import FurnitureAssemblyEnv

TARGET_STEPS_PER_CPU_S = 300.0


def measure(steps: int, seed: int) -> dict[str, float]:
    """Steps per CPU second and per wall second of `steps` random actions (one env, resets included)."""
    env = FurnitureAssemblyEnv()
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 7)).astype(np.float32)
    env.reset(seed=seed)
    cpu, wall = time.process_time(), time.perf_counter()
    for i, a in enumerate(actions):
        if i % env.max_episode_steps == 0:
            env.reset(seed=seed + i)
        env.step(a)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    env.close()
    return {"steps_per_cpu_s": steps / cpu, "steps_per_wall_s": steps / wall}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="bench/results/furniture_speed.json")
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error("--steps must be >= 1")
    rates = measure(args.steps, args.seed)
    meets = rates["steps_per_cpu_s"] > TARGET_STEPS_PER_CPU_S
    print(
        f"furniture-assembly: {rates['steps_per_cpu_s']:.0f} env steps per CPU second "
        f"({rates['steps_per_wall_s']:.0f}/s wall); target > {TARGET_STEPS_PER_CPU_S:.0f}: "
        f"{'met' if meets else 'missed'}"
    )
    result = {
        "steps_per_cpu_s": round(rates["steps_per_cpu_s"], 1),
        "steps_per_wall_s": round(rates["steps_per_wall_s"], 1),
        "target_steps_per_cpu_s": TARGET_STEPS_PER_CPU_S,
        "meets_target": meets,
        "steps": args.steps,
        "seed": args.seed,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "mujoco": mujoco.__version__},
        "timestamp_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0 if meets else 1


if __name__ == "__main__":
    sys.exit(main())
