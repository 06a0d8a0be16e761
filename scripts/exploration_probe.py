"""How often uniformly random actions move the object: the measurement behind PickAndPlace-v3
and FurnitureAssembly-v2 (docs/results.md, "Task versions").

HER can only relabel with places the object has been, so a task whose random-action episodes
never move the object gives the low-level policy nothing to learn from. For each task version
this runs `--episodes` episodes of uniform random actions (numpy seed 0, env seeds 0..N-1) and
prints, and writes to `--out` (JSON), the fraction of episodes whose object moved or lifted more
than 2 and 4 cm from where it started.

    python scripts/exploration_probe.py [--episodes 40] [--out results/exploration_probe.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np


def probe(env: Any, episodes: int, lift: bool) -> dict[str, float]:
    """Fractions of random-action episodes whose object moved (or rose, if `lift`) > 2 / 4 cm."""
    rng = np.random.default_rng(0)
    dims = env.action_space.shape[0]
    peaks, held = [], []
    for ep in range(episodes):
        _, info = env.reset(seed=ep)
        start = np.asarray(info["achieved_goal"], dtype=float)
        peak, n_held = 0.0, 0
        while True:
            _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, dims).astype(np.float32))
            now = np.asarray(info["achieved_goal"], dtype=float)
            peak = max(peak, float(now[2] - start[2]) if lift else float(np.linalg.norm(now - start)))
            n_held += int(bool(info.get("grasped", False)))
            if terminated or truncated:
                break
        peaks.append(peak)
        held.append(n_held)
    p = np.array(peaks)
    out = {"over_2cm": float(np.mean(p > 0.02)), "over_4cm": float(np.mean(p > 0.04)), "max_m": float(p.max())}
    if any(held):
        out["mean_held_steps"] = float(np.mean(held))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--out", default="results/exploration_probe.json")
    args = parser.parse_args()
    import gymnasium as gym

    import silo.envs  # noqa: F401  (registers the tasks)

    cases = {
        "PickAndPlace-v2 (gripper 6 cm above): block lifted": ("silo/PickAndPlace-v2", True),
        "PickAndPlace-v3 (fingers around the block): block lifted": ("silo/PickAndPlace-v3", True),
        "FurnitureAssembly-v1 (cursor at 0,0,0.1): part moved": ("silo/FurnitureAssembly-v1", False),
        "FurnitureAssembly-v2 (cursor at the part): part moved": ("silo/FurnitureAssembly-v2", False),
    }
    results: dict[str, Any] = {"episodes": args.episodes}
    for name, (env_id, lift) in cases.items():
        env = gym.make(env_id).unwrapped
        results[name] = probe(env, args.episodes, lift)
        env.close()
        print(f"{name:64s} {results[name]}", flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
