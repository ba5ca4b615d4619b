"""TD3 for K seeds at once: `TD3Agent.update` (td3.py) with every network an ensemble (ensemble.py).

Each member's losses are its own (means over its own batch), summed over members: the members'
parameters are disjoint, so the gradient of the sum is each member's own gradient, and Adam, being
elementwise, is K independent Adams on the stacked tensors. The update below is td3.py's line for line.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from .buffer import Batch
from .ensemble import EnsembleActor, EnsembleCritic
from .td3 import TD3Config, set_learning_rate, set_poisson_share


class EnsembleTD3Agent(nn.Module):
    def __init__(self, actor: EnsembleActor, critic: EnsembleCritic, cfg: TD3Config,
                 generators: list[torch.Generator] | None = None):
        """`generators`: one per member for its target-policy noise, each in the state the global
        generator of that seed's single run would be in, so that a member draws its single run's noise
        (None: the global generator for all)."""
        super().__init__()
        self.generators = generators
        self.cfg, self.members = cfg, actor.members
        self.actor, self.critic = actor, critic
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor.p.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.act_limit = actor.config.act_limit
        self.updates = 0

    def update(self, batch: Batch) -> None:
        """One TD3 update of every member; `batch` fields are (K, B, dim) (rewards, ends: (K, B))."""
        cfg, limit = self.cfg, self.act_limit
        if cfg.poisson_anneal:  # the members share the template's encoder, and the schedule
            set_poisson_share((self.actor.template, self.actor_target.template), cfg.poisson_share_at(self.updates))
        obs, next_obs = self.actor.normalise(batch.obs), self.actor.normalise(batch.next_obs)

        with torch.no_grad():
            if self.generators is None:
                draw = torch.randn_like(batch.act)
            else:
                draw = torch.stack([torch.randn(batch.act.shape[1:], generator=g) for g in self.generators])
            noise = (draw * cfg.target_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
            next_act = (self.actor_target.policy(next_obs) + noise * limit).clamp(-limit, limit)
            target_q = self.critic_target(next_obs, next_act).min(1).values  # (K, B)
            target = batch.rew + cfg.gamma * (1.0 - batch.terminated) * target_q
        q = self.critic(obs, batch.act)  # (K, 2, B)
        critic_loss = F.mse_loss(q, target.unsqueeze(1).expand_as(q), reduction="none").mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            self.critic.requires_grad_(False)
            actor_loss = -self.critic(obs, self.actor.policy(obs), only_first=True)[:, 0].mean(-1).sum()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.critic.requires_grad_(True)
            set_learning_rate(self.actor_opt, cfg.actor_lr_at(self.updates))
            self.actor_opt.step()
            with torch.no_grad():
                for net, target_net in ((self.actor.p, self.actor_target.p), (self.critic, self.critic_target)):
                    torch._foreach_lerp_(list(target_net.parameters()), list(net.parameters()), cfg.tau)
