"""Release a run's policy: inference weights (low-level actor + meta Q) and config, small.

    python scripts/release.py runs/obstacle-push/learned-s0 results/obstacle-push

The release folder is loadable by `silo eval --checkpoint results/<task>`; `info.json`
(`silo.release.release_info`) names the source run, its final held-out figures, the commands
that re-create and evaluate it and, for a warm start, the run its weights came from. Run it from
the repository root: paths under it are written relative to it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from silo.agent import SiloAgent
from silo.checkpoint import load_weights, read_config, save_release
from silo.envs import make_task
from silo.release import release_info


def main() -> None:
    run, dest = Path(sys.argv[1]), Path(sys.argv[2])
    info = release_info(run, dest, Path.cwd())  # before building anything: a bad run fails fast
    cfg = read_config(run / "checkpoint")
    env = make_task(cfg.task)
    agent = SiloAgent.for_env(cfg, env)
    env.close()
    load_weights(agent, run / "checkpoint")
    save_release(agent, dest, info)
    print(json.dumps(info, indent=2))


if __name__ == "__main__":
    main()
