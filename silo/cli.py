"""The library's command line: `silo demos|embeddings|train|eval|experiments ...`.

`python -m silo` runs it; the `silo` console script (`services.cli`) is this parser with
`silo train --distributed` added, which needs the services.

Errors a user can fix (a bad file, a bad config value) print `error: ...` and exit 2, with no
traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from silo.flags import add_config_flags, print_result, train_config


def cmd_train(args: argparse.Namespace) -> int:
    """`silo train ...`: the local, single-process runner (`silo.train`)."""
    if getattr(args, "distributed", False):
        raise ValueError("--distributed needs the services: run it with the `silo` command (services.cli)")
    from silo.train import train

    result = train(train_config(args), Path(args.out), resume=args.resume, progress=not args.no_progress)
    print_result(result)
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


def build_parser(
    train_extras: Callable[[argparse.ArgumentParser], None] | None = None,
) -> argparse.ArgumentParser:
    """The parser of every subcommand; `train_extras(train_parser)` adds flags (and may set
    `func`) to `silo train`: the `silo` console script adds `--distributed` (`services.cli`)."""
    from silo.demos.cli import add_demos_subparser
    from silo.embeddings.cli import add_embeddings_subparser
    from silo.experiments.cli import add_experiments_subparser

    parser = argparse.ArgumentParser(prog="silo", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_demos_subparser(sub)
    add_embeddings_subparser(sub)

    train_p = sub.add_parser("train", help="train SILO in one process")
    add_config_flags(train_p)
    train_p.add_argument("--out", required=True, help="run folder (metrics, TensorBoard, checkpoints)")
    train_p.add_argument("--resume", action="store_true", help="continue the run in --out exactly")
    train_p.add_argument("--no-progress", action="store_true", help="no progress bar")
    train_p.set_defaults(func=cmd_train)
    if train_extras is not None:
        train_extras(train_p)
    else:  # `python -m silo`: say where distributed training is instead of "unrecognized arguments"
        train_p.add_argument("--distributed", action="store_true", help=argparse.SUPPRESS)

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
    add_experiments_subparser(sub)
    return parser


def main(argv: list[str] | None = None, parser: argparse.ArgumentParser | None = None) -> int:
    """Run the command `argv` (default: sys.argv) parsed by `parser` (default: `build_parser()`);
    returns the exit code (2 with a one-line `error:` for what the user can fix, 130 on Ctrl-C)."""
    # Frames (the position-predictor embedding, `silo embeddings collect`) are rendered offscreen;
    # headless machines have no display for MuJoCo's default GLFW backend. The commands import
    # mujoco lazily, so this takes effect unless the caller chose a backend (MUJOCO_GL=osmesa ...).
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = (parser or build_parser()).parse_args(argv)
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
