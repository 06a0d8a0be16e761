"""The run's Prometheus service discovery: `<out>/prometheus_targets.json` in file_sd format."""

from __future__ import annotations

import json
import os
from pathlib import Path

from silo.distributed.control import ControlPlane


def write_targets(out: Path, ctl: ControlPlane, replay: str | None, extra: str | None = None) -> dict[str, str]:
    """Write `<out>/prometheus_targets.json` (and `extra`, if given) in Prometheus file_sd format,
    atomically (Prometheus re-reads the file when it changes); returns role -> address.

    The endpoints are the ones the processes registered (`ControlPlane.endpoints`), plus the
    driver's replay stats exporter at `replay`; they move when processes restart, so the
    supervisor rewrites the file while the run goes on.
    """
    endpoints = ctl.endpoints()
    if replay:
        endpoints["replay"] = replay
    groups = [{"targets": [addr], "labels": {"job": "silo", "role": role}} for role, addr in sorted(endpoints.items())]
    text = json.dumps(groups, indent=2)
    for path in [out / "prometheus_targets.json", *([Path(extra)] if extra else [])]:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return endpoints
