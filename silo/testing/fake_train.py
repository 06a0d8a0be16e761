"""A stand-in for `silo train` in a child process, for tests of what runs it (`silo experiments`).

    python -m silo.testing.fake_train --task T --meta M --seed S --steps N [--FIELD V]... --out OUT
    python -m silo.testing.fake_train --resume --out OUT --steps N

It writes what a finished local run leaves (config.json, checkpoint/config.json and state.json,
metrics.csv, final_eval.json) in a moment, and appends its argument list to OUT/argv.jsonl. With
`SILO_FAKE_FAIL_SEED=S` a from-scratch run of seed S exits 3 after printing to stderr; with
`SILO_FAKE_WAIT_SEED=S` a from-scratch run of seed S checkpoints half its steps, then waits for
SIGTERM and exits 130 (as `silo train` does after a signal's checkpoint).
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path


def _flags(argv: list[str]) -> dict[str, str]:
    values: dict[str, str] = {}
    i = 0
    while i < len(argv):
        key = argv[i].removeprefix("--").replace("-", "_")
        if key in ("resume", "no_progress"):
            values[key] = "1"
            i += 1
        else:
            values[key] = argv[i + 1]
            i += 2
    return values


def _checkpoint(out: Path, config: dict[str, object], steps: int) -> None:
    ckpt = out / "checkpoint"
    ckpt.mkdir(parents=True, exist_ok=True)
    (ckpt / "config.json").write_text(json.dumps(config))
    (ckpt / "state.json").write_text(json.dumps({"env_steps": steps}))


def main(argv: list[str]) -> int:
    flags = _flags(argv)
    out = Path(flags["out"])
    out.mkdir(parents=True, exist_ok=True)
    with (out / "argv.jsonl").open("a") as fh:
        fh.write(json.dumps(argv) + "\n")
    if "resume" in flags:
        config = json.loads((out / "checkpoint" / "config.json").read_text())
        config["steps"] = int(flags["steps"])
    else:
        config = {k: (int(v) if v.isdigit() else v) for k, v in flags.items() if k not in ("out", "no_progress")}
        if str(config["seed"]) == os.environ.get("SILO_FAKE_FAIL_SEED"):
            print("fake failure", file=sys.stderr)
            return 3
    (out / "config.json").write_text(json.dumps(config))
    steps = int(config["steps"])
    if "resume" not in flags and str(config["seed"]) == os.environ.get("SILO_FAKE_WAIT_SEED"):
        _checkpoint(out, config, steps // 2)
        stop: list[int] = []
        signal.signal(signal.SIGTERM, lambda signum, _frame: stop.append(signum))
        while not stop:
            time.sleep(0.05)
        return 130
    _checkpoint(out, config, steps)
    (out / "metrics.csv").write_text(f"env_steps,wall_s,steps_per_s\n{steps},1.0,{steps:.1f}\n")
    final = {"success_rate": 0.5, "coverage": 0.75, "num_demos": 2, "stopped_by": "steps", "wall_s": 1.0}
    (out / "final_eval.json").write_text(json.dumps(final))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
