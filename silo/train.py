"""The local, single-process SILO runner: the readable reference the distributed one matches.

Loop: pick a training demonstration, run Algorithm 1 (`rollout`), store the episode, do
`updates_per_episode` gradient steps of each learner; evaluate on held-out demonstrations
every `eval_every` env steps and checkpoint every `checkpoint_every` steps and at the end.
With `time_budget_s` the loop also stops when the final evaluation would no longer fit before
the deadline (`silo.time_budget`), then evaluates and checkpoints as at `steps`.
`--resume` restores the last checkpoint (weights, optimisers, replays, RNGs, counters) and
continues exactly as an uninterrupted run would.

Ctrl-C or SIGTERM (a job scheduler, `docker stop`, `kill`) stops the run at the end of the
current episode and its updates, checkpoints there and raises `TrainingInterrupted`, so
`--resume` goes on as if nothing had happened; a second signal, or one during the final
evaluation, aborts at once (the last checkpoint stays).
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from silo.agent import SiloAgent
from silo.arrays import FloatArray
from silo.checkpoint import EMBEDDING_DIR, init_from_weights, load_checkpoint, save_checkpoint
from silo.config import TrainConfig
from silo.embeddings import wrap_env
from silo.envs import make_task
from silo.evaluate import evaluate
from silo.metrics_csv import EVAL_FIGURES, LOCAL_CSV_FIELDS, append_row, eval_row, train_figures
from silo.private_files import make_private_dir
from silo.rollout import rollout
from silo.time_budget import UNBOUNDED_STEPS, Deadline

if TYPE_CHECKING:
    from silo.embeddings.refresh import PredictorRefresher


class MetricsLog:
    """Namespaced scalars to TensorBoard and to `metrics.csv` (one row per evaluation)."""

    def __init__(self, out: Path) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.tb = SummaryWriter(str(out / "tb"))
        self.csv_path = out / "metrics.csv"

    def scalars(self, step: int, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.tb.add_scalar(k, v, step)

    def row(self, values: dict[str, Any]) -> None:
        append_row(self.csv_path, values, LOCAL_CSV_FIELDS)

    def close(self) -> None:
        self.tb.close()


class TrainingInterrupted(KeyboardInterrupt):
    """A run stopped by a signal after checkpointing at an episode boundary."""


class _StopRequest:
    """SIGINT / SIGTERM handlers for the duration of a run (main thread only).

    The first signal sets `requested` (the loop checkpoints and stops at the episode's end); a
    second raises KeyboardInterrupt on the spot. The previous handlers are put back on exit.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested: str | None = None
        self._saved: dict[int, Any] = {}

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name
        print(f"{self.requested}: stopping after this episode (again to abort)", file=sys.stderr, flush=True)

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._saved[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._saved.items():
            signal.signal(sig, handler)


def _refresher(cfg: TrainConfig, env: Any) -> PredictorRefresher | None:
    """A `PredictorRefresher` recording `env`'s training frames, or None when not refreshing."""
    if cfg.embedding_refresh_every == 0:
        return None
    from silo.embeddings.refresh import PredictorRefresher, RefreshSettings

    if not hasattr(env, "take_episode"):
        raise ValueError("embedding_refresh_every: the env has no position-predictor embedding to refresh")
    settings = RefreshSettings(
        cfg.embedding_refresh_frames,
        cfg.embedding_refresh_samples,
        cfg.embedding_refresh_batch,
        cfg.embedding_refresh_lr,
        cfg.threshold_m,
    )
    return PredictorRefresher(env.predictor, settings)


def _log_refresh(out: Path, log: MetricsLog, env_steps: int, stats: dict[str, float]) -> None:
    """One row of `embedding_refresh.csv` and `embedding/...` TensorBoard scalars per refresh."""
    append_row(out / "embedding_refresh.csv", {"env_steps": env_steps, **{k: round(v, 5) for k, v in stats.items()}})
    log.scalars(env_steps, {f"embedding/{k}": float(v) for k, v in stats.items()})


def train(
    cfg: TrainConfig,
    out: Path,
    resume: bool = False,
    progress: bool = True,
    env: Any = None,
    train_demos: list[FloatArray] | None = None,
    eval_demos: list[FloatArray] | None = None,
) -> dict[str, Any]:
    """Train until `cfg.steps` env steps or `cfg.time_budget_s`; returns the final held-out
    evaluation (with "stopped_by": "steps" or "time_budget", and "wall_s").

    `env` and the demo position arrays default to `cfg.task` and the config's demo files; tests
    pass a fake env and fake demos instead. Raises `TrainingInterrupted` (a KeyboardInterrupt)
    after checkpointing when SIGINT / SIGTERM asks the run to stop.
    """
    t_entry = time.monotonic()
    torch.set_num_threads(cfg.torch_threads)
    if train_demos is None or eval_demos is None:
        from silo.demos.format import load_demos
        from silo.subgoals import demo_subgoals

        train_demos = train_demos or [demo_subgoals(cfg.task, d.frames) for d in load_demos(cfg.train_demos, cfg.task)]
        eval_demos = eval_demos or [demo_subgoals(cfg.task, d.frames) for d in load_demos(cfg.eval_demos, cfg.task)]
    env = wrap_env(make_task(cfg.task), cfg) if env is None else env
    make_private_dir(out)
    agent = SiloAgent.for_env(cfg, env)
    ckpt = out / "checkpoint"
    if resume:
        load_checkpoint(agent, ckpt)
    elif ckpt.exists():
        raise FileExistsError(f"{out} already holds a run; pass --resume to continue it or pick another --out")
    elif cfg.init_weights:
        init_from_weights(agent, cfg.init_weights)
    (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    refresher = _refresher(cfg, env)
    if resume and refresher is not None:
        refresher.load(ckpt / EMBEDDING_DIR)
    extra_dirs: dict[str, Callable[[Path], None]] | None = (
        None if refresher is None else {EMBEDDING_DIR: refresher.save}
    )
    log = MetricsLog(out)
    recent: deque[tuple[int, int, bool]] = deque(maxlen=50)
    next_eval = (agent.env_steps // cfg.eval_every + 1) * cfg.eval_every
    next_ckpt = (agent.env_steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    every = cfg.embedding_refresh_every
    next_refresh = (agent.env_steps // every + 1) * every if every else 0
    total = None if cfg.steps >= UNBOUNDED_STEPS else cfg.steps
    bar = tqdm(total=total, initial=agent.env_steps, disable=not progress, unit="step", smoothing=0.05)
    start, start_steps = time.monotonic(), agent.env_steps
    stats: dict[str, float] = {}
    deadline = Deadline(t_entry + cfg.time_budget_s, len(eval_demos)) if cfg.time_budget_s else None
    eval_timed = False  # the deadline's cost figure: training rollouts until an evaluation is timed
    eval_s = 0.0

    def run_eval(num: int) -> dict[str, Any]:
        nonlocal eval_timed, eval_s
        t_eval = time.monotonic()
        result = evaluate(
            env,
            eval_demos[:num],
            agent.meta,
            agent.low,
            window_size=cfg.meta_window,
            threshold_m=cfg.threshold_m,
            seed=cfg.seed,
        )
        took = time.monotonic() - t_eval
        eval_s += took
        if deadline is not None:
            deadline.note_eval(took, num)
            eval_timed = True
        rate = (agent.env_steps - start_steps) / max(time.monotonic() - start, 1e-9)
        counters = {
            "env_steps": agent.env_steps,
            "episodes": agent.episodes,
            "updates": agent.updates,
            "wall_s": round(time.monotonic() - start, 1),
            "steps_per_s": round(rate, 1),
        }
        log.row(eval_row(counters, result, train_figures(recent), stats, eval_demos=num, eval_s=round(eval_s, 2)))
        log.scalars(agent.env_steps, {f"eval/{k}": float(result[k]) for k in EVAL_FIGURES})
        return result

    with _StopRequest() as stop:  # a signal ends the loop at an episode boundary
        while agent.env_steps < cfg.steps and stop.requested is None:
            if deadline is not None and deadline.reached():
                break
            demo = train_demos[int(agent.rng.integers(len(train_demos)))]
            if refresher is not None:
                env.record = True  # this episode's frames (not the evaluations') train the predictor
            t_rollout = time.monotonic()
            res = rollout(
                env,
                demo,
                agent.meta,
                agent.low,
                window_size=cfg.meta_window,
                threshold_m=cfg.threshold_m,
                greedy=False,
                rng=agent.rng,
                seed=int(agent.rng.integers(2**31)),
                random_actions=agent.exploring(),
            )
            if deadline is not None and not eval_timed:
                deadline.note_eval(time.monotonic() - t_rollout, 1)
            slot = agent.observe(res)
            if refresher is not None:
                env.record = False
                refresher.add(agent.low_replay.inserted - 1, slot, *env.take_episode())
                if agent.env_steps >= next_refresh:
                    next_refresh += every
                    _log_refresh(out, log, agent.env_steps, refresher.refresh(agent.low_replay, agent.rng))
            recent.append((len(res.chosen), res.subgoals_reached, res.success))
            if agent.ready():
                stats = agent.update()
            bar.update(res.env_steps)
            if agent.episodes % 10 == 0:
                sub = np.mean([r[1] / max(r[0], 1) for r in recent])
                bar.set_postfix(sub_ok=f"{sub:.2f}", ok=f"{np.mean([r[2] for r in recent]):.2f}")
                log.scalars(
                    agent.env_steps,
                    {**stats, "rollout/subgoal_success": float(sub), "rollout/episodes": agent.episodes},
                )
            if agent.env_steps >= next_eval:
                next_eval += cfg.eval_every
                run_eval(cfg.eval_num)
            if agent.env_steps >= next_ckpt:
                next_ckpt += cfg.checkpoint_every
                save_checkpoint(agent, ckpt, extra_dirs=extra_dirs)
    bar.close()
    try:
        if stop.requested is not None and agent.env_steps < cfg.steps:  # stopped by a signal
            save_checkpoint(agent, ckpt, extra_dirs=extra_dirs)
            raise TrainingInterrupted(
                f"{stop.requested}: checkpointed at {agent.env_steps} env steps in {ckpt}; "
                f"continue with `silo train --out {out} --resume`"
            )
        final = run_eval(len(eval_demos))
        save_checkpoint(agent, ckpt, extra_dirs=extra_dirs)
        final["stopped_by"] = "steps" if agent.env_steps >= cfg.steps else "time_budget"
        final["time_budget_s"] = cfg.time_budget_s
        final["wall_s"] = round(time.monotonic() - t_entry, 1)
        (out / "final_eval.json").write_text(json.dumps(final, indent=2))
    finally:
        agent.close()
        log.close()
        env.close()
    return final
