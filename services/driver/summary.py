"""The end of a run: its "distributed" summary and `<out>/run.json`."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from silo.distributed.replay_redis import redact_url


def run_summary(
    infos: Sequence[Mapping[str, Any]],
    progress: Mapping[str, Any],
    restarts: int,
    resubmits: int,
    wall_s: float,
    start_env_steps: int,
) -> dict[str, Any]:
    """The summary of one driver's run: the actors' final counters (`infos`), the learner's
    progress counters, restarts and resubmits, and this driver's env steps per wall second (a
    resumed run's earlier steps took another driver's wall time)."""
    env_steps = float(progress.get("env_steps", 0))
    return {
        "actors": list(infos),
        "learner_restarts": restarts,
        "run_resubmits": resubmits,
        "wall_s": round(wall_s, 2),
        "learner_env_steps": int(progress.get("env_steps", 0)),
        "learner_episodes": int(progress.get("episodes", 0)),
        "learner_updates": int(progress.get("updates", 0)),
        "actor_env_steps": int(sum(i.get("env_steps", 0) for i in infos)),
        "start_env_steps": start_env_steps,
        "env_steps_per_s": round((env_steps - start_env_steps) / max(wall_s, 1e-9), 2),
    }


def write_run_json(
    out: Path,
    target: str,
    redis_url: str,
    ray_address: str | None,
    ports: Mapping[str, int],
    endpoints: Mapping[str, str],
    summary: Mapping[str, Any],
) -> None:
    """`<out>/run.json`: the addresses and ports the run used (Redis without its password) and its summary."""
    doc = {
        "grpc": target,
        "redis": redact_url(redis_url),
        "ray_address": ray_address or "local",
        "ports": dict(ports),
        "endpoints": dict(endpoints),
        **summary,
    }
    (out / "run.json").write_text(json.dumps(doc, indent=2))
