"""Goal-conditioned soft actor-critic (the low-level policy, paper Sec. 3.4 and App. B).

Two critics (one batched ensemble) with Polyak-averaged targets, a tanh-Gaussian actor, and an automatically tuned
entropy temperature (target entropy -|A|). Rewards are the sparse -1/0 of `EpisodeReplay`,
multiplied by `reward_scale`; target values are clipped to [-1/(1-gamma), 0], the range of a
-1-per-step return (HER practice). Input normalisers are updated from inserted episodes only,
never from sampled batches.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from silo.agents.networks import Actor, TwinCritic, adam, polyak
from silo.arrays import FloatArray
from silo.replay import LowBatch, LowEpisode


@dataclass(frozen=True)
class SACConfig:
    obs_dim: int
    goal_dim: int
    act_dim: int
    hidden: int = 128
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    reward_scale: float = 1.0


class GoalSAC(nn.Module):
    """Networks, optimisers and the update of the goal-conditioned low-level learner."""

    def __init__(self, cfg: SACConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.actor = Actor(cfg.obs_dim, cfg.goal_dim, cfg.act_dim, cfg.hidden)
        self.critic = TwinCritic(cfg.obs_dim, cfg.goal_dim, cfg.act_dim, cfg.hidden)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.zeros(()))
        self.target_entropy = -float(cfg.act_dim)
        self.actor_opt = adam(self.actor.parameters(), cfg.lr)
        self.q_opt = adam(self.critic.parameters(), cfg.lr)
        self.alpha_opt = adam([self.log_alpha], cfg.lr)
        self.value_min = -1.0 / (1.0 - cfg.gamma) * max(cfg.reward_scale, 1e-8)

    def observe(self, ep: LowEpisode) -> None:
        """Update every input normaliser with an inserted episode's observations and goals."""
        obs = torch.as_tensor(ep.obs[:-1])
        goals = torch.as_tensor(np.concatenate([ep.goals, ep.achieved[1:]]))
        obs2 = torch.cat([obs, obs])
        for net in (self.actor, self.critic, self.critic_target):
            net.inputs.update(obs2, goals)

    @torch.no_grad()
    def act(self, obs: FloatArray, goal: FloatArray, deterministic: bool) -> FloatArray:
        a, _ = self.actor(torch.as_tensor(obs[None]), torch.as_tensor(goal[None], dtype=torch.float32), deterministic)
        action: FloatArray = a[0].numpy()
        return action

    def update(self, batch: LowBatch) -> dict[str, float]:
        """One gradient step on critics, actor and temperature; returns scalar diagnostics."""
        obs, goals, actions = (torch.as_tensor(x) for x in (batch.obs, batch.goals, batch.actions))
        next_obs = torch.as_tensor(batch.next_obs)
        rewards = torch.as_tensor(batch.rewards) * self.cfg.reward_scale
        dones = torch.as_tensor(batch.dones)
        alpha = self.log_alpha.exp().detach()

        with torch.no_grad():
            next_a, next_logp = self.actor(next_obs, goals)
            q_next = self.critic_target(next_obs, goals, next_a).min(0).values
            target = rewards + self.cfg.gamma * (1.0 - dones) * (q_next - alpha * next_logp)
            target = torch.clamp(target, min(self.value_min, float(rewards.min())), 0.0)
        q = self.critic(obs, goals, actions)
        q_loss = 0.5 * ((q - target) ** 2).mean(1).sum()
        self.q_opt.zero_grad(set_to_none=True)
        q_loss.backward()
        self.q_opt.step()

        new_a, logp = self.actor(obs, goals)
        self.critic.requires_grad_(False)
        q_pi = self.critic(obs, goals, new_a).min(0).values
        self.critic.requires_grad_(True)
        actor_loss = (alpha * logp - q_pi).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.alpha_opt.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.alpha_opt.step()

        polyak(self.critic_target, self.critic, self.cfg.tau)
        return {
            "low/q_loss": float(q_loss.detach()),
            "low/actor_loss": float(actor_loss.detach()),
            "low/alpha": float(alpha),
            "low/q_mean": float(q.detach()[0].mean()),
            "low/entropy": float(-logp.detach().mean()),
        }
