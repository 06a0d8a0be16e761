"""The flat SB3 SAC + HER baseline (`bench/peer_flat_her.py`): its goal env's reward, its SILO-style
scoring of block paths, bad input, and one short real run on robosuite that writes every file.

The real run records 2 train and 2 test demonstrations with the scripted Baxter and trains
1,100 env steps (20 random-action episodes, then two episodes of updates): about 1 to 2 min on
2 busy cores. How fast the baseline learns is the coordinator's timed runs, not a test.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

from _flat_goal_env import FlatGoalEnv, chain_coverage  # noqa: E402

THR = 0.02


class _PointEnv(gym.Env[np.ndarray, np.ndarray]):
    """A stand-in task for the reward's unit tests: the 'block' sits where the action puts it."""

    def __init__(self) -> None:
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self.seeds: list[int | None] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        self.seeds.append(seed)
        return np.zeros(4, np.float32), {"achieved_goal": np.zeros(3)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        pos = np.asarray(action, dtype=np.float64)
        return np.r_[pos, 0.0].astype(np.float32), 0.0, False, False, {"achieved_goal": pos}


def _env() -> FlatGoalEnv:
    return FlatGoalEnv(_PointEnv(), [np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.2, 0.0])], THR, seed=3)


def test_compute_reward_is_vectorised_and_strict() -> None:
    env = _env()
    desired = np.zeros((5, 3))
    achieved = np.array([[0.0, 0, 0], [0.019, 0, 0], [0.02, 0, 0], [0.0, 0.03, 0], [0.01, 0.01, 0.01]])
    reward = env.compute_reward(achieved, desired, [{}] * 5)
    assert reward.shape == (5,) and reward.dtype == np.float32
    assert reward.tolist() == [0.0, 0.0, -1.0, -1.0, 0.0]  # exactly at the threshold is not reached
    assert env.compute_reward(np.zeros((2, 4, 3)), np.full((2, 4, 3), 0.5), None).shape == (2, 4)
    single = env.compute_reward(np.zeros(3), np.zeros(3), {})
    assert single.shape == () and float(single) == 0.0
    with pytest.raises(ValueError, match="goals must end in 3"):
        env.compute_reward(np.zeros((5, 2)), np.zeros((5, 2)), None)


def test_goal_env_observation_reward_and_reset_options() -> None:
    env = _env()
    obs, _ = env.reset(seed=7, options={"goal": [0.05, 0.0, 0.0]})
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert env.env.seeds[-1] == 7 and obs["desired_goal"].tolist() == pytest.approx([0.05, 0.0, 0.0])
    assert env.observation_space.contains(obs)
    obs, reward, *_, info = env.step(np.array([0.04, 0.0, 0.0], np.float32))
    assert reward == 0.0 and info["is_success"] and obs["achieved_goal"].tolist() == pytest.approx([0.04, 0, 0])
    _, reward, *_, info = env.step(np.array([0.0, 0.0, 0.0], np.float32))
    assert reward == -1.0 and not info["is_success"]
    drawn = set()
    for _ in range(20):  # no options: a train goal per episode and a drawn task seed
        obs, _ = env.reset()
        drawn.add(tuple(round(float(x), 3) for x in obs["desired_goal"]))
        assert env.env.seeds[-1] is not None
    assert drawn == {(0.1, 0.0, 0.0), (0.0, 0.2, 0.0)}


FRAMES = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]])


@pytest.mark.parametrize(
    ("path", "reached", "success"),
    [
        ([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.3, 0, 0]], [0, 1, 2, 3], True),
        ([[0, 0, 0], [0.05, 0, 0], [0.2, 0, 0], [0.301, 0, 0]], [0, 2, 3], True),  # frame 1 skipped
        ([[0, 0, 0], [0.2, 0, 0], [0.1, 0, 0], [0.12, 0, 0]], [0, 1], False),  # 2 came before 1, not after
        ([[0.05, 0, 0], [0.1, 0.015, 0], [0.1, 0.025, 0]], [1], False),  # strictly within 2 cm
        ([[0.3, 0, 0], [0.0, 0, 0]], [0], True),  # success counts the final frame at any step
        ([[0.2, 0.0, 0.0]], [2], False),  # several frames on one state are checked in order
    ],
)
def test_chain_coverage_on_hand_made_paths(path: list[list[float]], reached: list[int], success: bool) -> None:
    got, ok = chain_coverage(np.asarray(path, dtype=float), FRAMES, THR)
    assert got == reached and ok is success


def test_chain_coverage_counts_frames_reached_on_the_same_step() -> None:
    frames = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.3, 0, 0]])
    assert chain_coverage(np.array([[0.005, 0, 0], [0.3, 0, 0]]), frames, THR) == ([0, 1, 2], True)
    with pytest.raises(ValueError, match="chain_coverage"):
        chain_coverage(np.zeros((3, 2)), frames, THR)


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(REPO / "bench" / "peer_flat_her.py"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=900)


def test_bad_input_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import peer_flat_her

    cases = [
        (["--task", "stack", "--steps", "10"], "unknown task 'stack'"),
        (["--task", "pick-and-place", "--time-budget", "0"], "--time-budget must be > 0"),
        (["--task", "pick-and-place", "--time-budget", "nan"], "--time-budget must be > 0"),
        (["--task", "pick-and-place", "--steps", "10", "--train-demos", str(tmp_path / "none.h5")], "none.h5"),
    ]
    for args, message in cases:
        with pytest.raises(SystemExit) as exc:
            peer_flat_her.main([*args, "--out", str(tmp_path / "out")])
        assert exc.value.code == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], lines
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_short_real_run_writes_figures(tmp_path: Path) -> None:
    from silo.demos.format import save_demos
    from silo.demos.splits import generate_split

    train = save_demos(
        tmp_path / "train.h5", generate_split("pick-and-place", "train", num=2), "pick-and-place", "train", 0
    )
    test = save_demos(
        tmp_path / "test.h5", generate_split("pick-and-place", "test", num=2), "pick-and-place", "test", 1
    )
    out = tmp_path / "run"
    args = ["--task", "pick-and-place", "--steps", "1100", "--eval-every", "550", "--eval-num", "1"]
    done = _run(*args, "--train-demos", str(train), "--test-demos", str(test), "--out", str(out))
    assert done.returncode == 0, done.stderr[-3000:]
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["env_steps"]) for r in rows] == [550, 1100, 1100]  # two periodic, then the final
    assert [int(r["num_demos"]) for r in rows] == [1, 1, 2]
    assert int(rows[0]["updates"]) == 0 and int(rows[-1]["updates"]) >= 50  # updates start after 20 episodes
    for r in rows:
        for key in ("success_rate", "coverage", "train_success"):
            assert 0.0 <= float(r[key]) <= 1.0
        assert 0.0 < float(r["coverage"])  # frame 0 is the block's start: always reached
        assert float(r["train_wall_s"]) + float(r["eval_wall_s"]) == pytest.approx(float(r["wall_s"]), abs=0.2)
    final = json.loads((out / "final_eval.json").read_text())
    assert final["num_demos"] == 2 and final["coverage"] == pytest.approx(float(rows[-1]["coverage"]), abs=1e-5)
    config = json.loads((out / "config.json").read_text())
    assert config["sac"]["learning_starts"] == 1000 and config["sac"]["gradient_steps"] == 50
    info = json.loads((out / "info.json").read_text())
    assert info["seed"] == 0 and info["machine"]["nproc"] >= 1 and len(info["machine"]["load_average"]) == 3
    assert "final (2 held-out demos): success_rate=" in done.stdout
    again = _run(*args, "--train-demos", str(train), "--test-demos", str(test), "--out", str(out))
    assert again.returncode != 0 and "already holds a run" in again.stderr  # an existing run is not overwritten
