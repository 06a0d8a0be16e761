"""The SILO agent: a meta policy wrapped around a goal-conditioned SAC learner.

`SiloAgent` owns the two learners and their replays and exposes what runners need:
`policies()` for `rollout`, `observe(result)` to store an episode, `update()` for the
per-rollout gradient steps, and flat state dicts for checkpoints and weight serving.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch

from silo.agents.meta import LearnedMeta, MetaPolicy, RandomSkipMeta, SequentialMeta
from silo.agents.sac import GoalSAC, SACConfig
from silo.config import TrainConfig
from silo.meta_worker import MetaWorker
from silo.replay import EpisodeReplay, LowEpisode, MetaReplay, MetaTransition
from silo.rollout import RolloutResult

GOAL_DIM = 3
"""The default embedding for sub-goal checks: the object's world xyz (metres). A task with
another embedding says so with a `goal_dim` attribute (`env_goal_dim`)."""


def env_goal_dim(env: Any) -> int:
    """Size of `info["achieved_goal"]` for a task env: its `goal_dim` attribute, else `GOAL_DIM`."""
    return int(getattr(getattr(env, "unwrapped", env), "goal_dim", GOAL_DIM))


class SiloAgent:
    """Both learners and their replays for one task's dimensions (obs, action, goal, episode)."""

    def __init__(self, cfg: TrainConfig, obs_dim: int, act_dim: int, max_len: int, goal_dim: int = GOAL_DIM) -> None:
        self.cfg = cfg
        self.obs_dim, self.act_dim, self.max_len, self.goal_dim = obs_dim, act_dim, max_len, goal_dim
        torch.manual_seed(cfg.seed)
        self.low = GoalSAC(
            SACConfig(obs_dim, goal_dim, act_dim, cfg.hidden, cfg.lr, cfg.gamma, cfg.tau, cfg.reward_scale)
        )
        self.learned_meta = LearnedMeta(obs_dim, goal_dim, cfg.hidden, cfg.lr, cfg.meta_gamma, cfg.tau)
        self.meta: MetaPolicy
        if cfg.meta == "learned":
            self.meta = self.learned_meta
        elif cfg.meta == "sequential":
            self.meta = SequentialMeta()
        else:
            self.meta = RandomSkipMeta()
        self.low_replay = EpisodeReplay(cfg.replay_episodes, max_len, obs_dim, goal_dim, act_dim, cfg.threshold_m)
        self.meta_replay = MetaReplay(cfg.replay_episodes * 4, cfg.meta_window, obs_dim, goal_dim)
        self.rng = np.random.default_rng(cfg.seed)
        self.episodes = 0
        self.env_steps = 0
        self.updates = 0
        self._meta_thread: ThreadPoolExecutor | None = None
        self._meta_worker: MetaWorker | None = None
        self._closed_worker_restarts = 0
        self._meta_stats: dict[str, float] = {}
        """The latest meta step's diagnostics (a call may run none: `meta_update_every`)."""

    @property
    def meta_worker_restarts(self) -> int:
        """Meta workers started again after one died (`learner_processes = 2`), this agent's life."""
        live = self._meta_worker.restarts if self._meta_worker is not None else 0
        return self._closed_worker_restarts + live

    @classmethod
    def for_env(cls, cfg: TrainConfig, env: Any) -> SiloAgent:
        """An agent sized for `env` (observation, action and goal sizes, episode limit)."""
        return cls(
            cfg,
            int(env.observation_space.shape[0]),
            int(env.action_space.shape[0]),
            int(env.max_episode_steps),
            env_goal_dim(env),
        )

    # -- acting ------------------------------------------------------------------------
    def epsilon(self) -> float:
        """The meta policy's training epsilon after `self.episodes` episodes:
        max(epsilon_min, epsilon_start * (1 - epsilon_decay)^episodes)."""
        decayed = self.cfg.epsilon_start * (1.0 - self.cfg.epsilon_decay) ** self.episodes
        return max(self.cfg.epsilon_min, decayed)

    def exploring(self) -> bool:
        """Whether low-level actions are still uniformly random (the first few episodes)."""
        return self.episodes < self.cfg.random_action_episodes

    # -- learning ----------------------------------------------------------------------
    def observe(self, result: RolloutResult) -> int:
        """Store one episode's low-level and meta experience and update normalisers; returns the
        low-level replay slot the episode went to."""
        slot = self.low_replay.add(result.low)
        for tr in result.meta:
            self.meta_replay.add(tr)
        self.note_episode(result.low, result.meta, result.env_steps)
        return slot

    def note_episode(self, low: LowEpisode, meta: list[MetaTransition], env_steps: int) -> None:
        """Everything `observe` does except the replay adds: normalisers, counters, epsilon.

        The distributed learner calls this for each episode its Redis mirror adds to the replays.
        """
        self.low.observe(low)
        for tr in meta:
            self.learned_meta.observe(tr.obs, tr.cands[tr.mask > 0])
        self.episodes += 1
        self.env_steps += env_steps
        self.learned_meta.epsilon = self.epsilon()

    def ready(self) -> bool:
        return self.episodes >= self.cfg.warmup_episodes

    def update(self, steps: int | None = None) -> dict[str, float]:
        """`steps` (default `updates_per_episode`) gradient steps; returns the last diagnostics.

        Each step is a SAC step and, on every `meta_update_every`-th step (counted over the
        agent's life, so a resume keeps the pattern), a meta double-DQN step; the last meta
        diagnostics are returned even from a call that ran none. With `learner_threads = 2` each
        meta step runs on a second thread beside its SAC step; with `learner_processes = 2` the
        call's meta steps run in a child process (`silo.meta_worker`) while this one runs the SAC
        steps. Either way the results are those of one thread: all batches are drawn here in the
        same order (low, then meta on a meta step), the two updates share no tensors, and only the
        SAC update draws from torch's random generator.
        """
        n = self.cfg.updates_per_episode if steps is None else steps
        learned = self.cfg.meta == "learned"
        if learned and self.cfg.learner_processes > 1 and n > 0:
            return self._update_beside_worker(n)
        stats: dict[str, float] = {}
        for _ in range(n):
            batch = self.low_replay.sample(self.cfg.batch_size, self.cfg.her_p, self.rng)
            if not (learned and self._meta_step(self.updates)):
                stats.update(self.low.update(batch))
            elif self.cfg.learner_threads > 1:
                meta_batch = self.meta_replay.sample(self.cfg.batch_size, self.rng)
                if self._meta_thread is None:
                    self._meta_thread = ThreadPoolExecutor(1, thread_name_prefix="silo-meta-update")
                meta_stats = self._meta_thread.submit(self.learned_meta.update, meta_batch)
                stats.update(self.low.update(batch))
                self._meta_stats = meta_stats.result()
            else:
                stats.update(self.low.update(batch))
                self._meta_stats = self.learned_meta.update(self.meta_replay.sample(self.cfg.batch_size, self.rng))
            self.updates += 1
        if learned:
            stats.update(self._meta_stats)
        return stats

    def _meta_step(self, update: int) -> bool:
        """Whether gradient step number `update` (0-based, over the agent's life) has a meta step."""
        return update % self.cfg.meta_update_every == 0

    def _update_beside_worker(self, n: int) -> dict[str, float]:
        """`n` SAC steps here while the meta worker runs the call's meta steps (batches drawn in
        the one-process order: low, meta, low, low, ...)."""
        if self._meta_worker is None:
            cfg = self.cfg
            self._meta_worker = MetaWorker(
                self.learned_meta, self.obs_dim, self.goal_dim, cfg.hidden, cfg.lr, cfg.torch_threads
            )
        low_batches, meta_batches = [], []
        for i in range(n):
            low_batches.append(self.low_replay.sample(self.cfg.batch_size, self.cfg.her_p, self.rng))
            if self._meta_step(self.updates + i):
                meta_batches.append(self.meta_replay.sample(self.cfg.batch_size, self.rng))
        if meta_batches:
            self._meta_worker.start_update(meta_batches)
        stats: dict[str, float] = {}
        try:
            for batch in low_batches:
                stats.update(self.low.update(batch))
                self.updates += 1
        finally:
            if meta_batches:
                self._meta_stats = self._meta_worker.finish_update()
        stats.update(self._meta_stats)
        return stats

    def close(self) -> None:
        """Stop the meta worker and thread, if any (the agent can still act; a later update starts
        them again)."""
        if self._meta_worker is not None:
            self._closed_worker_restarts += self._meta_worker.restarts
            self._meta_worker.close()
            self._meta_worker = None
        if self._meta_thread is not None:
            self._meta_thread.shutdown()
            self._meta_thread = None

    # -- state -------------------------------------------------------------------------
    def weights(self) -> dict[str, torch.Tensor]:
        """Every parameter and buffer of both learners, flat (`low.` / `meta.` prefixes)."""
        out = {f"low.{k}": v for k, v in self.low.state_dict().items()}
        out.update({f"meta.{k}": v for k, v in self.learned_meta.state_dict().items()})
        return {k: v.detach().clone().contiguous() for k, v in out.items()}

    def inference_weights(self) -> dict[str, torch.Tensor]:
        """What actors need: the low-level actor and the meta Q-network (with normalisers)."""
        out = {f"low.actor.{k}": v for k, v in self.low.actor.state_dict().items()}
        out.update({f"meta.q.{k}": v for k, v in self.learned_meta.q.state_dict().items()})
        return {k: v.detach().clone().contiguous() for k, v in out.items()}

    def load_weights(self, weights: dict[str, torch.Tensor], strict: bool = True) -> None:
        low = {k[4:]: v for k, v in weights.items() if k.startswith("low.")}
        meta = {k[5:]: v for k, v in weights.items() if k.startswith("meta.")}
        self.low.load_state_dict(low, strict=strict)
        self.learned_meta.load_state_dict(meta, strict=strict)
        if self._meta_worker is not None:
            self._meta_worker.mark_dirty()

    def optimizer_state(self) -> dict[str, Any]:
        if self._meta_worker is not None:
            self._meta_worker.pull()  # the worker's Adam state is the current one
        return {
            "actor": self.low.actor_opt.state_dict(),
            "q": self.low.q_opt.state_dict(),
            "alpha": self.low.alpha_opt.state_dict(),
            "meta": self.learned_meta.opt.state_dict(),
            "torch_rng": torch.get_rng_state(),
        }

    def load_optimizer_state(self, state: dict[str, Any]) -> None:
        self.low.actor_opt.load_state_dict(state["actor"])
        self.low.q_opt.load_state_dict(state["q"])
        self.low.alpha_opt.load_state_dict(state["alpha"])
        self.learned_meta.opt.load_state_dict(state["meta"])
        torch.set_rng_state(state["torch_rng"])
        if self._meta_worker is not None:
            self._meta_worker.mark_dirty()

    def counters(self) -> dict[str, Any]:
        return {
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "rng": self.rng.bit_generator.state,
        }

    def load_counters(self, state: dict[str, Any]) -> None:
        self.episodes, self.env_steps, self.updates = state["episodes"], state["env_steps"], state["updates"]
        self.rng.bit_generator.state = state["rng"]
        self.learned_meta.epsilon = self.epsilon()
