"""`make demo`: the main job on the embedded local default, end to end, in a few minutes.

For each task below, in turn (so the first result shows within a minute or two):

1. the held-out demonstrations it is evaluated on: `data/<task>-test.h5` when `make data` made
   it, else only the first `SILO_DEMO_EVAL_NUM` of that split (the same demonstrations: the
   generator seeds each one from the split's seed and its index) in `data/demo/`;
2. what they hold (`silo demos inspect`);
3. the released policy in `results/<task>/` evaluated on them: success rate and coverage.

Then the distributed pipeline on the embedded default (a local redis-server and a local Ray
started for you): Obstacle push, 2 Ray actors, `SILO_DEMO_STEPS` env steps of training on the
20 train demonstrations (`data/obstacle-push-train.h5`, made if missing), a held-out
evaluation, a clean shutdown; it prints where the metrics endpoints and TensorBoard logs are.
The full splits of every task are `make data`'s.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

TASKS = ("obstacle-push", "pick-and-place", "obstacle-push-real")  # furniture: its demos take minutes
EVAL_NUM = int(os.environ.get("SILO_DEMO_EVAL_NUM", "10"))
DISTRIBUTED_STEPS = int(os.environ.get("SILO_DEMO_STEPS", "3000"))
DATA = Path("data")


def silo(*args: str) -> None:
    """Run `silo ARGS` in a child process, echoing the command; exit with its code if it fails."""
    print("$ silo " + " ".join(args), flush=True)
    rc = subprocess.call([sys.executable, "-m", "silo", *args])
    if rc != 0:
        sys.exit(rc)


def demo_file(task: str, split: str, num: int | None) -> Path:
    """The demonstration file of `task`'s `split` to use: `make data`'s full one when present,
    else generated: the full split when `num` is None, else its first `num` under `data/demo/`."""
    full = DATA / f"{task}-{split}.h5"
    if full.is_file():
        return full
    path = full if num is None else DATA / "demo" / f"{task}-{split}-first{num}.h5"
    if not path.is_file():
        count = [] if num is None else ["--num", str(num)]
        silo("demos", "generate", "--task", task, "--split", split, *count, "--quiet", "--out", str(path))
    return path


def show_release(task: str) -> None:
    """Make and inspect `task`'s held-out demonstrations, then evaluate its released policy."""
    release = Path("results") / task
    demos = demo_file(task, "test", EVAL_NUM)
    silo("demos", "inspect", str(demos))
    if (release / "config.json").is_file():
        silo("eval", "--checkpoint", str(release), "--demos", str(demos), "--num", str(EVAL_NUM))
    else:
        print(f"(no released policy in {release}; train one with: silo train --task {task} --out runs/{task})")


def distributed_run() -> None:
    """A short distributed training of Obstacle push on the embedded default, then its summary."""
    train = demo_file("obstacle-push", "train", None)
    held_out = demo_file("obstacle-push", "test", EVAL_NUM)
    out = Path("runs") / f"demo-distributed-{time.strftime('%Y%m%d-%H%M%S')}"
    cmd = [
        sys.executable,
        "-m",
        "services.train",
        "--task",
        "obstacle-push",
        "--actors",
        "2",
        "--steps",
        str(DISTRIBUTED_STEPS),
        "--train-demos",
        str(train),
        "--eval-demos",
        str(held_out),
        "--eval-num",
        str(EVAL_NUM),
        "--eval-every",
        str(DISTRIBUTED_STEPS),
        "--out",
        str(out),
    ]
    print("$ " + " ".join(cmd[1:]), flush=True)
    rc = subprocess.call(cmd)
    if rc != 0:
        sys.exit(rc)
    final = json.loads((out / "final_eval.json").read_text())
    print(
        f"distributed run: {DISTRIBUTED_STEPS} env steps, held-out success {final['success_rate']:.2f}, "
        f"coverage {final['coverage']:.3f} on {final['num_demos']} demonstrations (a short run: it is a demo)"
    )
    run = json.loads((out / "run.json").read_text())
    for name, address in run.get("endpoints", {}).items():
        print(f"Prometheus endpoint ({name}, scraped while it ran): http://{address}/metrics")
    print(f"TensorBoard: tensorboard --logdir {out / 'tb'}; metrics CSV: {out / 'metrics.csv'}; shut down cleanly")


def main() -> None:
    for task in TASKS:
        show_release(task)
    distributed_run()


if __name__ == "__main__":
    main()
