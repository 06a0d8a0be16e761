"""`make demo`: the main job on the embedded local default, end to end, in a few minutes.

1. generate the Baxter demonstrations of both tasks (train and held-out splits) unless present;
2. show what they hold (`silo demos inspect`);
3. evaluate the released policies in `results/<task>/` on held-out demonstrations and print
   their success rate and coverage.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TASKS = ("obstacle-push", "pick-and-place")
EVAL_NUM = int(os.environ.get("SILO_DEMO_EVAL_NUM", "10"))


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


if __name__ == "__main__":
    main()
