"""Release a run's policy: inference weights (low-level actor + meta Q) and config, small.

    python scripts/release.py runs/obstacle-push/learned-s0 results/obstacle-push

The release folder is loadable by `silo eval --checkpoint results/<task>`; `info.json` names
the source run and its final held-out figures.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config, save_release
from silo.config import TrainConfig
from silo.envs import make_task


def distributed_flags(run: Path) -> str:
    """' --distributed --actors N' for a distributed run (its run.json lists the actors), else ''."""
    run_json = run / "run.json"
    if not run_json.is_file():
        return ""
    return f" --distributed --actors {len(json.loads(run_json.read_text())['actors'])}"


def other_flags(cfg: TrainConfig) -> str:
    """The `silo train` flags of every other config field that differs from the default (the demo
    files excepted: `silo train` defaults them to the task's `data/` files)."""
    default = TrainConfig(task=cfg.task)
    skip = {"task", "meta", "seed", "steps", "train_demos", "eval_demos"}
    return "".join(
        f" --{f.name.replace('_', '-')} {getattr(cfg, f.name)}"
        for f in dataclasses.fields(cfg)
        if f.name not in skip and getattr(cfg, f.name) != getattr(default, f.name)
    )


def main() -> None:
    run, dest = Path(sys.argv[1]), Path(sys.argv[2])
    cfg = read_config(run / "checkpoint")
    env = make_task(cfg.task)
    agent = SiloAgent.for_env(cfg, env)
    env.close()
    load_weights(agent, run / "checkpoint")
    final = json.loads((run / "final_eval.json").read_text())
    info = {
        "source_run": str(run),
        "env_steps": json.loads((run / "checkpoint" / "state.json").read_text())["env_steps"],
        "held_out": {k: final[k] for k in ("num_demos", "success_rate", "coverage", "subgoal_reach_rate")},
        "recreate": f"silo train{distributed_flags(run)} --task {cfg.task} --meta {cfg.meta} --seed {cfg.seed} "
        f"--steps {cfg.steps}{other_flags(cfg)} --out {run}",
        "evaluate": f"silo eval --checkpoint {dest} --demos data/{cfg.task}-test.h5 --json",
    }
    resumes = run / "resume.jsonl"
    if resumes.is_file():  # say where the run was resumed: `recreate` runs it through in one go
        info["resumed_at_env_steps"] = [json.loads(x)["env_steps"] for x in resumes.read_text().splitlines() if x]
    save_release(agent, dest, info)
    print(json.dumps(info, indent=2))


if __name__ == "__main__":
    main()
