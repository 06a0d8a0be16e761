"""Copy a finished run's summary into results/ and write its info.json.

    python scripts/record_run.py RUN_FOLDER results/runs/<task>/<name> \
        --machine "2-core AMD EPYC VM, no GPU (host A)" --recreate "silo train ..." [--note TEXT]...

Copies config.json, metrics.csv, final_eval.json and the final weights (`checkpoint/
weights.safetensors`, or the run's own `weights.safetensors`: the flat peer's) and writes
info.json: run, machine, date, env steps, wall-clock, how it stopped, notes and the command
that re-creates it. Refuses a run without final_eval.json (not finished) or an existing DEST.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from datetime import date
from pathlib import Path

FILES = ("config.json", "metrics.csv", "final_eval.json")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("dest", type=Path)
    p.add_argument("--machine", required=True)
    p.add_argument("--recreate", required=True)
    p.add_argument("--note", action="append", default=[])
    args = p.parse_args()
    final_path = args.run / "final_eval.json"
    if not final_path.is_file():
        print(f"error: {args.run} has no final_eval.json (not finished)", file=sys.stderr)
        return 2
    if args.dest.exists():
        print(f"error: {args.dest} exists", file=sys.stderr)
        return 2
    args.dest.mkdir(parents=True)
    for name in FILES:
        shutil.copy2(args.run / name, args.dest / name)
    for weights in (args.run / "checkpoint" / "weights.safetensors", args.run / "weights.safetensors"):
        if weights.is_file():
            shutil.copy2(weights, args.dest / "weights.safetensors")
            break
    final = json.loads(final_path.read_text())
    state = args.run / "checkpoint" / "state.json"
    steps = json.loads(state.read_text())["env_steps"] if state.is_file() else final.get("env_steps")
    info = {
        "run": f"{args.dest.parent.name}/{args.dest.name}",
        "machine": args.machine,
        "recorded": date.today().isoformat(),
        "env_steps": int(steps or 0),
        "run_folder": str(args.run),
        "resumed_from": None,
        "stopped": final.get("stopped_by", "steps"),
        "wall_s": final.get("wall_s"),
        "notes": args.note,
        "recreate": args.recreate,
    }
    (args.dest / "info.json").write_text(json.dumps(info, indent=2) + "\n")
    print("recorded", args.dest)
    return 0


if __name__ == "__main__":
    sys.exit(main())
