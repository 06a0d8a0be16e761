"""The run folder of a distributed run: checked, and its config written once for every process.

`<out>/config.json` is the config every process of the run reads (the learner through
`silo.flags.run_folder_config`); its demo paths are absolute, since the learner, the actors and
the evaluator run in other working directories and on other nodes.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from silo.checkpoint import init_weights_file, read_config, read_state
from silo.config import TrainConfig
from silo.flags import resume_fields


def check_resumable(out: Path) -> None:
    """FileNotFoundError unless `out` holds a checkpoint to resume."""
    if not (Path(out) / "checkpoint" / "config.json").is_file():
        raise FileNotFoundError(f"{Path(out).resolve()} holds no checkpoint to resume")


def check_options(cfg: TrainConfig, actors: int) -> None:
    """ValueError for what the distributed runner cannot run."""
    if actors < 1:
        raise ValueError(f"--actors must be >= 1, got {actors}")
    if cfg.embedding_refresh_every > 0:
        raise ValueError(
            "config field 'embedding_refresh_every': refreshing the position predictor is a local-runner "
            "feature (`silo train` without --distributed); the distributed actors' frames do not reach the learner"
        )


def prepare_run_folder(cfg: TrainConfig, out: Path, resume: bool) -> tuple[TrainConfig, int]:
    """Check `out` and write the run's config to `<out>/config.json`; returns (that config, the
    env steps the run starts from).

    `resume`: the checkpoint's config with the `RESUME_FIELDS` of `cfg` (FileNotFoundError when
    there is none); else `out` must hold no run (FileExistsError) and `cfg.init_weights` is
    checked here and made absolute. Either way the demo files must exist (FileNotFoundError).
    """
    ckpt = out / "checkpoint"
    start_env_steps = 0
    if resume:
        check_resumable(out)
        cfg = dataclasses.replace(read_config(ckpt), **resume_fields(cfg))
        start_env_steps = int(read_state(ckpt)["env_steps"])
    elif ckpt.exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or pick another --out")
    elif cfg.init_weights:  # the learner (another process, cwd) reads it: check it here, absolute
        cfg = dataclasses.replace(cfg, init_weights=str(init_weights_file(cfg.init_weights).resolve()))
    out.mkdir(parents=True, exist_ok=True)
    cfg = dataclasses.replace(
        cfg, train_demos=str(Path(cfg.train_demos).resolve()), eval_demos=str(Path(cfg.eval_demos).resolve())
    )
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    for path in (cfg.train_demos, cfg.eval_demos):
        if not Path(path).is_file():
            raise FileNotFoundError(f"demonstration file {path} not found (make it with `silo demos generate`)")
    return cfg, start_env_steps
