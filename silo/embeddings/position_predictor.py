"""The paper's 3D object position predictor (App. B.4) and the embedding wrapper that uses it.

`PositionCNN` is the network exactly as App. B.4 describes it: a 128x128x3 frame, three 3x3
convolutions with stride 2 and 64 channels, two fully connected layers of 128 units, ReLU after
each, and a linear output of the block's (x, y, z). The targets are standardised per axis
(`Normaliser`, stored with the weights) and the loss is their mean squared error, minimised with
Adam at lr 1e-3 (mini-batches of 4 in the paper; `train` takes the size).

`PositionPredictorEmbedding` swaps SILO's embedding phi(o) = `info["achieved_goal"]` for the
prediction on a frame rendered every reset and step, so the sub-goal check (`silo.rollout`) and
HER relabelling use what the camera sees; the true xyz stays in `info["true_achieved_goal"]`.
The observation itself is unchanged.

Weights are saved as `model.safetensors` beside `predictor.json` (camera, image size, layer
sizes, normaliser, held-out metrics); `load_predictor` reads both without pickles.
"""

from __future__ import annotations

import copy
import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from silo.arrays import FloatArray, ImageArray, IntArray
from silo.embeddings.dataset import (
    IMAGE_SIZE,
    CameraSpec,
    Frames,
    SceneCamera,
    atomic_write,
    load_frames,
    load_many,
)
from silo.weights_file import load_tensors, tensors_bytes

FORMAT = "silo-position-predictor"
FORMAT_VERSION = 1
LR_SCHEDULES = ("constant", "cosine")
MIN_STD_M = 0.01
"""Floor of the per-axis target std (m): obstacle push never lifts the block (z std ~ 0)."""


class PositionCNN(torch.nn.Module):
    """(B, 3, size, size) float images in [-1, 1] -> (B, 3) standardised xyz (App. B.4)."""

    def __init__(self, size: int = IMAGE_SIZE, channels: int = 64, hidden: int = 128) -> None:
        super().__init__()
        layers: list[torch.nn.Module] = []
        in_ch, side = 3, size
        for _ in range(3):
            layers += [torch.nn.Conv2d(in_ch, channels, kernel_size=3, stride=2), torch.nn.ReLU()]
            in_ch, side = channels, (side - 3) // 2 + 1
        self.conv = torch.nn.Sequential(*layers)
        self.head = torch.nn.Sequential(
            torch.nn.Flatten(),
            torch.nn.Linear(channels * side * side, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, hidden),
            torch.nn.ReLU(),
            torch.nn.Linear(hidden, 3),
        )
        self.size, self.channels, self.hidden = size, channels, hidden

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        xyz: torch.Tensor = self.head(self.conv(images))
        return xyz


def _to_tensor(images: ImageArray) -> torch.Tensor:
    """(N, H, W, 3) uint8 -> (N, 3, H, W) float32 in [-1, 1].

    Centred, not [0, 1]: the frames are mostly the white table, and uncentred inputs left the
    network at the mean-position loss for the first epochs of small runs.
    """
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(127.5).sub_(1.0)


@dataclass(frozen=True)
class Normaliser:
    """Per-axis standardisation of xyz targets: z = (xyz - mean) / std, both (3,) metres."""

    mean: FloatArray
    std: FloatArray

    @classmethod
    def fit(cls, positions: FloatArray) -> Normaliser:
        return cls(positions.mean(axis=0).astype(np.float64), np.maximum(positions.std(axis=0), MIN_STD_M))

    def to_dict(self) -> dict[str, list[float]]:
        return {"mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std]}


@dataclass
class PositionPredictor:
    """A trained `PositionCNN` with what it needs to be used: normaliser, camera, task."""

    model: PositionCNN
    normaliser: Normaliser
    camera: CameraSpec
    task: str
    metrics: dict[str, Any] = field(default_factory=dict)

    @torch.no_grad()
    def predict(self, images: ImageArray, batch_size: int = 256) -> FloatArray:
        """World xyz (m, float64) of the block: (N, 3) for (N, H, W, 3) uint8, (3,) for one frame."""
        single = images.ndim == 3
        batch = images[None] if single else images
        size = self.model.size
        if batch.ndim != 4 or batch.shape[1:] != (size, size, 3) or batch.dtype != np.uint8:
            raise ValueError(
                f"predict: expected (N, {size}, {size}, 3) uint8 images, got {images.shape} {images.dtype}"
            )
        self.model.eval()
        out = [self.model(_to_tensor(batch[i : i + batch_size])).numpy() for i in range(0, len(batch), batch_size)]
        xyz: FloatArray = np.concatenate(out).astype(np.float64) * self.normaliser.std + self.normaliser.mean
        return xyz[0] if single else xyz


# -- training ---------------------------------------------------------------------------------
def split_episodes(episodes: IntArray, holdout: float, seed: int) -> tuple[IntArray, IntArray]:
    """Frame indices (train, held-out), holding out whole rollouts (about `holdout` of them)."""
    ids = np.unique(episodes)
    if len(ids) < 2:
        raise ValueError(f"the held-out split needs frames of at least 2 episodes, got {len(ids)}")
    if not 0.0 < holdout < 1.0:
        raise ValueError(f"holdout must be in (0, 1), got {holdout}")
    num = min(len(ids) - 1, max(1, round(holdout * len(ids))))
    held = np.random.default_rng(seed).permutation(ids)[:num]
    mask = np.isin(episodes, held)
    return np.flatnonzero(~mask), np.flatnonzero(mask)


def error_stats_mm(pred: FloatArray, true: FloatArray) -> dict[str, float]:
    """Mean, median and 90th percentile of the Euclidean error, in millimetres."""
    err = np.linalg.norm(pred - true, axis=1) * 1000.0
    return {"mean_mm": float(err.mean()), "median_mm": float(np.median(err)), "p90_mm": float(np.percentile(err, 90))}


def train(
    data: Frames | str | Path | Sequence[str | Path],
    epochs: int,
    seed: int = 0,
    batch_size: int = 4,
    lr: float = 1e-3,
    holdout: float = 0.2,
    log: Callable[[int, dict[str, float]], None] | None = None,
    init: PositionPredictor | None = None,
    lr_schedule: str = "constant",
    init_data: Frames | None = None,
    init_frames_unknown: bool = False,
) -> PositionPredictor:
    """Fit a `PositionCNN` to `data` (a `Frames`, an `.npz` path or several) for `epochs` passes.

    About `holdout` of the rollouts are held out (whole episodes: consecutive frames are near
    duplicates). `predictor.metrics` holds the held-out error (mean/median/p90 mm), the error of
    always predicting the training mean (`baseline_mean_mm`), sizes and timings;
    `log(epoch, stats)` is called after each epoch with the training loss and held-out mean mm.

    `init` continues training a predictor made by an earlier call on the same data with the same
    `seed` and `holdout` (so the same rollouts stay held out; anything else is a ValueError): its
    weights and normaliser are the start, a fresh Adam the optimiser, and `metrics["updates"]`
    counts its updates too. `lr_schedule` is "constant" (`lr` throughout) or "cosine" (from `lr`
    down to 0 over this call's updates, stepped per mini-batch).

    `init_data`, with `init`, says that `data` are *new* frames: `init_data` must be the frames
    `init` was trained on (checked by their labels digest, or by their size for predictors made
    before the digest existed), and any frame of `data` identical to one of them (same image and
    position) is dropped first (`metrics["dropped_shared_frames"]`), so that `init` saw no frame
    of `data`'s split, held-out or not. Training then continues on the rest of `data` with
    `init`'s normaliser (`metrics["labels_sha256"]` is of that rest; `data_labels_sha256` of all
    of `data`, `dropped_frame_indices` the indices dropped), and
    `metrics["init_split_heldout_mean_mm"]` (also median and p90) scores the result on `init`'s
    own held-out frames as well. Such a predictor can later be continued on the same `data` (as
    `init`), or have `data` named as its frames (as `init_data`): the same frames are dropped again.

    `init_frames_unknown`, with `init` and no `init_data`, also says that `data` are new frames,
    for an `init` whose own frames are not at hand (a released predictor): nothing is dropped or
    checked against them, so the held-out error is honest only if `data` were made apart from
    them (e.g. `silo embeddings collect --policy`); `metrics["init_frames_checked"]` is False.
    """
    if isinstance(data, Frames):
        frames = data
    else:
        frames = load_frames(data) if isinstance(data, (str, Path)) else load_many(list(data))
    if epochs < 1 or batch_size < 1 or lr <= 0.0:
        raise ValueError(f"train: epochs and batch_size must be >= 1 and lr > 0 (got {epochs}, {batch_size}, {lr})")
    if lr_schedule not in LR_SCHEDULES:
        raise ValueError(f"train: lr_schedule must be one of {', '.join(LR_SCHEDULES)} (got {lr_schedule!r})")
    if init_data is not None and init is None:
        raise ValueError("train: init_data names the frames of an init predictor; pass init too")
    if init_frames_unknown and (init is None or init_data is not None):
        raise ValueError("train: init_frames_unknown is for an init predictor given without init_data")
    source_sha256 = _labels_sha256(frames)
    dropped_idx: IntArray = np.zeros(0, dtype=np.int64)
    if init is not None and init_data is None and not init_frames_unknown:
        frames, dropped_idx = _as_trained(init, frames)  # the same file again: the same frames dropped
    if init is not None and init_data is not None:
        init_data = _as_trained(init, init_data)[0]
        frames, dropped_idx = _check_init_new_frames(init, frames, init_data)
    dropped = len(dropped_idx)
    size = frames.images.shape[1]
    train_idx, held_idx = split_episodes(frames.episodes, holdout, seed)
    labels_sha256 = _labels_sha256(frames)
    torch.manual_seed(seed)
    if init is None:
        norm = Normaliser.fit(frames.positions[train_idx].astype(np.float64))
        model, prior_updates = PositionCNN(size), 0
    else:
        if init_data is None and not init_frames_unknown:
            _check_init(init, frames, seed, holdout, labels_sha256, (len(train_idx), len(held_idx)))
        norm, model = init.normaliser, copy.deepcopy(init.model)
        m = init.metrics
        per_epoch = _epoch_updates(int(m["num_train"]), int(m["batch_size"]))
        prior_updates = int(m.get("updates", int(m["epochs"]) * per_epoch))
    predictor = PositionPredictor(model, norm, frames.camera, frames.task)
    targets = torch.from_numpy(((frames.positions - norm.mean) / norm.std).astype(np.float32))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    total_updates = epochs * _epoch_updates(len(train_idx), batch_size)
    sched = (
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=total_updates, eta_min=0.0)
        if lr_schedule == "cosine"
        else None
    )
    gen = torch.Generator().manual_seed(seed)
    held_true = frames.positions[held_idx].astype(np.float64)
    start = time.perf_counter()
    stats: dict[str, float] = {}
    for epoch in range(1, epochs + 1):
        model.train()
        order = train_idx[torch.randperm(len(train_idx), generator=gen).numpy()]
        total, count = 0.0, 0
        for i in range(0, len(order), batch_size):
            idx = np.sort(order[i : i + batch_size])
            loss = torch.nn.functional.mse_loss(model(_to_tensor(frames.images[idx])), targets[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if sched is not None:
                sched.step()
            total, count = total + loss.item() * len(idx), count + len(idx)
        stats = {"train_loss": total / count, **error_stats_mm(predictor.predict(frames.images[held_idx]), held_true)}
        if log is not None:
            log(epoch, stats)
    train_s = time.perf_counter() - start
    init_split: dict[str, Any] = {}
    if init is not None and init_data is not None:
        _, init_held = split_episodes(
            init_data.episodes, float(init.metrics.get("holdout", 0.2)), int(init.metrics["seed"])
        )
        scores = error_stats_mm(
            predictor.predict(init_data.images[init_held]), init_data.positions[init_held].astype(np.float64)
        )
        init_split = {f"init_split_heldout_{k}": v for k, v in scores.items()}
        init_split["init_data_labels_sha256"] = _labels_sha256(init_data)
        init_split["dropped_shared_frames"] = dropped
    baseline = error_stats_mm(np.broadcast_to(norm.mean, held_true.shape), held_true)
    predictor.metrics = {
        "heldout_mean_mm": stats["mean_mm"],
        "heldout_median_mm": stats["median_mm"],
        "heldout_p90_mm": stats["p90_mm"],
        "baseline_mean_mm": baseline["mean_mm"],
        "baseline_median_mm": baseline["median_mm"],
        "train_loss": stats["train_loss"],
        "num_train": len(train_idx),
        "num_heldout": len(held_idx),
        "epochs": epochs,
        "batch_size": batch_size,
        "lr": lr,
        "lr_schedule": lr_schedule,
        "holdout": holdout,
        "updates": prior_updates + total_updates,
        "labels_sha256": labels_sha256,
        "data_labels_sha256": source_sha256,
        "dropped_frame_indices": [int(i) for i in dropped_idx],
        "init_heldout_mean_mm": None if init is None else init.metrics.get("heldout_mean_mm"),
        "init_frames_checked": None if init is None else not init_frames_unknown,
        **init_split,
        "seed": seed,
        "train_s": train_s,
        "epoch_s_per_1000_frames": train_s / epochs / len(train_idx) * 1000.0,
    }
    return predictor


def _epoch_updates(num_train: int, batch_size: int) -> int:
    """Mini-batches in one pass over `num_train` frames (the last one may be short)."""
    return -(-num_train // batch_size)


def _labels_sha256(frames: Frames) -> str:
    """Digest of a data set's labels (positions and rollout ids): tells one frame set from another."""
    digest = hashlib.sha256(np.ascontiguousarray(frames.positions, np.float32).tobytes())
    digest.update(np.ascontiguousarray(frames.episodes, np.int64).tobytes())
    return digest.hexdigest()


def _as_trained(predictor: PositionPredictor, frames: Frames) -> tuple[Frames, IntArray]:
    """`frames` as `predictor` was trained on them, and the indices (into `frames`) left out.

    A predictor continued on new frames with `init_data` may have dropped some of them (identical
    to its init's frames); its metrics then record the digest of the whole set
    (`data_labels_sha256`) and the dropped indices (`dropped_frame_indices`). Given that whole set
    again, this drops the same frames, so the predictor can be continued on it (`init`) or named
    as the frames of a later one's init (`init_data`). Any other `frames` come back as they are
    (the callers' digest checks then accept or refuse them)."""
    m = predictor.metrics
    idx = np.asarray(m.get("dropped_frame_indices", []), dtype=np.int64)
    none = np.zeros(0, dtype=np.int64)
    if len(idx) == 0 or m.get("data_labels_sha256") != _labels_sha256(frames):
        return frames, none
    if idx.min() < 0 or idx.max() >= len(frames):
        raise ValueError(f"predictor metrics: dropped_frame_indices out of range for {len(frames)} frames")
    keep = np.ones(len(frames), dtype=bool)
    keep[idx] = False
    kept = Frames(frames.images[keep], frames.positions[keep], frames.episodes[keep], frames.task, frames.camera)
    return kept, idx


def _check_init(
    init: PositionPredictor, frames: Frames, seed: int, holdout: float, labels_sha256: str, sizes: tuple[int, int]
) -> None:
    """Raise ValueError unless `init` was trained on these frames' split (same labels, seed, sizes, camera).

    `labels_sha256` is `_labels_sha256(frames)`; `sizes` the split's (train, held-out) frame counts.
    """
    m = init.metrics
    init_holdout = m.get("holdout", 0.2)  # older predictors' metrics.json omit it: the default
    problems = []
    if init.task != frames.task:
        problems.append(f"task {init.task!r} vs the data's {frames.task!r}")
    if init.camera != frames.camera:
        problems.append("its camera differs from the data's")
    if init.model.size != frames.images.shape[1]:
        problems.append(f"image size {init.model.size} vs the data's {frames.images.shape[1]}")
    if m.get("seed") != seed or init_holdout != holdout:
        problems.append(f"split seed/holdout {m.get('seed')}/{init_holdout} vs {seed}/{holdout}")
    if m.get("labels_sha256", labels_sha256) != labels_sha256:  # older predictors lack it: sizes only
        problems.append("it was trained on other frames (labels_sha256 differs)")
    if (m.get("num_train"), m.get("num_heldout")) != sizes:
        problems.append(f"train/held-out sizes {m.get('num_train')}/{m.get('num_heldout')} vs {sizes[0]}/{sizes[1]}")
    if problems:
        raise ValueError(
            "train: --init must be a predictor trained on the same frames, seed and holdout "
            f"(else its training frames could be in this held-out set): {'; '.join(problems)}"
        )


def _frame_digests(frames: Frames) -> list[bytes]:
    """One digest per frame, of its image and position bytes: equal digests, the same frame.

    (Positions alone repeat: every Pick-and-place rollout starts with the block at one spot.)"""
    positions = np.ascontiguousarray(frames.positions, np.float32)
    return [
        hashlib.blake2b(image.tobytes() + pos.tobytes(), digest_size=16).digest()
        for image, pos in zip(frames.images, positions, strict=True)
    ]


def _check_init_new_frames(init: PositionPredictor, frames: Frames, init_data: Frames) -> tuple[Frames, IntArray]:
    """`frames` less any frame also in `init_data`, and the indices (into `frames`) dropped.

    Raise ValueError unless `init_data` is what `init` was trained on, of the same task and camera
    as `frames`, and `frames` keeps some frames of at least 2 rollouts once those are dropped.
    Identical frames do occur in separate collections: a rollout's first frame after two
    saturated waypoint steps from the same reset state."""
    m = init.metrics
    problems = []
    if init.task != frames.task or init_data.task != frames.task:
        problems.append(f"tasks {init.task!r} (predictor), {init_data.task!r} (its frames), {frames.task!r} (data)")
    if init.camera != frames.camera or init_data.camera != frames.camera:
        problems.append("the cameras of the predictor, its frames and the data are not all the same")
    if init.model.size != frames.images.shape[1]:
        problems.append(f"image size {init.model.size} vs the data's {frames.images.shape[1]}")
    if "labels_sha256" in m:
        if m["labels_sha256"] != _labels_sha256(init_data):
            problems.append("the init frames given are not the ones it was trained on (labels_sha256 differs)")
    elif int(m.get("num_train", -1)) + int(m.get("num_heldout", -1)) != len(init_data):
        problems.append(
            f"the init frames given ({len(init_data)}) are not as many as it was trained and scored on "
            f"({m.get('num_train')} + {m.get('num_heldout')})"
        )
    if "seed" not in m:
        problems.append("its metrics hold no split seed")
    seen = set(_frame_digests(init_data))
    keep = np.array([d not in seen for d in _frame_digests(frames)], dtype=bool)
    if len(np.unique(frames.episodes[keep])) < 2:
        problems.append(f"{int((~keep).sum())} of the data's {len(frames)} frames are also in the init's frames")
    if problems:
        raise ValueError(
            "train: with init frames, --data must be new frames of the same task and camera, and the init "
            f"frames those the predictor was trained on: {'; '.join(problems)}"
        )
    if keep.all():
        return frames, np.zeros(0, dtype=np.int64)
    kept = Frames(frames.images[keep], frames.positions[keep], frames.episodes[keep], frames.task, frames.camera)
    return kept, np.flatnonzero(~keep).astype(np.int64)


# -- files ------------------------------------------------------------------------------------
WEIGHTS_FILE = "model.safetensors"
META_FILE = "predictor.json"


def save_predictor(predictor: PositionPredictor, out_dir: str | Path) -> None:
    """Write `out_dir/model.safetensors` and `out_dir/predictor.json`, each atomically."""
    out = Path(out_dir)
    state = {k: v.detach().contiguous() for k, v in predictor.model.state_dict().items()}
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "task": predictor.task,
        "camera": json.loads(predictor.camera.to_json()),
        "image_size": predictor.model.size,
        "channels": predictor.model.channels,
        "hidden": predictor.model.hidden,
        "normaliser": predictor.normaliser.to_dict(),
        "metrics": predictor.metrics,
    }
    atomic_write(out / WEIGHTS_FILE, lambda f: f.write(tensors_bytes(state)))
    atomic_write(out / META_FILE, lambda f: f.write((json.dumps(meta, indent=2) + "\n").encode()))


def load_predictor(path: str | Path) -> PositionPredictor:
    """Read a folder written by `save_predictor` (or its predictor.json / model.safetensors)."""
    folder = Path(path)
    if folder.is_file():
        folder = folder.parent
    meta_path, weights_path = folder / META_FILE, folder / WEIGHTS_FILE
    for p in (meta_path, weights_path):
        if not p.is_file():
            raise FileNotFoundError(f"{p}: no such file (expected a folder written by `silo embeddings train`)")
    try:
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
            raise ValueError(f"format {meta.get('format')!r} version {meta.get('version')!r}")
        model = PositionCNN(int(meta["image_size"]), int(meta["channels"]), int(meta["hidden"]))
        mean, std = (np.asarray(meta["normaliser"][k], dtype=np.float64) for k in ("mean", "std"))
        if mean.shape != (3,) or std.shape != (3,) or not np.all(std > 0) or not np.all(np.isfinite(mean)):
            raise ValueError("normaliser must hold a finite (3,) mean and a positive (3,) std")
        camera = CameraSpec.from_json(json.dumps(meta["camera"]))
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"{meta_path}: not a position predictor description ({exc})") from exc
    state = load_tensors(weights_path)  # WeightsFileError (a ValueError) for a corrupt file
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, OSError, ValueError) as exc:
        raise ValueError(f"{weights_path}: weights do not fit the network in {meta_path.name} ({exc})") from exc
    return PositionPredictor(model, Normaliser(mean, std), camera, str(meta["task"]), dict(meta.get("metrics", {})))


# -- the embedding ----------------------------------------------------------------------------
class PositionPredictorEmbedding(gym.Wrapper[FloatArray, FloatArray, FloatArray, FloatArray]):
    """Replace `info["achieved_goal"]` by the predicted block xyz (m) on every reset and step.

    The wrapped env must be a robosuite-backed task (`env.unwrapped.scene`) of the predictor's
    task; each frame is rendered from the predictor's camera. `info["true_achieved_goal"]` keeps
    the simulator's xyz, and `last_frame` the (H, W, 3) uint8 frame the prediction came from.
    """

    def __init__(self, env: gym.Env[FloatArray, FloatArray], predictor: PositionPredictor) -> None:
        super().__init__(env)
        task = env.unwrapped
        scene = getattr(task, "scene", None)
        if scene is None:
            raise ValueError(f"position-predictor embedding: {type(task).__name__} has no robosuite scene to render")
        task_id = getattr(task, "task_id", "")
        if predictor.task and task_id != predictor.task:
            raise ValueError(f"position-predictor embedding: trained on {predictor.task!r}, env is {task_id!r}")
        self.predictor = predictor
        self.camera = SceneCamera(scene, predictor.camera, predictor.model.size)
        self.last_frame: ImageArray | None = None
        self.record = False
        """When True, every frame of an episode and its true xyz are kept (`take_episode`)."""
        self._frames: list[ImageArray] = []
        self._truth: list[FloatArray] = []

    @property
    def max_episode_steps(self) -> int:
        return int(getattr(self.env, "max_episode_steps"))  # noqa: B009

    def take_episode(self) -> tuple[ImageArray, FloatArray]:
        """The frames (T+1, H, W, 3) uint8 and true xyz (T+1, 3) of the episode since the last
        reset while `record` was on, one per `info["achieved_goal"]` the episode produced; the
        record is then emptied. Raises ValueError when nothing was recorded."""
        if not self._frames:
            raise ValueError("take_episode: no frames recorded (set `record` before the episode's reset)")
        frames, truth = np.stack(self._frames), np.stack(self._truth)
        self._frames, self._truth = [], []
        return frames, truth

    def _embed(self, info: dict[str, Any], reset: bool = False) -> dict[str, Any]:
        self.last_frame = self.camera.render()
        if reset:
            self._frames, self._truth = [], []
        if self.record:
            self._frames.append(self.last_frame)
            self._truth.append(np.asarray(info["achieved_goal"], dtype=np.float64).copy())
        info = dict(info)
        info["true_achieved_goal"] = info["achieved_goal"]
        info["achieved_goal"] = self.predictor.predict(self.last_frame)
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[FloatArray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        return obs, self._embed(info, reset=True)

    def step(self, action: FloatArray) -> tuple[FloatArray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward), terminated, truncated, self._embed(info)

    def close(self) -> None:
        self.camera.close()
        super().close()


def heldout_error_line(metrics: dict[str, Any]) -> str:
    """One human line of a predictor's held-out error (used by the CLI)."""
    return (
        f"held-out error: mean {metrics['heldout_mean_mm']:.1f} mm, median {metrics['heldout_median_mm']:.1f} mm, "
        f"p90 {metrics['heldout_p90_mm']:.1f} mm (predicting the mean position: {metrics['baseline_mean_mm']:.1f} mm; "
        f"{metrics['num_train']} train / {metrics['num_heldout']} held-out frames)"
    )
