"""Env speed: steps/s and reset time of the SILO tasks against robosuite's Lift and raw MuJoCo.

ObstaclePushEnv and PickAndPlaceEnv (`silo.envs.tasks`: a robosuite scene plus the 21-d
observation, action checks and reach clamping; their control steps run by
`silo.envs.lean_step.LeanStep`) against three baselines timed in the same run:

* the same tasks with `scene.lean_step = False`, i.e. stepped by robosuite's own `step` (the
  same MuJoCo state bit for bit, `tests/test_env_lean_step.py`): `speedup_vs_stock`;
* robosuite `Lift` with a Sawyer (has_renderer/has_offscreen_renderer/use_camera_obs False,
  hard_reset False; its default OSC pose controller): `step_ratio_vs_lift`;
* raw MuJoCo on the Obstacle push task's own compiled model: a copy of its MjData after a
  reset, `mujoco.mj_step` called once per physics substep (25 per control step) with the
  controls of that moment held, no controller at all: `step_ratio_vs_raw_mj_step`, the share
  of a step's time that is physics.

All at 20 Hz control. Each round times `--steps` uniformly random actions per env in episodes
of 50 steps (the SILO episode length; the reset before each is timed apart), interleaving the
envs episode by episode so that load from other processes hits them alike. Times are this
process's CPU time (wall-clock time is reported too); the figures are medians over rounds. The
target is ours / Lift >= 0.9 in steps/s. Writes bench/results/env_speed.json.

    python bench/env_speed.py [--steps 500] [--rounds 3]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import robosuite as suite

from silo.envs.tasks import ObstaclePushEnv, PickAndPlaceEnv

EPISODE_STEPS = 50
TARGET_RATIO = 0.9


class Timed:
    """One env behind a common interface: `reset()` and `step(action)`, plus random actions."""

    def __init__(self, name: str, env: Any, reset: Callable[[], Any], step: Callable[[np.ndarray], Any], act_dim: int):
        self.name, self.env, self.reset, self.step, self.act_dim = name, env, reset, step, act_dim


LIFT = "robosuite Lift (Sawyer)"
RAW = "raw mj_step (Obstacle push model)"
STOCK = " (robosuite step)"
"""Suffix of the names of the tasks stepped by robosuite's own `step`."""
OURS = ("ObstaclePushEnv", "PickAndPlaceEnv")


class RawMjStep:
    """The Obstacle push task's compiled model stepped by bare `mujoco.mj_step` (no controller).

    `reset` restores a copy of the task's MjData taken right after a task reset; `step` runs
    `substeps` physics steps with that moment's controls held.
    """

    def __init__(self, task: ObstaclePushEnv, seed: int) -> None:
        task.reset(seed=seed)
        task.step(np.zeros(2, dtype=np.float32))  # controls of a real step: gravity compensation included
        self.model = task.scene.sim.model._model
        self.start = copy.copy(task.scene.sim.data._data)
        self.data = copy.copy(self.start)
        self.substeps = int(task.scene.control_timestep / task.scene.model_timestep)

    def reset(self) -> None:
        self.data = copy.copy(self.start)

    def step(self, action: np.ndarray) -> None:
        for _ in range(self.substeps):
            mujoco.mj_step(self.model, self.data)


def make_envs(seed: int) -> list[Timed]:
    """The envs, built once (construction time is not part of the benchmark)."""
    push, pick = ObstaclePushEnv(), PickAndPlaceEnv()
    push_stock, pick_stock = ObstaclePushEnv(), PickAndPlaceEnv()
    for env in (push_stock, pick_stock):
        env.scene.lean_step = False
    if not (push.scene.lean_step and pick.scene.lean_step):
        raise RuntimeError("the tasks' scenes do not use LeanStep")
    raw = RawMjStep(ObstaclePushEnv(), seed)
    lift = suite.make(
        "Lift",
        robots="Sawyer",
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        hard_reset=False,
        control_freq=20,
    )
    counter = iter(range(seed, 10**9))
    lift_dim = int(lift.action_spec[0].shape[0])
    return [
        Timed(OURS[0], push, lambda: push.reset(seed=next(counter)), push.step, 2),
        Timed(OURS[1], pick, lambda: pick.reset(seed=next(counter)), pick.step, 4),
        Timed(OURS[0] + STOCK, push_stock, lambda: push_stock.reset(seed=next(counter)), push_stock.step, 2),
        Timed(OURS[1] + STOCK, pick_stock, lambda: pick_stock.reset(seed=next(counter)), pick_stock.step, 4),
        Timed(LIFT, lift, lift.reset, lift.step, lift_dim),
        Timed(RAW, raw, raw.reset, raw.step, 0),
    ]


@dataclass
class Tally:
    """Accumulated step and reset time of one env in one round (seconds)."""

    steps: int = 0
    step_wall: float = 0.0
    step_cpu: float = 0.0
    resets: int = 0
    reset_wall: float = 0.0
    reset_cpu: float = 0.0


def run_episode(env: Timed, steps: int, rng: np.random.Generator, tally: Tally) -> None:
    """Reset, then `steps` uniformly random actions in [-1, 1], adding the times to `tally`."""
    actions = rng.uniform(-1.0, 1.0, size=(steps, env.act_dim)).astype(np.float32)
    wall, cpu = time.perf_counter(), time.process_time()
    env.reset()
    tally.reset_wall += time.perf_counter() - wall
    tally.reset_cpu += time.process_time() - cpu
    tally.resets += 1
    wall, cpu = time.perf_counter(), time.process_time()
    for action in actions:
        env.step(action)
    tally.step_wall += time.perf_counter() - wall
    tally.step_cpu += time.process_time() - cpu
    tally.steps += steps


def run_round(envs: list[Timed], steps: int, rng: np.random.Generator) -> list[Tally]:
    """`steps` steps per env, interleaved episode by episode (A, B, C, A, B, C, ...)."""
    tallies = [Tally() for _ in envs]
    done = 0
    while done < steps:
        n = min(EPISODE_STEPS, steps - done)
        for env, tally in zip(envs, tallies, strict=True):
            run_episode(env, n, rng, tally)
        done += n
    return tallies


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500, help="random-action steps per env per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="bench/results/env_speed.json")
    args = parser.parse_args()
    if args.steps < 1 or args.rounds < 1:
        parser.error("--steps and --rounds must be >= 1")

    envs = make_envs(args.seed)
    rng = np.random.default_rng(args.seed)
    run_round(envs, EPISODE_STEPS, rng)  # warm up (first-call allocations, caches)
    load_before = os.getloadavg()
    rounds = [run_round(envs, args.steps, rng) for _ in range(args.rounds)]
    load_after = os.getloadavg()
    # Per env and round: steps/s and mean reset ms, by CPU time of this process (what the env
    # costs, robust to other processes taking the CPUs) and by wall-clock time.
    rates = {env.name: [r[i].steps / r[i].step_cpu for r in rounds] for i, env in enumerate(envs)}
    resets = {env.name: [1e3 * r[i].reset_cpu / r[i].resets for r in rounds] for i, env in enumerate(envs)}
    wall_rates = {env.name: [r[i].steps / r[i].step_wall for r in rounds] for i, env in enumerate(envs)}
    wall_resets = {env.name: [1e3 * r[i].reset_wall / r[i].resets for r in rounds] for i, env in enumerate(envs)}

    lift, raw = LIFT, RAW
    lift_rate = statistics.median(rates[lift])
    raw_rate = statistics.median(rates[raw])
    lift_reset = statistics.median(resets[lift])
    table: dict[str, dict[str, Any]] = {}
    for env in envs:
        rate, reset = statistics.median(rates[env.name]), statistics.median(resets[env.name])
        table[env.name] = {
            "steps_per_s": round(rate, 1),
            "reset_ms": round(reset, 2),
            "steps_per_s_rounds": [round(r, 1) for r in rates[env.name]],
            "reset_ms_rounds": [round(r, 2) for r in resets[env.name]],
            "step_ratio_vs_lift": round(rate / lift_rate, 3),
            "reset_ratio_vs_lift": round(reset / lift_reset, 3),
            "step_ratio_vs_raw_mj_step": round(rate / raw_rate, 3),
            "wall_steps_per_s": round(statistics.median(wall_rates[env.name]), 1),
            "wall_reset_ms": round(statistics.median(wall_resets[env.name]), 2),
            "wall_step_ratio_vs_lift": round(
                statistics.median(wall_rates[env.name]) / statistics.median(wall_rates[lift]), 3
            ),
        }

    for name in OURS:
        stock = name + STOCK
        table[name]["speedup_vs_stock"] = round(table[name]["steps_per_s"] / table[stock]["steps_per_s"], 3)
        table[name]["speedup_vs_stock_rounds"] = [
            round(a / b, 3) for a, b in zip(rates[name], rates[stock], strict=True)
        ]
        table[name]["wall_speedup_vs_stock"] = round(
            table[name]["wall_steps_per_s"] / table[stock]["wall_steps_per_s"], 3
        )

    print("CPU time of this process (wall-clock in brackets), medians over rounds:")
    print(f"{'env':40s} {'steps/s':>15s} {'reset ms':>15s} {'steps/s / Lift':>21s} {'reset / Lift':>13s} {'/ raw':>6s}")
    for name, row in table.items():
        print(
            f"{name:40s} {row['steps_per_s']:7.1f} ({row['wall_steps_per_s']:6.1f})"
            f" {row['reset_ms']:6.2f} ({row['wall_reset_ms']:6.2f})"
            f" {row['step_ratio_vs_lift']:12.3f} ({row['wall_step_ratio_vs_lift']:6.3f})"
            f" {row['reset_ratio_vs_lift']:13.3f} {row['step_ratio_vs_raw_mj_step']:6.3f}"
        )
    for name in OURS:
        print(
            f"{name}: LeanStep / robosuite step {table[name]['speedup_vs_stock']:.3f} (rounds "
            f"{table[name]['speedup_vs_stock_rounds']}); / raw mj_step "
            f"{table[name + STOCK]['step_ratio_vs_raw_mj_step']:.3f} -> {table[name]['step_ratio_vs_raw_mj_step']:.3f}"
        )
    worst = min(table[name]["step_ratio_vs_lift"] for name in OURS)
    verdict = "meets" if worst >= TARGET_RATIO else "misses"
    print(f"worst steps/s ratio ours / Lift: {worst:.3f} ({verdict} the target {TARGET_RATIO})")
    print(f"load average before/after: {load_before[0]:.2f} / {load_after[0]:.2f} on {os.cpu_count()} CPUs")

    result = {
        "envs": table,
        "worst_step_ratio_ours_over_lift": worst,
        "speedup_vs_stock": {name: table[name]["speedup_vs_stock"] for name in OURS},
        "step_ratio_vs_raw_mj_step": {
            name: {
                "stock": table[name + STOCK]["step_ratio_vs_raw_mj_step"],
                "lean": table[name]["step_ratio_vs_raw_mj_step"],
            }
            for name in OURS
        },
        "target_step_ratio": TARGET_RATIO,
        "meets_target": worst >= TARGET_RATIO,
        "timing": "process CPU time (steps_per_s, reset_ms); wall clock in wall_*",
        "steps_per_round": args.steps,
        "rounds": args.rounds,
        "episode_steps": EPISODE_STEPS,
        "control_freq_hz": 20,
        "seed": args.seed,
        "machine": {
            "cpus": os.cpu_count(),
            "load_avg_1min_before_after": [round(load_before[0], 2), round(load_after[0], 2)],
            "python": platform.python_version(),
            "mujoco": mujoco.__version__,
            "robosuite": suite.__version__,
        },
        "timestamp_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    for env in envs:
        if env.name != RAW:
            env.env.close()


if __name__ == "__main__":
    main()
