"""`python -m services.learner --out RUN [connection flags] [config flags]`: the learner process."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
from pathlib import Path
from typing import Any

from services.learner.learner import Learner, LearnerInterrupted
from services.learner.options import add_learner_flags, options_from_args
from silo.config import TrainConfig, given_fields
from silo.flags import add_config_flags, config_from_args, print_result, run_folder_config

log = logging.getLogger("services.learner")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m services.learner",
        description="The distributed learner: Redis mirror -> rate-limited gradient steps -> gRPC weights.",
    )
    add_config_flags(p)
    p.add_argument("--out", required=True, help="run folder; resumed when it holds a checkpoint")
    add_learner_flags(p)
    p.add_argument("--log-level", default="INFO")
    return p


def config_for(args: argparse.Namespace, out: Path) -> TrainConfig:
    """The run's config (`silo.flags.run_folder_config` with the config flags given), else,
    in a folder with no config, the flags' (`silo.flags.config_from_args`)."""
    cfg = run_folder_config(out, given_fields(args))
    return cfg if cfg is not None else config_from_args(args)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    out = Path(args.out)
    try:
        cfg = config_for(args, out)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    learner = Learner(cfg, out, options_from_args(args))
    got: dict[str, int] = {}

    def on_signal(signum: int, _frame: Any) -> None:
        got["signal"] = signum
        learner.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        final = learner.run()
    except LearnerInterrupted as exc:
        log.info("%s", exc)
        return 128 + got.get("signal", signal.SIGTERM)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_result(final)
    return 0
