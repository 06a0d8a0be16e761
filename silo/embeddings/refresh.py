"""Refreshing the position predictor on the run's own frames while it trains.

A predictor trained once on a fixed set of frames (the paper's recipe) is a *learned reward*
for the low-level policy: sub-goal checks and HER rewards are made on its predictions, so a
policy that drifts into block poses the predictor misreads as "reached" is paid for them
(measured on Pick-and-place: resting blocks read 21-31 mm off, docs/analysis.md). `PredictorRefresher` closes that
loop the way DAgger does for a policy: the embedding wrapper records every training episode's
frames with the simulator's true block xyz, and every `embedding_refresh_every` env steps the
predictor takes `embedding_refresh_samples / embedding_refresh_batch` Adam steps on frames drawn
uniformly from the latest `embedding_refresh_frames` kept, then re-predicts the achieved goals
of every kept episode in the low-level replay, so HER's rewards follow the refreshed predictor.
True positions are used only as the predictor's training labels, as in its first training
(simulated frames); sub-goal checks, HER and the meta rewards stay on the predictions.

What is not refreshed: episodes whose frames were evicted keep the labels of the predictor of
their time, and meta transitions keep the rewards their rollout earned.

Before training on them, each refresh scores the predictor on the frames new since the last
one (`new_mean_mm`, `new_within_threshold`): the error on the policy's current distribution,
the figure a fixed predictor cannot report. State for `--resume` (weights, Adam, the kept
frames, counters) goes in the checkpoint's `embedding/` folder; no pickles.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.arrays import FloatArray, ImageArray, IntArray
from silo.embeddings.position_predictor import (
    PositionPredictor,
    _to_tensor,
    error_stats_mm,
    load_predictor,
    save_predictor,
)
from silo.replay import EpisodeReplay

STATE_FILE = "refresh.npz"
OPTIM_FILE = "optim.pt"
COUNTERS_FILE = "refresh.json"


@dataclass(frozen=True)
class RefreshSettings:
    """The refresh's knobs (`TrainConfig.embedding_refresh_*`): kept frames, samples and batch
    per refresh, Adam learning rate, and the sub-goal threshold (m) `new_within_threshold` uses."""

    frames: int
    samples: int
    batch: int
    lr: float
    threshold_m: float


@dataclass
class _Kept:
    inserted: int
    """The replay's insertion number of the episode (0 for the run's first)."""
    slot: int
    frames: ImageArray
    truth: FloatArray


class PredictorRefresher:
    """Keeps the latest episodes' frames and refreshes `predictor` (in place) on them."""

    def __init__(self, predictor: PositionPredictor, settings: RefreshSettings) -> None:
        self.predictor = predictor
        self.settings = settings
        self.optimizer = torch.optim.Adam(predictor.model.parameters(), lr=settings.lr)
        self._kept: deque[_Kept] = deque()
        self.num_frames = 0
        self.new_frames = 0
        """Frames added since the last refresh (the newest `new_frames` of the kept ones)."""
        self.refreshes = 0
        self.updates = 0

    # -- collecting ------------------------------------------------------------------------
    def add(self, inserted: int, slot: int, frames: ImageArray, truth: FloatArray) -> None:
        """Keep one training episode: its replay insertion number and slot, frames (T+1, H, W, 3)
        uint8 and true xyz (T+1, 3), one per achieved goal the replay holds for it. The oldest
        episodes go once more than `settings.frames` frames are kept (the newest always stays)."""
        size = self.predictor.model.size
        if frames.ndim != 4 or frames.shape[1:] != (size, size, 3) or frames.dtype != np.uint8:
            raise ValueError(
                f"refresh: frames must be (T+1, {size}, {size}, 3) uint8, got {frames.shape} {frames.dtype}"
            )
        if truth.shape != (len(frames), 3) or not np.all(np.isfinite(truth)):
            raise ValueError(f"refresh: truth must be finite ({len(frames)}, 3), got {truth.shape}")
        self._kept.append(_Kept(inserted, slot, frames, truth.astype(np.float64)))
        self.num_frames += len(frames)
        self.new_frames += len(frames)
        while self.num_frames > self.settings.frames and len(self._kept) > 1:
            self.num_frames -= len(self._kept.popleft().frames)
        self.new_frames = min(self.new_frames, self.num_frames)

    def _flat(self) -> tuple[IntArray, IntArray]:
        """(episode index, frame index) of every kept frame, oldest first."""
        lengths = np.array([len(k.frames) for k in self._kept], dtype=np.int64)
        ep = np.repeat(np.arange(len(lengths)), lengths)
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        return ep, np.arange(int(lengths.sum())) - starts[ep]

    def _gather(self, ep: IntArray, fr: IntArray) -> tuple[ImageArray, FloatArray]:
        """Frames and true xyz at (episode index, frame index) pairs of `_flat`."""
        kept = list(self._kept)
        images = np.stack([kept[e].frames[f] for e, f in zip(ep, fr, strict=True)])
        truth = np.stack([kept[e].truth[f] for e, f in zip(ep, fr, strict=True)])
        return images, truth

    # -- refreshing ------------------------------------------------------------------------
    def refresh(self, replay: EpisodeReplay, rng: np.random.Generator) -> dict[str, float]:
        """Score on the new frames, train on all kept ones, relabel the replay; returns figures
        (errors in mm, shares in [0, 1], `seconds` of wall time)."""
        if not self._kept:
            raise ValueError("refresh: no frames kept yet")
        start = time.perf_counter()
        s, pred = self.settings, self.predictor
        ep, fr = self._flat()
        new = slice(len(ep) - self.new_frames, len(ep))
        stats: dict[str, float] = {"new_frames": float(self.new_frames), "kept_frames": float(len(ep))}
        if self.new_frames > 0:
            new_images, new_truth = self._gather(ep[new], fr[new])
            before = pred.predict(new_images)
            err = np.linalg.norm(before - new_truth, axis=1)
            stats.update({f"new_{k}": v for k, v in error_stats_mm(before, new_truth).items()})
            stats["new_within_threshold"] = float(np.mean(err < s.threshold_m))
        mean = torch.as_tensor(pred.normaliser.mean, dtype=torch.float32)
        std = torch.as_tensor(pred.normaliser.std, dtype=torch.float32)
        model = pred.model
        model.train()
        total, steps = 0.0, max(1, s.samples // s.batch)
        for _ in range(steps):
            pick = rng.integers(len(ep), size=s.batch)
            images, truth = self._gather(ep[pick], fr[pick])
            target = (torch.from_numpy(truth.astype(np.float32)) - mean) / std
            loss = torch.nn.functional.mse_loss(model(_to_tensor(images)), target)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            total += float(loss.item())
        self.updates += steps
        stats["train_loss"] = total / steps
        if self.new_frames > 0:
            after = pred.predict(new_images)
            stats.update({f"new_after_{k}": v for k, v in error_stats_mm(after, new_truth).items()})
        stats.update(self._relabel(replay))
        self.refreshes += 1
        self.new_frames = 0
        stats["seconds"] = time.perf_counter() - start
        return stats

    def _relabel(self, replay: EpisodeReplay) -> dict[str, float]:
        """Re-predict the achieved goals of every kept episode still in `replay`."""
        shift, relabelled = [], 0
        for k in self._kept:
            if replay.inserted - k.inserted > replay.capacity:  # overwritten in the ring
                continue
            old = replay.achieved(k.slot)
            if old.shape[0] != len(k.frames):
                raise RuntimeError(
                    f"refresh: replay slot {k.slot} holds {old.shape[0]} achieved goals, kept {len(k.frames)} frames"
                )
            new = self.predictor.predict(k.frames).astype(np.float32)
            replay.relabel_achieved(k.slot, new)
            shift.append(np.linalg.norm(new - old, axis=1))
            relabelled += 1
        moved = np.concatenate(shift) if shift else np.zeros(1)
        return {"relabelled_episodes": float(relabelled), "relabel_shift_mean_mm": float(moved.mean() * 1000.0)}

    # -- checkpoint state --------------------------------------------------------------------
    def save(self, folder: Path) -> None:
        """Write the predictor, Adam state, kept frames and counters into `folder` (made here;
        the caller makes the checkpoint as a whole atomic)."""
        folder.mkdir(parents=True, exist_ok=True)
        self.predictor.metrics = {
            **self.predictor.metrics,
            "refreshes": self.refreshes,
            "refresh_updates": self.updates,
        }
        save_predictor(self.predictor, folder)
        torch.save(self.optimizer.state_dict(), folder / OPTIM_FILE)
        kept = list(self._kept)
        size = self.predictor.model.size
        np.savez(
            folder / STATE_FILE,
            frames=np.concatenate([k.frames for k in kept]) if kept else np.zeros((0, size, size, 3), np.uint8),
            truth=np.concatenate([k.truth for k in kept]) if kept else np.zeros((0, 3)),
            table=np.array([[k.inserted, k.slot, len(k.frames)] for k in kept], dtype=np.int64).reshape(-1, 3),
        )
        counters = {"new_frames": self.new_frames, "refreshes": self.refreshes, "updates": self.updates}
        (folder / COUNTERS_FILE).write_text(json.dumps(counters))

    def load(self, folder: Path) -> None:
        """Restore what `save` wrote: the weights into `self.predictor` in place, Adam, frames.
        Leaves torch's global RNG as it was (a resumed run's policy sampling depends on it)."""
        try:
            with torch.random.fork_rng(devices=[]):  # building the network draws from torch's RNG
                saved = load_predictor(folder)
            self.predictor.model.load_state_dict(saved.model.state_dict())
            self.predictor.metrics = saved.metrics
            self.optimizer.load_state_dict(torch.load(folder / OPTIM_FILE, weights_only=True))
            with np.load(folder / STATE_FILE, allow_pickle=False) as z:
                frames, truth, table = z["frames"], z["truth"], z["table"]
            counters: dict[str, Any] = json.loads((folder / COUNTERS_FILE).read_text())
            if table.ndim != 2 or table.shape[1] != 3 or not int(table[:, 2].sum()) == len(frames) == len(truth):
                raise ValueError(f"table {table.shape} does not fit {len(frames)} frames")
        except (OSError, ValueError, KeyError, RuntimeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{folder}: unreadable predictor refresh state ({exc})") from exc
        self._kept.clear()
        self.num_frames, start = 0, 0
        for inserted, slot, length in table:
            end = start + int(length)
            self._kept.append(_Kept(int(inserted), int(slot), frames[start:end], truth[start:end]))
            self.num_frames += int(length)
            start = end
        self.new_frames = int(counters["new_frames"])
        self.refreshes, self.updates = int(counters["refreshes"]), int(counters["updates"])
