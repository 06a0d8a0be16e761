"""`silo eval`: load a checkpoint (full or release) and evaluate it on held-out demonstrations."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from silo.agent import SiloAgent
from silo.checkpoint import EMBEDDING_DIR, load_weights, read_config, resolve_checkpoint
from silo.config import TrainConfig
from silo.demos.format import frames_digest, load_demos
from silo.embeddings import wrap_env
from silo.envs import make_task
from silo.evaluate import evaluate
from silo.subgoals import demo_subgoals


def checkpoint_config(checkpoint: Path, meta_window: int | None = None) -> tuple[Path, TrainConfig]:
    """The resolved checkpoint folder and its config; `meta_window` (frames, 1-50, validated by the
    config) replaces the window the meta picks from (Eq. 1): Q(o_t, o_g) does not depend on it, so
    a policy trained with one window can be checked with another."""
    path = resolve_checkpoint(checkpoint)
    cfg = read_config(path)
    if meta_window is not None:
        cfg = dataclasses.replace(cfg, meta_window=meta_window)
    return path, cfg


def run_eval(
    checkpoint: Path,
    demos: str | None,
    num: int | None,
    keep_paths: bool = False,
    embedding: tuple[str, str] | None = None,
    meta_window: int | None = None,
) -> dict[str, Any]:
    """Greedy held-out evaluation of a checkpoint; `embedding` = (name, weights) overrides the
    run's sub-goal embedding (e.g. a state-trained policy checked with predicted positions);
    `meta_window` overrides the meta's window (`checkpoint_config`)."""
    path, cfg = checkpoint_config(checkpoint, meta_window)
    if embedding is not None:
        # checked on another embedding: the run's predictor refresh does not apply to it
        cfg = dataclasses.replace(
            cfg, embedding=embedding[0], embedding_weights=embedding[1], embedding_refresh_every=0
        )
    elif cfg.embedding_refresh_every > 0:  # the predictor as refreshed up to this checkpoint
        refreshed = path / EMBEDDING_DIR
        if not (refreshed / "predictor.json").is_file():
            raise FileNotFoundError(
                f"{path}: the run refreshed its position predictor but {refreshed} holds none "
                "(pass --embedding / --embedding-weights to check it on another)"
            )
        cfg = dataclasses.replace(cfg, embedding_weights=str(refreshed))
    torch.set_num_threads(cfg.torch_threads)
    demos_file = demos or cfg.eval_demos
    demo_list = load_demos(demos_file)
    if num is not None:
        if num <= 0:
            raise ValueError(f"--num must be > 0 (got {num})")
        demo_list = demo_list[:num]
    env = wrap_env(make_task(cfg.task), cfg)
    try:
        agent = SiloAgent.for_env(cfg, env)
        load_weights(agent, path)
        result = evaluate(
            env,
            [demo_subgoals(cfg.task, d.frames) for d in demo_list],
            agent.meta,
            agent.low,
            window_size=cfg.meta_window,
            threshold_m=cfg.threshold_m,
            seed=cfg.seed,
            keep_paths=keep_paths,
        )
    finally:
        env.close()
    result.update(
        task=cfg.task,
        meta=cfg.meta,
        checkpoint=str(checkpoint),
        demos=str(demos_file),
        demos_frames_sha256=frames_digest(demo_list),
        embedding=cfg.embedding,  # what the sub-goal checks were made on
        embedding_weights=cfg.embedding_weights or None,
        meta_window=cfg.meta_window,
    )
    return result
