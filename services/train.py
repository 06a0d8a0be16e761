"""The distributed SILO driver: Redis + learner process + Ray rollout actors + evaluator.

    python -m services.train --task obstacle-push --steps 200000 --actors 4 --out runs/push-d
    python -m services.train --out runs/push-d --resume                  # after a crash / Ctrl-C
    silo train --distributed --actors 4 --out runs/push-d ...             # the same
    silo job submit --address http://HEAD:8265 -- --ray-address auto --out /shared/runs/x ...

Takes every `silo train` config flag. What it runs:

1. Redis: with no `--redis-url`, a private `redis-server` in `<out>/redis` (AOF, `appendfsync
   always`, a random password unless $SILO_REDIS_PASSWORD is set; `driver.local_redis`); a
   stale one left by a killed driver is stopped first (pid file). With `--redis-url` that
   server (password from $SILO_REDIS_PASSWORD).
2. Ray: with no `--ray-address`, a local Ray (`ray.init(num_cpus=..., include_dashboard=False)`);
   with one (`auto`, `ray://...`, `127.0.0.1:6379`) that cluster, e.g. from `ray job submit`.
3. The learner: `python -m services.learner` as a child process (log: `<out>/learner.log`;
   its config: `<out>/config.json`),
   restarted up to `--learner-restarts` times when it dies (it resumes from its checkpoint and
   rebuilds its replay from Redis). It dies with the driver (PR_SET_PDEATHSIG).
4. `--actors` `RolloutWorker` Ray actors and one `Evaluator` (unless `--no-evaluator`), all
   restarted by Ray after a crash.
5. The replay stats Prometheus exporter (in this process).

It ends when the learner has trained `cfg.steps` env steps and written `final_eval.json`, or
on Ctrl-C / SIGINT / SIGTERM (also when started with SIGINT ignored, as `cmd &` in a script);
either way it stops the actors, the learner (which checkpoints), Ray (if it started it) and
Redis (if it started it: SIGTERM, so the AOF is flushed), in that order. The local redis-server
runs in a session of its own, so a terminal's Ctrl-C (sent to the whole process group) does not
stop it before the others; once the shutdown starts, no Redis command is retried (each step has
a bounded wait: actors 10 + 15 s, learner 60 s, Redis 30 s, then SIGKILL).

Ports (`--metrics-port` P, default 9100; P = 0 gives free ports everywhere): learner P, replay
stats P + 1, evaluator P + 2, actor i P + 10 + i; gRPC weights `--grpc-port` (default 50051,
0 = free). `<out>/run.json` lists what was used; `<out>/prometheus_targets.json` is a Prometheus
`file_sd_configs` file of the endpoints.

The steps are the modules of `services.driver`; this module is the command line.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from services.driver.options import DistributedOptions, add_cluster_flags, add_deployment_flags, options_from_args
from services.driver.run import run_distributed
from services.driver.run_folder import check_resumable
from services.driver.signals import sigterm_as_interrupt
from silo.flags import add_config_flags, print_result, train_config

__all__ = ["DistributedOptions", "build_parser", "main", "run_distributed", "sigterm_as_interrupt", "train_distributed"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m services.train", description=__doc__.split("\n\n")[0])
    add_config_flags(p)
    p.add_argument("--out", required=True, help="run folder (metrics, TensorBoard, checkpoints, redis/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument(
        "--auto-resume", action="store_true", help="continue the run in --out if it holds one, else start it"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_cluster_flags(p)
    add_deployment_flags(p)
    return p


def train_distributed(args: argparse.Namespace) -> None:
    """Run the distributed training the parsed flags describe and print its result
    (`python -m services.train`, `silo train --distributed`)."""
    if args.resume:
        check_resumable(Path(args.out))
    result = run_distributed(train_config(args), Path(args.out), options_from_args(args), resume=args.resume)
    print_result(result)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    sigterm_as_interrupt()
    if args.auto_resume and (Path(args.out) / "checkpoint" / "config.json").is_file():
        args.resume = True
    try:
        train_distributed(args)
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
