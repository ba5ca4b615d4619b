"""TD3 (Fujimoto et al., 2018): the whole update in one place.

Its hyperparameters, `TD3Config`, live with the other configurations in lisan_deploy/config.py (no torch
there, so that lisan-train answers --help or a bad flag without loading torch). Models (`actor.py`,
`critic.py`), the replay buffer (`buffer.py`) and evaluation (`evaluate.py`) are separate pieces; the
training loop is `train.py`.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from lisan_deploy.config import TD3Config

from .buffer import Batch
from .critic import TwinCritic


def set_learning_rate(opt: torch.optim.Optimizer, lr: float) -> None:
    for group in opt.param_groups:
        group["lr"] = lr


def set_poisson_share(actors, share: float) -> None:
    """The share of Poisson-coded samples of the actors' pop-det encoders (encoders.py)."""
    for actor in actors:
        actor.encoder.poisson_share = share


class TD3Agent(nn.Module):
    """Actor, twin critics, their target copies and optimisers.

    With `fixed_point` set, the actor and its target act through the bit-true integer forward
    (bit_true.py): the critics judge, and the policy gradient trains, the integer actor itself. The
    observation statistics must then stay fixed (fine-tuning freezes them: they are folded into the
    observation quantizer)."""

    def __init__(self, actor: nn.Module, cfg: TD3Config, fixed_point=None):
        super().__init__()
        self.fixed_point = fixed_point
        # The target actor's integers, quantized once per target update (it changes every policy_delay
        # updates). Invalidated explicitly: optimiser and lerp kernels do not bump tensor versions.
        self._target_integers = None
        acfg = actor.config
        self.cfg = cfg
        self.actor = actor
        self.critic = TwinCritic(acfg.obs_dim, acfg.act_dim, cfg.critic_hidden)
        self.actor_target = copy.deepcopy(actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(actor.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.act_limit = acfg.act_limit
        self.updates = 0

    def load_state_dict(self, *args, **kwargs):
        self._target_integers = None
        return super().load_state_dict(*args, **kwargs)

    def policy(self, actor: nn.Module, raw_obs: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """`actor`'s action on the normalised `obs` (float), or on `raw_obs` under the live actor's
        statistics (fixed point: the observation quantizer folds the normalisation in itself)."""
        if self.fixed_point is None:
            return actor.policy(obs)
        from .bit_true import bit_true_forward, quantize

        integers = None
        if actor is self.actor_target and not torch.is_grad_enabled():
            if self._target_integers is None:
                self._target_integers = quantize(actor, self.fixed_point, self.actor.obs_norm)
            integers = self._target_integers
        return bit_true_forward(actor, raw_obs, self.fixed_point, norm=self.actor.obs_norm, integers=integers)

    def update(self, batch: Batch, critic_only: bool = False) -> dict[str, float]:
        """One TD3 update; `critic_only` trains the critics alone (their warm-up under a trained actor)."""
        cfg, limit = self.cfg, self.act_limit
        if cfg.poisson_anneal:
            set_poisson_share((self.actor, self.actor_target), cfg.poisson_share_at(self.updates))
        # Both critics and the target policy see observations normalised by the live actor's statistics.
        obs, next_obs = self.actor.obs_norm(batch.obs), self.actor.obs_norm(batch.next_obs)

        # Critic: clipped double-Q target with target-policy smoothing. Termination cuts the bootstrap;
        # a time-limit truncation does not (the buffer stores `terminated` only).
        with torch.no_grad():
            noise = (torch.randn_like(batch.act) * cfg.target_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
            next_act = (self.policy(self.actor_target, batch.next_obs, next_obs) + noise * limit).clamp(-limit, limit)
            target_q = self.critic_target(next_obs, next_act).min(0).values
            target = batch.rew + cfg.gamma * (1.0 - batch.terminated) * target_q
        q = self.critic(obs, batch.act)
        critic_loss = F.mse_loss(q[0], target) + F.mse_loss(q[1], target)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()
        info = {"critic_loss": critic_loss.item()}

        # Delayed policy update and soft (Polyak) target updates.
        self.updates += 1
        if self.updates % cfg.policy_delay == 0 and not critic_only:
            self._target_integers = None  # the target actor moves below
        if critic_only:
            with torch.no_grad():
                torch._foreach_lerp_(list(self.critic_target.parameters()), list(self.critic.parameters()), cfg.tau)
        elif self.updates % cfg.policy_delay == 0:
            self.critic.requires_grad_(False)  # Q1 is only the loss here: skip gradients for its weights
            actor_loss = -self.critic(obs, self.policy(self.actor, batch.obs, obs), only_first=True).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.critic.requires_grad_(True)
            set_learning_rate(self.actor_opt, cfg.actor_lr_at(self.updates))
            self.actor_opt.step()
            with torch.no_grad():
                for net, target_net in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
                    torch._foreach_lerp_(list(target_net.parameters()), list(net.parameters()), cfg.tau)
            info["actor_loss"] = actor_loss.item()
        return info
