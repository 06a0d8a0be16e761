"""The checkout every process of a run starts from: its root and its generated gRPC code."""

from __future__ import annotations

import importlib
import logging
import subprocess
import sys
from pathlib import Path

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
"""The project root (what Ray workers and the learner process need on their path in a local Ray)."""


def ensure_generated_code() -> None:
    """Generate the gRPC modules (`scripts/gen_proto.py`) when this checkout lacks them.

    `silo/_proto/silo/` is git-ignored, so `ray job submit --working-dir .` does not upload it;
    the job's driver generates it into the unpacked working dir, which the Ray workers of the same
    node share (other nodes: see docs/distributed.md). Needs grpcio-tools; raises ImportError
    with the generator's output if it cannot.
    """
    try:
        import silo._proto.silo.v1.weights_pb2  # noqa: F401

        return
    except ImportError:
        pass
    script = ROOT / "scripts" / "gen_proto.py"
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=str(ROOT))
    if done.returncode != 0:
        raise ImportError(f"generated gRPC code is missing and {script} failed:\n{done.stdout}{done.stderr}")
    importlib.invalidate_caches()
    log.info("generated the gRPC code into %s", ROOT / "silo" / "_proto")
