"""The `silo` command line: `silo demos ...`, `silo embeddings ...`, `silo train ...`, `silo eval ...`.

Errors a user can fix (a bad file, a bad config value) print `error: ...` and exit 2, with no
traceback.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
from pathlib import Path
from typing import Any

from silo.config import TrainConfig, field_help, for_resume, given_fields


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    helps = field_help()
    for f in dataclasses.fields(TrainConfig):
        default = getattr(TrainConfig(), f.name)
        flag = "--" + f.name.replace("_", "-")
        parser.add_argument(
            flag, type=type(default), default=None, help=f"{helps.get(f.name, '')} (default: {default})"
        )


def _config_from_args(args: argparse.Namespace) -> TrainConfig:
    values = given_fields(args)
    task = values.get("task", TrainConfig.task)
    values.setdefault("train_demos", f"data/{task}-train.h5")
    values.setdefault("eval_demos", f"data/{task}-test.h5")
    return TrainConfig(**values)


def _train_config(args: argparse.Namespace) -> TrainConfig:
    """The flags' config; with --resume the checkpoint's in --out, with the flags of
    `RESUME_FIELDS` (--steps, --torch-threads, --learner-threads, --learner-processes) on top."""
    if args.resume:
        from silo.checkpoint import read_config

        return for_resume(read_config(Path(args.out) / "checkpoint"), given_fields(args))
    return _config_from_args(args)


def cmd_train(args: argparse.Namespace) -> int:
    if getattr(args, "distributed", False):
        return _cmd_train_distributed(args)
    from silo.train import train

    out = Path(args.out)
    cfg = _train_config(args)
    result = train(cfg, out, resume=args.resume, progress=not args.no_progress)
    print(json.dumps({k: result[k] for k in ("success_rate", "coverage", "subgoal_reach_rate", "num_demos")}))
    return 0


def _cmd_train_distributed(args: argparse.Namespace) -> int:
    """`silo train --distributed ...`: the same run on Redis + Ray actors (`services.train`)."""
    from services.train import config_from_args, options_from_args, run_distributed, sigterm_as_interrupt

    sigterm_as_interrupt()
    result = run_distributed(config_from_args(args), Path(args.out), options_from_args(args), resume=args.resume)
    print(json.dumps({k: result[k] for k in ("success_rate", "coverage", "subgoal_reach_rate", "num_demos")}))
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from silo.evaluate_cli import run_eval

    embedding = (args.embedding, args.embedding_weights or "") if args.embedding else None
    result = run_eval(
        Path(args.checkpoint),
        args.demos,
        args.num,
        keep_paths=args.paths,
        embedding=embedding,
        meta_window=args.meta_window,
    )
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"success_rate {result['success_rate']:.3f}  coverage {result['coverage']:.3f}  "
            f"({result['num_demos']} demonstrations)"
        )
        check = result.get("true_position_check")
        if check is not None:  # sub-goals were checked on a learned embedding
            print(
                f"where the true position agreed: success_rate {check['success_rate']:.3f}  "
                f"coverage {check['coverage']:.3f}  ({check['reached_confirmed']:.0%} of 'reached' confirmed)"
            )
    return 0


def build_parser() -> argparse.ArgumentParser:
    from silo.demos.cli import add_demos_subparser
    from silo.embeddings.cli import add_embeddings_subparser

    parser = argparse.ArgumentParser(prog="silo", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_demos_subparser(sub)
    add_embeddings_subparser(sub)

    train_p = sub.add_parser("train", help="train SILO in one process")
    _add_config_flags(train_p)
    train_p.add_argument("--out", required=True, help="run folder (metrics, TensorBoard, checkpoints)")
    train_p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    train_p.add_argument("--no-progress", action="store_true", help="no progress bar")
    train_p.add_argument(
        "--distributed", action="store_true", help="train with Redis + Ray rollout actors (services.train)"
    )
    train_p.add_argument("--actors", type=int, default=2, help="--distributed: rollout actors (default: 2)")
    train_p.add_argument("--metrics-port", type=int, default=9100, help="--distributed: learner's Prometheus port")
    train_p.add_argument("--grpc-port", type=int, default=50051, help="--distributed: learner's weight service port")
    train_p.add_argument("--redis-url", default=None, help="--distributed: replay Redis (default: a local one)")
    train_p.add_argument("--ray-address", default=None, help="--distributed: Ray cluster (default: a local Ray)")
    train_p.set_defaults(func=cmd_train)

    eval_p = sub.add_parser("eval", help="evaluate a checkpoint on held-out demonstrations")
    eval_p.add_argument("--checkpoint", required=True, help="a run's checkpoint folder or a release folder")
    eval_p.add_argument("--demos", default=None, help="demo file (default: the config's eval_demos)")
    eval_p.add_argument("--num", type=int, default=None, help="evaluate the first N demonstrations")
    eval_p.add_argument("--json", action="store_true", help="print JSON")
    eval_p.add_argument("--paths", action="store_true", help="include per-episode sub-goals and block paths")
    eval_p.add_argument(
        "--embedding", default=None, help="override the run's sub-goal embedding (state, position-predictor)"
    )
    eval_p.add_argument("--embedding-weights", default=None, help="position predictor folder for --embedding")
    eval_p.add_argument(
        "--meta-window", type=int, default=None, help="pick among this many next frames (default: the run's)"
    )
    eval_p.set_defaults(func=cmd_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Frames (the position-predictor embedding, `silo embeddings collect`) are rendered offscreen;
    # headless machines have no display for MuJoCo's default GLFW backend. The commands import
    # mujoco lazily, so this takes effect unless the caller chose a backend (MUJOCO_GL=osmesa ...).
    os.environ.setdefault("MUJOCO_GL", "egl")
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: Any = args.func(args)
    except (ValueError, FileNotFoundError, FileExistsError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"interrupted: {exc}" if str(exc) else "interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
