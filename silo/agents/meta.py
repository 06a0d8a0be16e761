"""Meta policies over the demonstration window (paper Sec. 3.2, Eq. 1).

`window(demo, last)` gives the candidate frames i+1..i+w after the last reached frame i.
`LearnedMeta` scores them with a double-DQN Q(o_t, o_g) and picks
argmax_k gamma_m^k * Q(o_t, o_{i+1+k}) (k = g - i - 1), epsilon-greedy while training;
`SequentialMeta` always picks k = 0 and `RandomSkipMeta` picks k uniformly: the paper's two
baselines. All three share `select(obs, cands, mask, greedy, rng) -> k`.
"""

from __future__ import annotations

import copy
from typing import Protocol

import numpy as np
import torch
from torch import nn

from silo.agents.networks import MetaQ, adam, polyak
from silo.arrays import FloatArray


def window(positions: FloatArray, last: int, w: int) -> tuple[FloatArray, FloatArray]:
    """Candidates after frame index `last` (0-based; -1 = none reached yet).

    Returns (cands (w, D) with zeros past the demo's end, mask (w,) of 1.0 for real frames).
    Frame `last + 1 + k` is candidate k.
    """
    t, d = positions.shape
    cands = np.zeros((w, d), dtype=np.float32)
    mask = np.zeros(w, dtype=np.float32)
    real = positions[last + 1 : min(last + 1 + w, t)]
    cands[: len(real)] = real
    mask[: len(real)] = 1.0
    return cands, mask


def eq1_scores(q: torch.Tensor, mask: torch.Tensor, gamma_m: float) -> torch.Tensor:
    """gamma_m^k * Q(o, o_{i+1+k}) for each candidate k, -inf where mask is 0. Shapes (..., w)."""
    decay = gamma_m ** torch.arange(q.shape[-1], dtype=q.dtype)
    return torch.where(mask > 0, decay * q, torch.full_like(q, -torch.inf))


class MetaPolicy(Protocol):
    def select(
        self, obs: FloatArray, cands: FloatArray, mask: FloatArray, greedy: bool, rng: np.random.Generator
    ) -> int: ...


class SequentialMeta:
    """Baseline: always the next frame."""

    def select(
        self, obs: FloatArray, cands: FloatArray, mask: FloatArray, greedy: bool, rng: np.random.Generator
    ) -> int:
        return 0


class RandomSkipMeta:
    """Baseline: a uniformly random frame of the window, in training and in evaluation."""

    def select(
        self, obs: FloatArray, cands: FloatArray, mask: FloatArray, greedy: bool, rng: np.random.Generator
    ) -> int:
        return int(rng.integers(0, int(mask.sum())))


class LearnedMeta(nn.Module):
    """Double DQN meta policy: online and target Q(o_t, o_g), epsilon-greedy selection."""

    def __init__(
        self,
        obs_dim: int,
        goal_dim: int,
        hidden: int = 128,
        lr: float = 3e-4,
        gamma_m: float = 0.99,
        tau: float = 0.005,
    ) -> None:
        super().__init__()
        self.q = MetaQ(obs_dim, goal_dim, hidden)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.opt = adam(self.q.parameters(), lr)
        self.gamma_m, self.tau = gamma_m, tau
        self.epsilon = 1.0

    @torch.no_grad()
    def scores(self, obs: FloatArray, cands: FloatArray, mask: FloatArray) -> FloatArray:
        q = self.q.window(torch.as_tensor(obs[None]), torch.as_tensor(cands[None]))
        return eq1_scores(q, torch.as_tensor(mask[None]), self.gamma_m)[0].numpy()

    def select(
        self, obs: FloatArray, cands: FloatArray, mask: FloatArray, greedy: bool, rng: np.random.Generator
    ) -> int:
        n = int(mask.sum())
        if not greedy and rng.random() < self.epsilon:
            return int(rng.integers(0, n))
        return int(np.argmax(self.scores(obs, cands, mask)))

    def observe(self, obs: FloatArray, cands: FloatArray) -> None:
        """Update the input normalisers with one transition's observation and real candidates."""
        o = torch.as_tensor(np.repeat(obs[None], len(cands), axis=0))
        for net in (self.q, self.q_target):
            net.inputs.update(o, torch.as_tensor(cands))

    def update(self, batch: dict[str, FloatArray]) -> dict[str, float]:
        """Double DQN: the online net picks the next window's frame by Eq. 1, the target values it."""
        obs, cands = torch.as_tensor(batch["obs"]), torch.as_tensor(batch["cands"])
        choice = torch.as_tensor(batch["choice"]).long()
        reward, done = torch.as_tensor(batch["reward"]), torch.as_tensor(batch["done"])
        next_obs, next_cands = torch.as_tensor(batch["next_obs"]), torch.as_tensor(batch["next_cands"])
        next_mask = torch.as_tensor(batch["next_mask"])
        has_next = next_mask.sum(-1) > 0
        rows = torch.arange(obs.shape[0])
        with torch.no_grad():
            alive = (1.0 - done) * has_next.float()
            # Only transitions with a next pick need its value (the rest are multiplied by 0).
            live = alive.nonzero().squeeze(-1)
            q_next = torch.zeros_like(reward)
            if live.numel() > 0:
                n_obs, n_cands = next_obs[live], next_cands[live]
                pick = eq1_scores(self.q.window(n_obs, n_cands), next_mask[live], self.gamma_m).argmax(-1)
                q_next[live] = self.q_target(n_obs, n_cands[torch.arange(live.numel()), pick])
            target = reward + self.gamma_m * alive * q_next
        q = self.q(obs, cands[rows, choice])
        loss = nn.functional.smooth_l1_loss(q, target)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        polyak(self.q_target, self.q, self.tau)
        return {
            "meta/q_loss": float(loss.detach()),
            "meta/q_mean": float(q.detach().mean()),
            "meta/epsilon": self.epsilon,
        }
