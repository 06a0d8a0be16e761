"""robosuite is imported without its start-up notices, and its other warnings still show."""

from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

from silo._robosuite import IMPORT_NOTICES, DropImportNotices

ROOT = Path(__file__).resolve().parents[1]


def _record(message: str) -> logging.LogRecord:
    return logging.LogRecord("robosuite_logs", logging.WARNING, "macros.py", 57, message, None, None)


def test_filter_drops_only_the_import_notices() -> None:
    f = DropImportNotices()
    for notice in IMPORT_NOTICES:
        assert not f.filter(_record(notice + " and the rest of the line"))
    assert f.filter(_record("Could not find the gripper")), "other robosuite warnings must pass"


def test_importing_the_scene_prints_no_robosuite_notices() -> None:
    """A real interpreter: importing the robosuite scene writes none of robosuite's five import
    warnings or its controller INFO line, while a warning logged afterwards is still shown."""
    code = (
        "import logging, silo.envs.scene\n"
        "from silo.envs.tasks import ObstaclePushEnv\n"
        "env = ObstaclePushEnv(); env.reset(seed=0); env.close()\n"
        "logging.getLogger('robosuite_logs').warning('a later warning')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    text = out.stdout + out.stderr
    for notice in IMPORT_NOTICES:
        assert notice not in text
    assert "Loading controller configuration" not in text
    assert "a later warning" in text
