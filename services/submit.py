"""Submit a distributed training run to a Ray cluster as a Ray job, shipping only the code.

    export RAY_AUTH_TOKEN=...                 # the cluster's token (`ray get-auth-token` on the head)
    silo job submit --address http://HEAD:8265 -- \\
        --ray-address auto --actors 6 --task obstacle-push --steps 200000 \\
        --train-demos /shared/data/obstacle-push-train.h5 --eval-demos /shared/data/obstacle-push-test.h5 \\
        --out /shared/runs/push-j --auto-resume

(`python -m services.submit` is the same command.) Everything after `--` is passed to
`python -m services.train` in the job. The job's working dir is built here, in a temporary
folder, from the `silo` and `services` packages this process imports, generated gRPC code
included (it is git-ignored, so a `--working-dir .` upload would lack it): nothing else of the
checkout (`.venv`, `results/`, `data/`, `runs/`) is uploaded, so the upload stays far below
Ray's 100 MB limit, and the workers on every node import the same code. Demonstrations and the
run folder are not uploaded: give paths every node sees.

Waits for the job and streams its logs (exit 0 when it succeeded, 1 otherwise) unless `--no-wait`.
The token reaches the job API the way it reaches `ray job submit`: `RAY_AUTH_TOKEN`,
`RAY_AUTH_TOKEN_PATH` or `~/.ray/auth_token`.
"""

from __future__ import annotations

import argparse
import asyncio
import shlex
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

PACKAGES = ("silo", "services")
UPLOAD_LIMIT_BYTES = 100 * 1024 * 1024
"""Ray's maximum request body for a working-dir upload."""


def build_working_dir(dest: Path) -> int:
    """Copy the `silo` and `services` packages (with the generated gRPC code) into `dest`.

    Returns the bytes copied. Raises ImportError when the gRPC code is missing and cannot be
    generated, ValueError when the packages would not fit in one upload.
    """
    import importlib

    from services.driver.project import ensure_generated_code

    ensure_generated_code()
    total = 0
    for name in PACKAGES:
        src = Path(importlib.import_module(name).__file__ or "").parent
        shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".stamp"))
    for f in dest.rglob("*"):
        if f.is_file():
            total += f.stat().st_size
    if total > UPLOAD_LIMIT_BYTES:
        raise ValueError(f"the packages hold {total / 1e6:.0f} MB, more than Ray's {UPLOAD_LIMIT_BYTES / 1e6:.0f} MB")
    if not (dest / "silo" / "_proto" / "silo" / "v1" / "weights_pb2.py").is_file():
        raise ImportError(f"generated gRPC code did not reach {dest}")
    return total


def submit(address: str, train_args: list[str], retry_s: float = 60.0) -> str:
    """Submit `python -m services.train TRAIN_ARGS` with the code-only working dir; the job id.

    Retries for up to `retry_s` while the head's job API is still starting (refused or dropped
    connections, "No available agent").
    """
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(address)
    entrypoint = shlex.join(["python", "-m", "services.train", *train_args])
    with tempfile.TemporaryDirectory(prefix="silo-job-") as tmp:
        size = build_working_dir(Path(tmp))
        print(f"uploading silo + services ({size / 1e6:.1f} MB) to {address}", flush=True)
        deadline = time.monotonic() + retry_s
        while True:
            try:
                job_id: str = client.submit_job(entrypoint=entrypoint, runtime_env={"working_dir": tmp})
                return job_id
            except (RuntimeError, OSError) as exc:  # OSError: requests' connection errors
                starting = isinstance(exc, OSError) or "No available agent" in str(exc)
                if not starting or time.monotonic() > deadline:
                    raise
                time.sleep(3)


def wait(address: str, job_id: str) -> str:
    """Stream the job's logs to stdout until it ends; its final status."""
    from ray.job_submission import JobSubmissionClient

    client = JobSubmissionClient(address)

    async def tail() -> None:
        async for lines in client.tail_job_logs(job_id):
            print(lines, end="", flush=True)

    asyncio.run(tail())
    status: Any = client.get_job_status(job_id)
    while not status.is_terminal():  # the log stream can close just before the status is final
        time.sleep(1)
        status = client.get_job_status(job_id)
    return str(status.value)


def build_parser(prog: str = "python -m services.submit") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description=__doc__.split("\n\n")[0],
        usage=f"{prog} --address URL [--no-wait] -- SERVICES_TRAIN_FLAGS...",
    )
    p.add_argument("--address", required=True, help="the cluster's job API, e.g. http://127.0.0.1:8265")
    p.add_argument("--no-wait", action="store_true", help="print the job id and return at once")
    p.add_argument("train_args", nargs=argparse.REMAINDER, help="flags of python -m services.train (after --)")
    return p


def main(argv: list[str] | None = None, prog: str = "python -m services.submit") -> int:
    """`silo job submit` / `python -m services.submit`; the exit code (2: no --out)."""
    args = build_parser(prog).parse_args(argv)
    train_args = list(args.train_args)
    if train_args[:1] == ["--"]:
        train_args = train_args[1:]
    if "--out" not in train_args:
        print("error: give the run folder: -- ... --out /path/every/node/sees", file=sys.stderr)
        return 2
    try:
        job_id = submit(args.address, train_args)
    except Exception as exc:  # refused token, unreachable head, missing gRPC code: one line, no trace
        print(f"error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    print(f"Job '{job_id}' submitted", flush=True)
    if args.no_wait:
        print(f"follow it with: ray job logs --address {args.address} -f {job_id}")
        return 0
    status = wait(args.address, job_id)
    print(f"Job '{job_id}' {status.lower()}", flush=True)
    return 0 if status == "SUCCEEDED" else 1


if __name__ == "__main__":
    sys.exit(main())
