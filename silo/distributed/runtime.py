"""Pieces every distributed SILO process shares: env and demo loading, control tensors, ports.

Control tensors: the learner is the one source of the exploration schedule. Every weights
version it publishes carries, besides the `low.actor.*` / `meta.q.*` inference weights, three
scalar tensors under the `control.` prefix (ignored by `SiloAgent.load_weights`, which only
reads `low.` / `meta.` keys):

- `control.epsilon` (float32): the meta policy's epsilon, `SiloAgent.epsilon()` on the learner
  (a function of the episodes the learner has mirrored);
- `control.random_actions` (uint8, 0/1): 1 while `SiloAgent.exploring()` on the learner, i.e.
  while it has mirrored fewer than `random_action_episodes` episodes: actors then act with
  uniformly random low-level actions, as the first episodes of the local runner do;
- `control.episodes` (int64): the learner's mirrored episode count at publish time.

Nothing here pickles: demos are read from HDF5 (`silo.demos.format`) or from `.npz` files with
`allow_pickle=False`, and environments are built from an importable "module:callable" name.
"""

from __future__ import annotations

import importlib
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from silo.arrays import FloatArray

CONTROL_PREFIX = "control."
"""Key prefix of the control tensors inside a published weights dict."""


@dataclass(frozen=True)
class ControlState:
    """The exploration schedule an actor follows, as last published by the learner."""

    epsilon: float = 1.0
    random_actions: bool = True
    episodes: int = 0


def control_tensors(epsilon: float, random_actions: bool, episodes: int) -> dict[str, torch.Tensor]:
    """The `control.*` scalars to add to `SiloAgent.inference_weights()` before publishing."""
    return {
        f"{CONTROL_PREFIX}epsilon": torch.tensor(float(epsilon), dtype=torch.float32),
        f"{CONTROL_PREFIX}random_actions": torch.tensor(int(bool(random_actions)), dtype=torch.uint8),
        f"{CONTROL_PREFIX}episodes": torch.tensor(int(episodes), dtype=torch.int64),
    }


def read_control(weights: dict[str, torch.Tensor], default: ControlState | None = None) -> ControlState:
    """The `ControlState` carried by a weights dict (fields missing from it keep `default`'s values)."""
    base = default or ControlState()
    eps = weights.get(f"{CONTROL_PREFIX}epsilon")
    rnd = weights.get(f"{CONTROL_PREFIX}random_actions")
    eps_n = weights.get(f"{CONTROL_PREFIX}episodes")
    return ControlState(
        epsilon=float(eps.item()) if eps is not None else base.epsilon,
        random_actions=bool(int(rnd.item())) if rnd is not None else base.random_actions,
        episodes=int(eps_n.item()) if eps_n is not None else base.episodes,
    )


def build_env(task: str, env_factory: str | None = None) -> Any:
    """The env of `task` (`silo.envs.make_task`), or `env_factory()` when given.

    `env_factory` is an importable "package.module:callable" (e.g.
    "silo.testing.fakes:PointReachEnv" in tests) called with no arguments; it must return an env
    with the Gymnasium API, `info["achieved_goal"]` and a `max_episode_steps` attribute.
    """
    if env_factory:
        module, _, attr = env_factory.partition(":")
        if not module or not attr:
            raise ValueError(f"env_factory must look like 'package.module:callable', got {env_factory!r}")
        fn = getattr(importlib.import_module(module), attr)
        return fn()
    from silo.envs import make_task

    return make_task(task)


_DEMO_KEY = re.compile(r"^demo_(\d+)$")


def load_demo_positions(path: str | Path, task: str | None = None) -> list[FloatArray]:
    """Demonstration sub-goal arrays ((T_i, 3) float32 object xyz in metres, or the task's own
    embedding (`silo.subgoals.demo_subgoals`) when `task` is given) from a demo file.

    `.npz` files (`save_demo_positions`) hold arrays `demo_0`, `demo_1`, ... read with
    `allow_pickle=False`; anything else is read with `silo.demos.format.load_demos` (the HDF5
    files made by `silo demos generate`); given `task`, a file of another task, or one whose
    embedding is not (T, the task's goal_dim), is refused. Raises FileNotFoundError / ValueError
    (`DemoFileError`) naming the file.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"demonstration file {p} not found (make it with `silo demos generate`)")
    if p.suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            keys = sorted((k for k in z.files if _DEMO_KEY.match(k)), key=lambda k: int(k[5:]))
            demos = [np.asarray(z[k], dtype=np.float32) for k in keys]
    else:
        from silo.demos.format import load_demos
        from silo.subgoals import demo_subgoals
        from silo.tasks import task_spec

        demos = [
            demo_subgoals(task, d.frames) if task else np.asarray(d.positions, dtype=np.float32)
            for d in load_demos(str(p), task or None)
        ]
        if task:
            goal_dim = task_spec(task).goal_dim
            for i, d in enumerate(demos):
                if d.ndim != 2 or d.shape[1] != goal_dim:
                    want = f"task {task!r} wants (T, {goal_dim})"
                    raise ValueError(f"{p}: demonstration {i} embeds to shape {d.shape}, {want}")
    if not demos:
        raise ValueError(f"{p}: no demonstrations")
    for i, d in enumerate(demos):
        if d.ndim != 2 or d.shape[0] < 1 or not np.all(np.isfinite(d)):
            raise ValueError(f"{p}: demonstration {i} has shape {d.shape} or non-finite values")
    return demos


def save_demo_positions(path: str | Path, demos: Sequence[FloatArray]) -> Path:
    """Write position arrays as an `.npz` readable by `load_demo_positions` (tests, benchmarks)."""
    p = Path(path)
    if p.suffix != ".npz":
        raise ValueError(f"{p}: demo position files must end in .npz")
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez(p, **{f"demo_{i}": np.asarray(d, dtype=np.float32) for i, d in enumerate(demos)})
    return p


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free on `host` a moment ago (the usual race applies)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def reachable_host(bind_host: str, advertise_host: str | None = None) -> str:
    """The address others should use for a server bound to `bind_host`.

    `advertise_host` when given; a wildcard bind ("0.0.0.0", "::", "") gives this node's IP
    (Ray's view of it inside Ray, else the host name's address); anything else is returned as is.
    """
    if advertise_host:
        return advertise_host
    if bind_host not in ("0.0.0.0", "::", "", "[::]"):
        return bind_host
    try:
        import ray

        if ray.is_initialized():
            return str(ray.util.get_node_ip_address())
    except Exception:
        pass
    try:
        return socket.gethostbyname(socket.gethostname())
    except OSError:
        return "127.0.0.1"


def env_dims(env: Any) -> tuple[int, int, int]:
    """(obs_dim, act_dim, max_episode_steps) of an env, the `SiloAgent` constructor's numbers."""
    return int(env.observation_space.shape[0]), int(env.action_space.shape[0]), int(env.max_episode_steps)


def episode_outcome(meta: Sequence[Any]) -> tuple[int, int, bool]:
    """(sub-goals chosen, sub-goals reached, success) of one episode from its meta transitions.

    A transition's reward is 1 when its sub-goal was reached; the episode succeeded when the last
    one was reached and no frame is left after it (empty next window), as `RolloutResult.success`.
    """
    if not meta:
        return 0, 0, False
    reached = int(sum(1 for t in meta if float(t.reward) > 0.5))
    last = meta[-1]
    success = float(last.reward) > 0.5 and float(np.sum(last.next_mask)) == 0.0
    return len(meta), reached, bool(success)


def ray_actor_restarted() -> bool:
    """Whether this process is a Ray actor restarted after its previous process died (False outside Ray)."""
    try:
        import ray

        if ray.is_initialized():
            return bool(ray.get_runtime_context().was_current_actor_reconstructed)
    except Exception:
        pass
    return False


def announce_process(ctl: Any, role: str, kind: str, restarted: bool) -> None:
    """Register this process's pid under `role` in the control plane (`ControlPlane.register_pid`)
    and, when it is a restart after a death (`restarted`), count one for `kind` (`count_restart`).
    Redis errors are ignored: the process works without either."""
    import logging
    import os

    import redis

    if restarted:
        logging.getLogger(__name__).warning("%s restarted after its process died (now pid %d)", role, os.getpid())
    try:
        ctl.register_pid(role, os.getpid())
        if restarted:
            ctl.count_restart(kind)
    except redis.RedisError:
        pass
