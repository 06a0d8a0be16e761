"""The `silo` console script: the library's command line (`silo.cli`) with `silo train --distributed`.

`silo train --distributed ...` trains on Redis + Ray rollout actors (`services.driver`) with the
cluster flags (`--actors`, `--metrics-port`, `--grpc-port`, `--redis-url`, `--ray-address`);
`python -m services.train` takes those and the other deployment flags. `silo job submit
--address URL -- FLAGS` submits such a run to a Ray cluster as a job (`services.submit`). Every
other command is `silo.cli`'s.
"""

from __future__ import annotations

import argparse
import sys

from services.driver.options import add_cluster_flags
from silo import cli as library_cli


def _add_distributed(train_p: argparse.ArgumentParser) -> None:
    train_p.add_argument(
        "--distributed", action="store_true", help="train with Redis + Ray rollout actors (services.train)"
    )
    add_cluster_flags(train_p)
    train_p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    """`silo train`: the local runner, or with `--distributed` the distributed one."""
    if not args.distributed:
        return library_cli.cmd_train(args)
    from services.train import sigterm_as_interrupt, train_distributed

    sigterm_as_interrupt()
    train_distributed(args)
    return 0


def build_parser() -> argparse.ArgumentParser:
    return library_cli.build_parser(train_extras=_add_distributed)


def main(argv: list[str] | None = None) -> int:
    """The `silo` command; returns its exit code (see `silo.cli.main`)."""
    args = sys.argv[1:] if argv is None else argv
    if args[:2] == ["job", "submit"]:  # its flags end in `-- FLAGS...`: a command line of its own
        from services.submit import main as submit_main

        return submit_main(args[2:], prog="silo job submit")
    return library_cli.main(argv, build_parser())


if __name__ == "__main__":
    sys.exit(main())
