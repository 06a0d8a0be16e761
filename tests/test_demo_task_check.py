"""A demonstration file is checked against the run's task where it is loaded.

`silo demos generate` writes the task into the file's header; `load_demos(path, task)` and the
runners' `load_demo_positions(path, task)` refuse a file of another task with one line naming
the file, its task and the run's task, and units other than the task's. No simulator needed.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from silo.demos.format import DemoFileError, load_demos, read_header, save_demos
from silo.distributed.runtime import load_demo_positions


def _frames(t: int = 4) -> np.ndarray:
    frames = np.zeros((t, 7), dtype=np.float32)
    frames[:, 0] = np.linspace(0.0, 0.1, t)
    frames[:, 2] = 0.82
    frames[:, 3] = 1.0
    return frames


@pytest.fixture
def pick_file(tmp_path: Path) -> Path:
    return save_demos(tmp_path / "pick.h5", [_frames(), _frames(5)], "pick-and-place", "train", 0)


def test_a_demo_file_of_another_task_is_refused_with_one_line(pick_file: Path) -> None:
    for load in (load_demos, read_header, load_demo_positions):
        with pytest.raises(DemoFileError) as err:
            load(pick_file, "obstacle-push")  # type: ignore[operator]
        message = str(err.value)
        assert "\n" not in message
        assert str(pick_file) in message
        assert "'pick-and-place'" in message and "'obstacle-push'" in message


def test_a_demo_file_of_the_run_s_task_loads(pick_file: Path) -> None:
    assert len(load_demos(pick_file, "pick-and-place")) == 2
    positions = load_demo_positions(pick_file, "pick-and-place")
    assert [p.shape for p in positions] == [(4, 3), (5, 3)]
    np.testing.assert_allclose(positions[0], _frames()[:, :3])
    assert len(load_demos(pick_file)) == 2  # no task given: any task's file


def test_a_demo_file_in_other_units_is_refused(pick_file: Path) -> None:
    with h5py.File(pick_file, "r+") as f:
        f.attrs["units"] = "cm"
    with pytest.raises(DemoFileError, match=r"units are 'cm', expected 'm'"):
        load_demo_positions(pick_file, "pick-and-place")
