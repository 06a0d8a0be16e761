"""`make demo`: the main job on the embedded local default, end to end, in a few minutes.

1. generate the demonstrations of the tasks below (train and held-out splits) unless present;
2. show what they hold (`silo demos inspect`);
3. evaluate the released policies in `results/<task>/` on held-out demonstrations and print
   their success rate and coverage;
4. run the distributed pipeline on the embedded default (a local redis-server and a local Ray
   started for you): Obstacle push, 2 Ray actors, a short training, a held-out evaluation,
   then a clean shutdown; it prints where the metrics endpoints and TensorBoard logs are.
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


def silo(*args: str) -> None:
    cmd = [sys.executable, "-m", "silo", *args]
    print("$ silo " + " ".join(args), flush=True)
    rc = subprocess.call(cmd)
    if rc != 0:
        sys.exit(rc)


def main() -> None:
    data = Path("data")
    for task in TASKS:
        for split in ("train", "test"):
            path = data / f"{task}-{split}.h5"
            if not path.is_file():
                silo("demos", "generate", "--task", task, "--split", split, "--out", str(path))
            silo("demos", "inspect", str(path))
    for task in TASKS:
        release = Path("results") / task
        if (release / "config.json").is_file():
            silo("eval", "--checkpoint", str(release), "--demos", str(data / f"{task}-test.h5"), "--num", str(EVAL_NUM))
        else:
            print(f"(no released policy in {release}; train one with: silo train --task {task} --out runs/{task})")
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


if __name__ == "__main__":
    main()
