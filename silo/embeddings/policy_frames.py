"""Frames of the block as trained policies move it: the position predictor's in-the-loop data.

`silo embeddings collect` places blocks wherever the sub-goal check *could* meet them; a policy
in the loop meets a narrower and different set (on Pick-and-place: the block resting where the
gripper closes on it, then held and lifted in the fingers; see docs/analysis.md).
`collect_from_policies` renders that set: it runs Algorithm 1's rollout (`silo.rollout.rollout`)
of one or more trained checkpoints over demonstrations, *exploring* as in training (the
low-level policy's actions sampled, the learned meta epsilon-greedy with `meta_epsilon`), with
sub-goals checked on the true block position, and renders the predictor camera at every reset
and after every `STEPS_PER_FRAME` control steps. Each rollout's frames share an episode id, so
`silo embeddings train` holds whole rollouts out; the file format is `dataset.save_frames`'s.

Env seeds are drawn from [0, `silo.evaluate.EVAL_SEED_BASE`): no rollout starts from one of the
held-out evaluation's start states. Checkpoints take turns, one rollout each.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from silo.arrays import FloatArray, ImageArray
from silo.embeddings.dataset import IMAGE_SIZE, STEPS_PER_FRAME, CameraSpec, Frames, SceneCamera, save_frames

__all__ = ["collect_from_policies"]


class _Recorder(gym.Wrapper[FloatArray, FloatArray, FloatArray, FloatArray]):
    """Renders the camera at reset and every `STEPS_PER_FRAME` steps while `want` frames are still due."""

    def __init__(self, env: Any, camera: CameraSpec | None) -> None:
        super().__init__(env)
        self.camera = SceneCamera(env.unwrapped.scene, camera, IMAGE_SIZE)
        self.images: list[ImageArray] = []
        self.positions: list[FloatArray] = []
        self.episodes: list[int] = []
        self.episode = -1
        self.want = 0
        self._steps = 0
        self._scene = env.unwrapped.scene

    @property
    def max_episode_steps(self) -> int:
        return int(getattr(self.env, "max_episode_steps"))  # noqa: B009

    def _see(self) -> None:
        if len(self.images) >= self.want:
            return
        self.images.append(self.camera.render())
        self.positions.append(np.array(self.camera.data.xpos[self._scene.block_body_id], dtype=np.float32))
        self.episodes.append(self.episode)

    def reset(self, **kw: Any) -> Any:
        out = self.env.reset(**kw)
        self.episode += 1
        self._steps = 0
        self._see()
        return out

    def step(self, action: FloatArray) -> Any:
        out = self.env.step(action)
        self._steps += 1
        if self._steps % STEPS_PER_FRAME == 0:
            self._see()
        return out

    def close(self) -> None:
        self.camera.close()
        super().close()


def collect_from_policies(
    checkpoints: Sequence[str | Path],
    demos_path: str | Path,
    num_frames: int,
    seed: int,
    out_path: str | Path | None = None,
    camera: CameraSpec | None = None,
    progress: Callable[[int, int], None] | None = None,
    meta_epsilon: float = 0.1,
) -> Frames:
    """Render `num_frames` frames of the checkpoints' exploring rollouts over `demos_path`.

    Every checkpoint must be of one task; the demonstrations (a `silo demos` file, normally the
    *train* split) of that task. Demonstrations are taken in a random order (seeded), cycling.
    Deterministic for a given seed on a given machine. `progress(done, total)` is called after
    every rollout. Raises ValueError (naming the checkpoint or file) on a mismatch or a bad value.
    """
    import torch

    from silo.agent import SiloAgent
    from silo.checkpoint import load_weights, read_config, resolve_checkpoint
    from silo.demos.format import load_demos
    from silo.envs import make_task
    from silo.evaluate import EVAL_SEED_BASE
    from silo.rollout import rollout
    from silo.subgoals import demo_subgoals

    if num_frames < 2:
        raise ValueError(f"collect: num_frames must be >= 2, got {num_frames}")
    if not 0.0 <= meta_epsilon <= 1.0:
        raise ValueError(f"collect: meta_epsilon must be in [0, 1], got {meta_epsilon}")
    if not checkpoints:
        raise ValueError("collect: give at least one policy checkpoint")
    paths = [resolve_checkpoint(Path(c)) for c in checkpoints]
    cfgs = [read_config(p) for p in paths]
    task = cfgs[0].task
    for c, cfg in zip(checkpoints, cfgs, strict=True):
        if cfg.task != task:
            raise ValueError(f"collect: {c} is a {cfg.task!r} policy, {checkpoints[0]} a {task!r} one")
    demos = load_demos(demos_path)
    if not demos:
        raise ValueError(f"{demos_path}: holds no demonstrations")
    goals = [demo_subgoals(task, d.frames) for d in demos]

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env = _Recorder(make_task(task), camera)
    try:
        agents = []
        for p, cfg in zip(paths, cfgs, strict=True):
            agent = SiloAgent.for_env(cfg, env.env)
            load_weights(agent, p)
            if hasattr(agent.meta, "epsilon"):
                agent.meta.epsilon = meta_epsilon
            agents.append((agent, cfg))
        order = rng.permutation(len(goals))
        turn = 0
        while len(env.images) < num_frames:
            env.want = num_frames
            agent, cfg = agents[turn % len(agents)]
            demo = goals[int(order[turn % len(order)])]
            rollout(
                env,
                demo,
                agent.meta,
                agent.low,
                window_size=cfg.meta_window,
                threshold_m=cfg.threshold_m,
                greedy=False,
                rng=rng,
                seed=int(rng.integers(EVAL_SEED_BASE)),
            )
            turn += 1
            if progress is not None:
                progress(len(env.images), num_frames)
        spec = env.camera.spec
    finally:
        env.close()
    ep = np.asarray(env.episodes, dtype=np.int32)
    frames = Frames(np.stack(env.images), np.stack(env.positions), ep, task, spec)
    if out_path is not None:
        save_frames(frames, out_path)
    return frames
