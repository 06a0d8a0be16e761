"""The 3D position predictor (paper App. B.4) on real robosuite frames rendered offscreen.

One small collection (Obstacle push, `NUM_FRAMES` frames) and one short training run are shared
by the tests: the held-out error must be well below that of always predicting the mean
position, a save/load round trip must predict identically, and the embedding wrapper must put
the prediction in `info["achieved_goal"]`. Bad files must fail naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

from pathlib import Path

import numpy as np
import pytest
import torch

from silo.config import TrainConfig
from silo.embeddings import wrap_env
from silo.embeddings.dataset import CameraSpec, collect, load_frames, load_many
from silo.embeddings.position_predictor import (
    PositionPredictor,
    PositionPredictorEmbedding,
    load_predictor,
    save_predictor,
    train,
)
from silo.envs import make_task

NUM_FRAMES = 300
EPOCHS = 10


@pytest.fixture(scope="module")
def frames_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("frames") / "push.npz"
    collect("obstacle-push", NUM_FRAMES, seed=1, out_path=path)
    return path


@pytest.fixture(scope="module")
def predictor(frames_file: Path) -> PositionPredictor:
    torch.set_num_threads(1)
    return train(frames_file, epochs=EPOCHS, seed=0)


def test_collected_frames(frames_file: Path) -> None:
    frames = load_frames(frames_file)
    assert frames.images.shape == (NUM_FRAMES, 128, 128, 3) and frames.images.dtype == np.uint8
    assert frames.positions.shape == (NUM_FRAMES, 3) and frames.positions.dtype == np.float32
    assert frames.task == "obstacle-push"
    assert np.ptp(frames.positions[:, 0]) > 0.3 and np.ptp(frames.positions[:, 1]) > 0.3  # spread on the table
    assert frames.images.std(axis=0).mean() > 5.0  # frames differ (the arm and block move)


def test_learns_far_better_than_the_mean(predictor: PositionPredictor) -> None:
    m = predictor.metrics
    assert m["num_heldout"] > 0 and m["baseline_mean_mm"] > 50.0
    assert m["heldout_median_mm"] < 0.5 * m["baseline_median_mm"], m
    assert m["heldout_mean_mm"] < 0.7 * m["baseline_mean_mm"], m


def test_save_load_round_trip(predictor: PositionPredictor, frames_file: Path, tmp_path: Path) -> None:
    save_predictor(predictor, tmp_path / "pp")
    loaded = load_predictor(tmp_path / "pp")
    images = load_frames(frames_file).images[:16]
    np.testing.assert_array_equal(loaded.predict(images), predictor.predict(images))
    assert loaded.camera == predictor.camera and loaded.task == "obstacle-push"
    assert loaded.metrics["heldout_mean_mm"] == predictor.metrics["heldout_mean_mm"]
    (tmp_path / "pp" / "model.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ")
    with pytest.raises(ValueError, match=r"model.safetensors"):
        load_predictor(tmp_path / "pp")


def test_continue_training_with_cosine_decay(predictor: PositionPredictor, frames_file: Path) -> None:
    before = predictor.predict(load_frames(frames_file).images[:4])
    more = train(frames_file, epochs=3, seed=0, init=predictor, lr_schedule="cosine")
    m, m0 = more.metrics, predictor.metrics
    assert m["updates"] == m0["updates"] + 3 * -(-m["num_train"] // 4) and m["lr_schedule"] == "cosine"
    assert m["init_heldout_mean_mm"] == m0["heldout_mean_mm"]
    assert m["heldout_mean_mm"] < 1.05 * m0["heldout_mean_mm"], (m, m0)  # decaying lr: no worse
    np.testing.assert_array_equal(predictor.predict(load_frames(frames_file).images[:4]), before)  # init untouched
    assert more.normaliser is predictor.normaliser


def test_continue_training_refuses_other_frames(predictor: PositionPredictor, frames_file: Path) -> None:
    frames = load_frames(frames_file)
    moved = dataclasses.replace(frames, positions=frames.positions + np.float32(0.01))  # same sizes, other labels
    with pytest.raises(ValueError, match="other frames"):
        train(moved, epochs=1, seed=0, init=predictor)


def test_continue_training_on_new_frames(predictor: PositionPredictor, frames_file: Path) -> None:
    old = load_frames(frames_file)
    new = collect("obstacle-push", 100, seed=2)
    more = train(new, epochs=2, seed=0, init=predictor, init_data=old)
    m, m0 = more.metrics, predictor.metrics
    assert more.normaliser is predictor.normaliser and m["num_train"] + m["num_heldout"] == 100
    assert m["updates"] == m0["updates"] + 2 * -(-m["num_train"] // 4)
    # scored on the init's own held-out frames too (neither predictor trained on them)
    assert 0.0 < m["init_split_heldout_mean_mm"] < m0["baseline_mean_mm"], m
    assert m["init_data_labels_sha256"] == m0["labels_sha256"]


def test_continue_on_new_frames_drops_shared_frames_and_refuses_wrong_init_frames(
    predictor: PositionPredictor, frames_file: Path
) -> None:
    old = load_frames(frames_file)
    with pytest.raises(ValueError, match=f"{NUM_FRAMES} of the data's {NUM_FRAMES} frames are also in the init's"):
        train(old, epochs=1, seed=0, init=predictor, init_data=old)
    # a few shared frames are dropped, and counted: here 40 frames of the init's, over 2 of 4 rollouts
    mixed = collect("obstacle-push", 80, seed=2)
    mixed.images[:40], mixed.positions[:40] = old.images[:40], old.positions[:40]
    more = train(mixed, epochs=1, seed=0, init=predictor, init_data=old)
    assert more.metrics["dropped_shared_frames"] == 40
    assert more.metrics["num_train"] + more.metrics["num_heldout"] == 40
    assert more.metrics["dropped_frame_indices"] == list(range(40))
    # that predictor goes on from the same file (the same 40 dropped again) ...
    again = train(mixed, epochs=1, seed=0, init=more)
    assert again.metrics["num_train"] + again.metrics["num_heldout"] == 40
    assert again.metrics["updates"] == more.metrics["updates"] + -(-again.metrics["num_train"] // 4)
    # ... and the file can name its frames when it goes on from new ones
    newer = train(collect("obstacle-push", 40, seed=3), epochs=1, seed=0, init=more, init_data=mixed)
    assert newer.metrics["init_data_labels_sha256"] == more.metrics["labels_sha256"]
    assert newer.metrics["dropped_shared_frames"] == 0
    moved = dataclasses.replace(old, positions=old.positions + np.float32(0.01))
    with pytest.raises(ValueError, match="not the ones it was trained on"):
        train(moved, epochs=1, seed=0, init=predictor, init_data=moved)
    with pytest.raises(ValueError, match="pass init too"):
        train(moved, epochs=1, seed=0, init_data=old)


def test_carry_collects_the_block_held_and_lifted() -> None:
    from silo.envs.geometry import BLOCK_REST_Z

    frames = collect("pick-and-place", 40, seed=5, carry=1.0)
    lifted = float(np.mean(frames.positions[:, 2] - BLOCK_REST_Z > 0.02))
    assert lifted > 0.4, lifted  # every rollout grasps the block and carries it round its waypoints
    with pytest.raises(ValueError, match="carry is for pick-and-place"):
        collect("obstacle-push", 10, seed=0, carry=0.5)
    with pytest.raises(ValueError, match=r"carry must be in \[0, 1\]"):
        collect("pick-and-place", 10, seed=0, carry=1.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"seed": 1}, "split seed"), ({"holdout": 0.3}, "split seed"), ({"lr_schedule": "step"}, "lr_schedule")],
)
def test_continue_training_refuses_another_split(
    predictor: PositionPredictor, frames_file: Path, kwargs: dict[str, object], match: str
) -> None:
    args: dict[str, object] = {"seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        train(frames_file, epochs=1, init=predictor, **args)  # type: ignore[arg-type]


def test_wrapper_replaces_achieved_goal(predictor: PositionPredictor, tmp_path: Path) -> None:
    save_predictor(predictor, tmp_path / "pp")
    cfg = TrainConfig(embedding="position-predictor", embedding_weights=str(tmp_path / "pp"))
    env = wrap_env(make_task("obstacle-push"), cfg)
    try:
        assert isinstance(env, PositionPredictorEmbedding) and env.max_episode_steps == 50
        _, info = env.reset(seed=0)
        for step in range(4):
            assert env.last_frame is not None
            np.testing.assert_array_equal(info["achieved_goal"], predictor.predict(env.last_frame))
            assert info["true_achieved_goal"].shape == (3,)
            assert not np.allclose(info["achieved_goal"], info["true_achieved_goal"], atol=1e-6)
            if step < 3:
                info = env.step(np.array([1.0, 0.0], dtype=np.float32))[4]
    finally:
        env.close()
    state_env = make_task("obstacle-push")
    try:
        assert wrap_env(state_env, TrainConfig()) is state_env
    finally:
        state_env.close()


def test_config_requires_weights() -> None:
    with pytest.raises(ValueError, match="embedding_weights"):
        TrainConfig(embedding="position-predictor")
    with pytest.raises(ValueError, match="embedding"):
        TrainConfig(embedding="pixels")


def _frames(n: int = 4) -> dict[str, np.ndarray]:
    return {
        "images": np.zeros((n, 128, 128, 3), np.uint8),
        "positions": np.zeros((n, 3), np.float32),
        "episodes": np.arange(n, dtype=np.int32),
        "task": np.array("obstacle-push"),
        "camera": np.array(CameraSpec().to_json()),
    }


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"images": np.zeros((4, 64, 64, 3), np.uint8)}, "'images'"),
        ({"images": np.zeros((4, 128, 128, 3), np.float32)}, "'images'"),
        ({"positions": np.zeros((4, 2), np.float32)}, "'positions'"),
        ({"positions": np.array([[0, 0, 0], [0, np.nan, 0], [0, 0, 0], [0, 0, 0]], np.float32)}, "'positions'.*row 1"),
        ({"episodes": np.zeros(3, np.int32)}, "'episodes'"),
    ],
)
def test_bad_frames_files(tmp_path: Path, change: dict[str, np.ndarray], match: str) -> None:
    path = tmp_path / "bad.npz"
    np.savez_compressed(path, **{**_frames(), **change})
    with pytest.raises(ValueError, match=rf"bad\.npz.*{match}"):
        load_frames(path)


def test_load_many_keeps_rollouts_apart(tmp_path: Path) -> None:
    for name in ("a.npz", "b.npz"):
        np.savez_compressed(tmp_path / name, **_frames())
    frames = load_many([tmp_path / "a.npz", tmp_path / "b.npz"])
    assert len(frames) == 8 and len(np.unique(frames.episodes)) == 8


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"nope.npz"):
        load_frames(tmp_path / "nope.npz")
    arrays = _frames()
    del arrays["positions"]
    np.savez_compressed(tmp_path / "short.npz", **arrays)
    with pytest.raises(ValueError, match=r"short.npz.*positions"):
        load_frames(tmp_path / "short.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"junk.npz"):
        load_frames(tmp_path / "junk.npz")
    with pytest.raises(FileNotFoundError, match=r"predictor.json"):
        load_predictor(tmp_path / "no-model")


def test_policy_rollout_frames_and_fine_tuning_a_released_predictor(
    predictor: PositionPredictor, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`collect --policy`: the released Pick-and-place policy's exploring rollouts, rendered; then
    `train --init ... --init-frames-unknown` goes on from a predictor whose frames are not given."""
    from silo.cli import main
    from silo.demos.format import save_demos
    from silo.demos.splits import generate_split
    from silo.envs.geometry import BLOCK_REST_Z

    demos = save_demos(
        tmp_path / "pp.h5", generate_split("pick-and-place", "train", num=2), "pick-and-place", "train", 0
    )
    out = tmp_path / "policy.npz"
    args = ["embeddings", "collect", "--task", "pick-and-place", "--frames", "60", "--seed", "3"]
    assert main([*args, "--policy", "results/pick-and-place", "--demos", str(demos), "--out", str(out)]) == 0
    frames = load_frames(out)
    assert len(frames) == 60 and frames.task == "pick-and-place" and frames.episodes[0] == 0
    assert len(np.unique(frames.episodes)) >= 2  # several rollouts (a rollout is at most 26 frames)
    assert np.all(np.diff(frames.episodes) >= 0)
    assert float(np.max(frames.positions[:, 2] - BLOCK_REST_Z)) > 0.02  # the policy lifts the block
    again = tmp_path / "again.npz"
    assert main([*args, "--policy", "results/pick-and-place", "--demos", str(demos), "--out", str(again)]) == 0
    np.testing.assert_array_equal(load_frames(again).positions, frames.positions)  # seeded
    capsys.readouterr()
    push_args = [*args[:3], "obstacle-push", *args[4:], "--policy", "results/pick-and-place", "--demos", str(demos)]
    assert main([*push_args, "--out", str(tmp_path / "x.npz")]) == 2
    assert "is a 'pick-and-place' policy, not 'obstacle-push'" in capsys.readouterr().err
    assert main([*args, "--policy", "results/pick-and-place", "--out", str(tmp_path / "x.npz")]) == 2
    assert "--policy needs --demos" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()

    # a predictor continued on frames it never had, its own frames not given: no check, and so recorded
    push = collect("obstacle-push", 60, seed=4)
    more = train(push, epochs=1, seed=0, init=predictor, init_frames_unknown=True)
    assert more.metrics["init_frames_checked"] is False and more.metrics["dropped_frame_indices"] == []
    assert more.metrics["updates"] == predictor.metrics["updates"] + -(-more.metrics["num_train"] // 4)
    assert train(push, epochs=1, seed=0, init=more).metrics["init_frames_checked"] is True  # then as usual
    with pytest.raises(ValueError, match="without init_data"):
        train(push, epochs=1, seed=0, init=predictor, init_data=push, init_frames_unknown=True)
    with pytest.raises(ValueError, match="other frames"):
        train(push, epochs=1, seed=0, init=predictor)  # without the flag: refused, as before
