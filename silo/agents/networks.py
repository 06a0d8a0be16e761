"""The paper's networks (App. B.1): 2-layer MLPs of 128 ReLU units, plus input normalisation.

Every network takes (observation, goal) pairs. Inputs are normalised by `Normalizer`, whose
running statistics are module buffers: they travel with the weights (safetensors) so an actor
that receives weights computes exactly what the learner does.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch import nn

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one pass over all parameters per step instead of one set of
    element-wise ops per tensor (the same update up to float rounding; about 3x faster for these
    small networks on the CPU, `bench/adam_fused.py`)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


@torch.no_grad()
def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, over parameters (buffers are not touched)."""
    tp: list[torch.Tensor] = list(target.parameters())
    sp: list[torch.Tensor] = list(source.parameters())
    if len(tp) != len(sp):
        raise ValueError(f"polyak: {len(tp)} target parameters but {len(sp)} source parameters")
    torch._foreach_lerp_(tp, sp, tau)


def mlp(in_dim: int, out_dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, hidden),
        nn.ReLU(inplace=True),
        nn.Linear(hidden, out_dim),
    )


class Normalizer(nn.Module):
    """Running mean/std of inputs (float64 sums), clipped to +-5 std after normalising."""

    count: torch.Tensor
    total: torch.Tensor
    total_sq: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int, eps: float = 1e-2, clip: float = 5.0) -> None:
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("total", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("total_sq", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.total.shape[0]).to(torch.float64)
        self.count += x.shape[0]
        self.total += x.sum(0)
        self.total_sq += (x * x).sum(0)
        mean = self.total / self.count
        var = torch.clamp(self.total_sq / self.count - mean * mean, min=self.eps**2)
        self.mean.copy_(mean.float())
        self.std.copy_(torch.sqrt(var).float())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean) / self.std, -self.clip, self.clip)


class GoalInput(nn.Module):
    """Builds the network input [norm(obs), norm(goal), norm(goal[:k] - obs[:k])], k = min(3, goal).

    The relative term (the goal's first k entries minus the object's position, obs[:, :k]; every
    task puts the object's position first in both) makes "how far is the object from the
    sub-goal" a direct input instead of something each MLP must learn to subtract.
    """

    def __init__(self, obs_dim: int, goal_dim: int) -> None:
        super().__init__()
        self.goal_dim = goal_dim
        self.rel_dim = min(3, goal_dim, obs_dim)
        self.obs_norm = Normalizer(obs_dim)
        self.goal_norm = Normalizer(goal_dim)
        self.rel_norm = Normalizer(self.rel_dim)
        self.out_dim = obs_dim + goal_dim + self.rel_dim

    def _rel(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return goal[..., : self.rel_dim] - obs[..., : self.rel_dim]

    def update(self, obs: torch.Tensor, goal: torch.Tensor) -> None:
        self.obs_norm.update(obs)
        self.goal_norm.update(goal)
        self.rel_norm.update(self._rel(obs, goal))

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        rel = self._rel(obs, goal)
        return torch.cat([self.obs_norm(obs), self.goal_norm(goal), self.rel_norm(rel)], dim=-1)


class Actor(nn.Module):
    """Tanh-squashed Gaussian policy pi(a | o, g); actions in [-1, 1]^act_dim."""

    def __init__(self, obs_dim: int, goal_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.inputs = GoalInput(obs_dim, goal_dim)
        self.net = mlp(self.inputs.out_dim, 2 * act_dim, hidden)

    def forward(
        self, obs: torch.Tensor, goal: torch.Tensor, deterministic: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (action, log-probability of it), shapes (B, act_dim) and (B,)."""
        mean, log_std = self.net(self.inputs(obs, goal)).chunk(2, dim=-1)
        log_std = torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX)
        std = log_std.exp()
        pre = mean if deterministic else mean + std * torch.randn_like(mean)
        action = torch.tanh(pre)
        normal_logp = (-0.5 * ((pre - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        squash = (2 * (math.log(2) - pre - nn.functional.softplus(-2 * pre))).sum(-1)
        return action, normal_logp - squash


class EnsembleLinear(nn.Module):
    """`n` independent linear layers applied as one batched matmul: (n, B, in) -> (n, B, out)."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default initialisation
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinCritic(nn.Module):
    """SAC's two critics Q1, Q2(o, g, a) as one ensemble (one batched matmul per layer).

    Returns (2, B): row 0 is Q1, row 1 is Q2. The input normaliser is shared by both.
    """

    def __init__(self, obs_dim: int, goal_dim: int, act_dim: int, hidden: int) -> None:
        super().__init__()
        self.inputs = GoalInput(obs_dim, goal_dim)
        self.net = nn.Sequential(
            EnsembleLinear(2, self.inputs.out_dim + act_dim, hidden),
            nn.ReLU(inplace=True),
            EnsembleLinear(2, hidden, hidden),
            nn.ReLU(inplace=True),
            EnsembleLinear(2, hidden, 1),
        )

    def forward(self, obs: torch.Tensor, goal: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.inputs(obs, goal), action], dim=-1)
        q: torch.Tensor = self.net(x.unsqueeze(0).expand(2, *x.shape))
        return q.squeeze(-1)


class MetaQ(nn.Module):
    """The meta policy's Q(o_t, o_g): value of choosing demo frame o_g as the next sub-goal."""

    def __init__(self, obs_dim: int, goal_dim: int, hidden: int) -> None:
        super().__init__()
        self.inputs = GoalInput(obs_dim, goal_dim)
        self.net = mlp(self.inputs.out_dim, 1, hidden)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        q: torch.Tensor = self.net(self.inputs(obs, goal))
        return q.squeeze(-1)

    def window(self, obs: torch.Tensor, cands: torch.Tensor) -> torch.Tensor:
        """Q for each of a window's candidates: obs (B, O), cands (B, w, D) -> (B, w).

        Equals `forward` on obs repeated w times, but the first layer is split by input block
        (it is linear), so the observation's part is normalised and multiplied once per row
        instead of once per candidate.
        """
        inp, first = self.inputs, self.net[0]
        assert isinstance(first, nn.Linear)
        o_dim = obs.shape[-1]
        w_obs, w_rest = first.weight[:, :o_dim], first.weight[:, o_dim:]
        per_row = nn.functional.linear(inp.obs_norm(obs), w_obs, first.bias)  # (B, H)
        rest = torch.cat([inp.goal_norm(cands), inp.rel_norm(inp._rel(obs[:, None, :], cands))], dim=-1)
        hidden = nn.functional.linear(rest, w_rest).add_(per_row[:, None, :]).relu_()  # (B, w, H)
        second, last = self.net[2], self.net[4]
        assert isinstance(second, nn.Linear) and isinstance(last, nn.Linear)
        hidden = nn.functional.linear(hidden, second.weight, second.bias).relu_()
        return nn.functional.linear(hidden, last.weight, last.bias).squeeze(-1)
