"""Refreshing the position predictor on the run's own frames while it trains.

Logic on synthetic frames (the block's x coded as the image's brightness, which a CNN learns in
a few dozen steps): kept frames are bounded, a refresh learns, scores the new frames *before*
training on them and relabels the replay's achieved goals with the refreshed predictions, and
its state round-trips. Then real: `silo.train` on robosuite Pick-and-place with frames rendered
offscreen and the released predictor refreshed in the loop, which must resume exactly and
be what `silo eval` checks sub-goals on.
"""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from silo.config import TrainConfig
from silo.embeddings.dataset import CameraSpec
from silo.embeddings.position_predictor import Normaliser, PositionCNN, PositionPredictor, load_predictor
from silo.embeddings.refresh import PredictorRefresher, RefreshSettings
from silo.replay import EpisodeReplay, LowEpisode

SIZE = 128
RELEASED = Path("results/position-predictor/pick-and-place-onpolicy")


def _predictor(seed: int = 0) -> PositionPredictor:
    torch.manual_seed(seed)
    norm = Normaliser(np.zeros(3), np.full(3, 0.05))
    return PositionPredictor(PositionCNN(SIZE), norm, CameraSpec(), "synthetic")


def _episode(rng: np.random.Generator, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames whose brightness is the block's x in [-5, 5] cm; y = z = 0."""
    x = rng.uniform(-0.05, 0.05, size=steps + 1)
    frames = np.broadcast_to(((x + 0.05) / 0.1 * 255).astype(np.uint8)[:, None, None, None], (steps + 1, SIZE, SIZE, 3))
    truth = np.stack([x, np.zeros_like(x), np.zeros_like(x)], axis=1)
    return np.ascontiguousarray(frames), truth


def _filled(refresher: PredictorRefresher, replay: EpisodeReplay, episodes: int, steps: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(episodes):
        frames, truth = _episode(rng, steps)
        achieved = refresher.predictor.predict(frames).astype(np.float32)
        ep = LowEpisode(
            obs=np.zeros((steps + 1, 2), np.float32),
            achieved=achieved,
            goals=np.zeros((steps, 3), np.float32),
            actions=np.zeros((steps, 1), np.float32),
        )
        slot = replay.add(ep)
        refresher.add(replay.inserted - 1, slot, frames, truth)


def _settings(**kw: float) -> RefreshSettings:
    base: dict[str, float] = dict(frames=40, samples=480, batch=16, lr=1e-3, threshold_m=0.02)
    base.update(kw)
    return RefreshSettings(
        int(base["frames"]), int(base["samples"]), int(base["batch"]), base["lr"], base["threshold_m"]
    )


def test_refresh_learns_scores_new_frames_first_and_relabels_the_replay() -> None:
    torch.set_num_threads(1)
    refresher = PredictorRefresher(_predictor(), _settings())
    replay = EpisodeReplay(100, 10, 2, 3, 1, 0.02)
    _filled(refresher, replay, episodes=6, steps=9, seed=1)  # 60 frames: the first two episodes go
    assert refresher.num_frames == 40 and refresher.new_frames == 40
    evicted = [replay.achieved(s).copy() for s in (0, 1)]
    stats = refresher.refresh(replay, np.random.default_rng(0))
    assert stats["new_frames"] == 40 and stats["kept_frames"] == 40 and stats["relabelled_episodes"] == 4
    assert stats["new_after_mean_mm"] < 0.5 * stats["new_mean_mm"]  # it learned the frames it scored
    assert stats["relabel_shift_mean_mm"] > 0.0 and refresher.new_frames == 0 and refresher.updates == 30
    for slot in (0, 1):  # evicted episodes keep their old labels
        np.testing.assert_array_equal(replay.achieved(slot), evicted[slot])
    rng = np.random.default_rng(1)
    for slot in range(6):
        frames, _ = _episode(rng, 9)
        if slot >= 2:
            np.testing.assert_allclose(replay.achieved(slot), refresher.predictor.predict(frames), atol=1e-6)
    _filled(refresher, replay, episodes=1, steps=9, seed=2)
    assert refresher.new_frames == 10 and refresher.num_frames == 40
    second = refresher.refresh(replay, np.random.default_rng(1))
    assert second["new_frames"] == 10 and second["new_mean_mm"] < stats["new_mean_mm"]  # new frames: scored first


def test_state_round_trip_and_bad_input(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    a = PredictorRefresher(_predictor(), _settings(samples=64))
    replay_a = EpisodeReplay(100, 10, 2, 3, 1, 0.02)
    _filled(a, replay_a, episodes=3, steps=9, seed=3)
    a.refresh(replay_a, np.random.default_rng(0))
    _filled(a, replay_a, episodes=1, steps=9, seed=4)
    a.save(tmp_path / "embedding")
    b = PredictorRefresher(_predictor(seed=7), _settings(samples=64))
    b.load(tmp_path / "embedding")
    assert (b.num_frames, b.new_frames, b.refreshes, b.updates) == (a.num_frames, a.new_frames, 1, 4)
    replay_b = EpisodeReplay(100, 10, 2, 3, 1, 0.02)
    replay_b.load_state(replay_a.state())
    sa, sb = a.refresh(replay_a, np.random.default_rng(5)), b.refresh(replay_b, np.random.default_rng(5))
    assert {k: v for k, v in sa.items() if k != "seconds"} == {k: v for k, v in sb.items() if k != "seconds"}
    for k, v in a.predictor.model.state_dict().items():
        torch.testing.assert_close(b.predictor.model.state_dict()[k], v, rtol=0, atol=0)

    (tmp_path / "embedding" / "refresh.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match=r"embedding: unreadable predictor refresh state"):
        PredictorRefresher(_predictor(), _settings()).load(tmp_path / "embedding")
    with pytest.raises(ValueError, match=r"frames must be \(T\+1, 128, 128, 3\) uint8"):
        a.add(99, 0, np.zeros((3, 64, 64, 3), np.uint8), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="truth must be finite"):
        a.add(99, 0, np.zeros((3, SIZE, SIZE, 3), np.uint8), np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="embedding_refresh_every needs embedding position-predictor"):
        TrainConfig(embedding_refresh_every=100)
    with pytest.raises(ValueError, match="'embedding_refresh_frames'"):
        TrainConfig(embedding="position-predictor", embedding_weights="x", embedding_refresh_frames=0)


def test_refreshed_training_resumes_exactly_and_eval_uses_the_refreshed_predictor(tmp_path: Path) -> None:
    """Real robosuite Pick-and-place, frames rendered every step, the released predictor refreshed."""
    from silo.demos.format import load_demos, save_demos
    from silo.demos.splits import generate_split
    from silo.evaluate_cli import run_eval
    from silo.subgoals import demo_subgoals
    from silo.train import train

    train_file = save_demos(
        tmp_path / "tr.h5", generate_split("pick-and-place", "train", num=2), "pick-and-place", "train", 0
    )
    test_file = save_demos(
        tmp_path / "te.h5", generate_split("pick-and-place", "test", num=1), "pick-and-place", "test", 0
    )
    cfg = TrainConfig(
        task="pick-and-place",
        steps=240,
        embedding="position-predictor",
        embedding_weights=str(RELEASED),
        embedding_refresh_every=120,
        embedding_refresh_frames=150,
        embedding_refresh_samples=32,
        checkpoint_every=120,
        warmup_episodes=2,
        random_action_episodes=2,
        updates_per_episode=4,
        batch_size=32,
        train_demos=str(train_file),
        eval_demos=str(test_file),
    )
    tr = [demo_subgoals(cfg.task, d.frames) for d in load_demos(train_file)]
    te = [demo_subgoals(cfg.task, d.frames) for d in load_demos(test_file)]
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    train(cfg, whole, progress=False, train_demos=tr, eval_demos=te)
    train(dataclasses.replace(cfg, steps=120), parts, progress=False, train_demos=tr, eval_demos=te)
    train(cfg, parts, resume=True, progress=False, train_demos=tr, eval_demos=te)

    rows = (whole / "embedding_refresh.csv").read_text().splitlines()
    assert len(rows) >= 2 and rows[0].startswith("env_steps,new_frames,kept_frames,new_mean_mm")
    resumed = (parts / "embedding_refresh.csv").read_text().splitlines()
    assert [r.rsplit(",", 1)[0] for r in resumed] == [r.rsplit(",", 1)[0] for r in rows]  # all but the seconds
    for name in ("weights.safetensors", "embedding/model.safetensors"):
        wa, wb = load_file(str(whole / "checkpoint" / name)), load_file(str(parts / "checkpoint" / name))
        assert wa.keys() == wb.keys() and all(np.array_equal(wa[k], wb[k]) for k in wa)
    with np.load(whole / "checkpoint/replay.npz") as za, np.load(parts / "checkpoint/replay.npz") as zb:
        assert all(np.array_equal(za[k], zb[k]) for k in za.files)
        achieved, lengths = za["low.data.achieved"], za["low.data.length"]

    refreshed = load_predictor(whole / "checkpoint" / "embedding")
    released = load_predictor(RELEASED)
    assert refreshed.metrics["refreshes"] == len(rows) - 1
    assert not all(torch.equal(v, released.model.state_dict()[k]) for k, v in refreshed.model.state_dict().items())
    with np.load(whole / "checkpoint/embedding/refresh.npz") as z:
        frames, table = z["frames"], z["table"]
    assert 0 < len(frames) <= 150 + 1 + int(lengths.max())
    start = 0
    for _inserted, slot, length in table:  # kept episodes hold the refreshed predictor's goals
        predicted = refreshed.predict(frames[start : start + length])
        np.testing.assert_allclose(achieved[slot, :length], predicted, atol=1e-4)
        start += int(length)

    result = run_eval(whole, str(test_file), None)
    assert result["embedding_weights"] == str(whole / "checkpoint" / "embedding")
    assert 0.0 <= result["success_rate"] <= 1.0 and "true_position_check" in result
    truth = run_eval(whole, str(test_file), None, embedding=("state", ""))  # the true position instead
    assert truth["embedding"] == "state" and "true_position_check" not in truth
    for f in (whole / "checkpoint" / "embedding").iterdir():
        f.unlink()
    with pytest.raises(FileNotFoundError, match="refreshed its position predictor"):
        run_eval(whole, str(test_file), None)


def test_the_distributed_runner_refuses_a_refresh(tmp_path: Path) -> None:
    """Its actors' frames never reach the learner: refused before anything starts."""
    from services.train import run_distributed

    cfg = TrainConfig(embedding="position-predictor", embedding_weights=str(RELEASED), embedding_refresh_every=100)
    with pytest.raises(ValueError, match="'embedding_refresh_every': refreshing the position predictor is a local"):
        run_distributed(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()
