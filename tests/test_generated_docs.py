"""The generated docs are what their sources give: `make docs` has been run after every change to
results/**/info.json, bench/results/*.json or the recorded runs."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "script", ["scripts/runs_table.py", "scripts/perf_table.py", "scripts/make_results.py", "scripts/time_to_policy.py"]
)
def test_generated_doc_is_up_to_date(script: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    out = subprocess.run(
        [sys.executable, script, "--check"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr


def test_every_recorded_run_has_its_history_fields() -> None:
    """Each recorded run folder says where it ran, when, and how to re-create it."""
    import json

    folders = [p.parent for p in ROOT.glob("results/runs*/*/*/config.json")]
    assert len(folders) > 50
    for folder in folders:
        info = json.loads((folder / "info.json").read_text())
        assert info["machine"] and info["recorded"] and info["recreate"].startswith("silo train "), folder
        for key in ("resumed_from", "warm_started_from"):
            if info.get(key):
                assert (folder.parent / info[key] / "config.json").is_file(), (folder, key)
