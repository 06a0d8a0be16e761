"""Pick-and-place with reduced reach (`silo/PickAndPlaceShortReach-v1`, the meta-window ablation).

It trains on Pick-and-place's demonstrations: recorded for real here (robosuite Baxter, ~5 s
each), they hold 5-9 consecutive frames outside the short reach and none outside the default
one beyond 4. About 30 s on 2 cores.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from silo.config import TrainConfig
from silo.demos.format import DemoFileError, load_demos, save_demos
from silo.demos.pick_script import longest_out_of_reach_run
from silo.demos.splits import generate_split
from silo.envs import geometry as geo
from silo.envs import make_task
from silo.flags import config_from_args
from silo.tasks import task_spec

TASK = "pick-and-place-short-reach"


@pytest.fixture(scope="module")
def pick_demo_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    demos = generate_split("pick-and-place", "train", num=3, seed=0)
    return save_demos(tmp_path_factory.mktemp("demos") / "pick-and-place-train.h5", demos, "pick-and-place", "train", 0)


def test_its_demonstrations_need_5_to_9_frames_skipped(pick_demo_file: Path) -> None:
    demos = load_demos(pick_demo_file, TASK)
    for demo in demos:
        assert 5 <= longest_out_of_reach_run(demo.frames, geo.PICK_REACH_Y_SHORT) <= 9
        assert 1 <= longest_out_of_reach_run(demo.frames) <= 4  # the default reach skips 1-4
        assert abs(demo.frames[-1, 1]) < geo.PICK_REACH_Y_SHORT  # every final frame is reachable


def test_env_holds_the_gripper_inside_the_short_reach() -> None:
    env = make_task(TASK)
    try:
        low, high = env.reach_box()
        assert high[1] == pytest.approx(geo.PICK_REACH_Y_SHORT) and low[1] == pytest.approx(-geo.PICK_REACH_Y_SHORT)
        env.reset(seed=0)
        for _ in range(15):
            _, _, _, _, info = env.step(np.array([0.0, 1.0, 0.0, -1.0]))
        assert info["eef_pos"][1] <= geo.PICK_REACH_Y_SHORT + 0.005
    finally:
        env.close()


def test_run_defaults_to_pick_and_place_demo_files() -> None:
    spec = task_spec(TASK)
    assert spec.demo_task == "pick-and-place" and task_spec("pick-and-place").demo_task == "pick-and-place"
    cfg = config_from_args(argparse.Namespace(task=TASK))
    assert (cfg.train_demos, cfg.eval_demos) == ("data/pick-and-place-train.h5", "data/pick-and-place-test.h5")
    assert TrainConfig(task=TASK).threshold_m == task_spec("pick-and-place").threshold_m


def test_other_tasks_demo_files_are_refused(tmp_path: Path) -> None:
    frames = np.tile(np.array([0.0, 0.0, 0.82, 1.0, 0.0, 0.0, 0.0], dtype=np.float32), (4, 1))
    push = save_demos(tmp_path / "push.h5", [frames], "obstacle-push", "train", 0)
    with pytest.raises(DemoFileError, match="uses the demonstrations of 'pick-and-place'"):
        load_demos(push, TASK)


def test_generating_its_own_demonstrations_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="uses pick-and-place's"):
        generate_split(TASK, "train", num=1)
    out = tmp_path / "x.h5"
    cmd = [sys.executable, "-m", "silo", "demos", "generate", "--task", TASK, "--split", "train", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--task pick-and-place" in proc.stderr and not out.exists()
