"""TD3 (Fujimoto et al., 2018): the whole update in one place, for K >= 1 seeds at once.

The agent's networks are ensembles (ensemble.py): K actors of one configuration, and their twin
critics, every tensor with a leading members axis; a single run is an ensemble of one, computed by
the single-seed modules themselves (so one seed is the same arithmetic whether trained alone or as a
group of one). Each member's losses are its own (means over its own batch), summed over members:
the members' parameters are disjoint, so the gradient of the sum is each member's own gradient, and
Adam, being elementwise, is K independent Adams on the stacked tensors.

Its hyperparameters, `TD3Config`, live with the other configurations in lisan_deploy/config.py (no torch
there, so that lisan-train answers --help or a bad flag without loading torch). Models (`actor.py`,
`critic.py`, `ensemble.py`), the replay buffer (`buffer.py`) and evaluation (`evaluate.py`) are separate
pieces; the training loop is `train.py`.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from lisan_deploy.config import TD3Config
from lisan_deploy.errors import LisanError

from .buffer import Batch
from .critic import TwinCritic
from .ensemble import EnsembleActor, EnsembleCritic
from .neurons import NeuronParams


def drive_penalty(drive: torch.Tensor, params: NeuronParams) -> torch.Tensor:
    """mean of max(|d - Vth| - w, 0)^2 over an output layer's drives d = W x(t) + b (any shape).

    A neuron's first voltage is its drive, V(1) = d(1), so a drive inside [Vth - w, Vth + w] puts V(1)
    inside the surrogate's window. With the defaults (Vth 0.5, w 0.5: the band (0, 1)) a constant drive
    inside the band already gives every rate from 0 (d = 0) to 1 (any d > Vth), so the penalty leaves
    the actor's range of actions whole. A neuron whose drive has left the band for every state, silent or
    saturated, passes no surrogate gradient; the penalty's gradient, 2 (|d - Vth| - w) sign(d - Vth),
    reaches its weights without one."""
    excess = torch.relu((drive - params.threshold).abs() - params.window)
    return excess.square().mean()


def set_learning_rate(opt: torch.optim.Optimizer, lr: float) -> None:
    for group in opt.param_groups:
        group["lr"] = lr


class TD3Agent(nn.Module):
    """K actors, their twin critics, the target copies of both, and the optimisers.

    `critics`: one TwinCritic per actor (default: new ones, drawn after the actors from torch's global
    generator). `generators`: one per member for its target-policy noise (None: the global generator),
    so that each member of a group draws what its single run draws.

    With `fixed_point` set (one member only), the actor and its target act through the bit-true
    integer forward (bit_true.py): the critics judge, and the policy gradient trains, the integer actor
    itself. The observation statistics must then stay fixed (fine-tuning freezes them: they are folded
    into the observation quantizer)."""

    def __init__(self, actors: list[nn.Module], cfg: TD3Config, critics: list[TwinCritic] | None = None,
                 generators: list[torch.Generator] | None = None, fixed_point=None):
        super().__init__()
        if fixed_point is not None and len(actors) != 1:
            raise LisanError("fixed-point fine-tuning trains one actor at a time")
        acfg = actors[0].config
        if critics is None:
            critics = [TwinCritic(acfg.obs_dim, acfg.act_dim, cfg.critic_hidden) for _ in actors]
        self.cfg, self.members, self.generators, self.fixed_point = cfg, len(actors), generators, fixed_point
        # The target actor's integers, quantized once per target update (it changes every policy_delay
        # updates). Invalidated explicitly: optimiser and lerp kernels do not bump tensor versions.
        self._target_integers = None
        self.actor, self.critic = EnsembleActor(actors), EnsembleCritic(critics)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.p.parameters(), lr=cfg.actor_lr, fused=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr, fused=True)
        self.act_limit = acfg.act_limit
        self.updates = 0

    def integer_action(self, raw_obs: torch.Tensor, target: bool = False) -> torch.Tensor:
        """The bit-true integer actor's action (B, act_dim) for raw observations (B, obs_dim), under the
        live actor's observation statistics; `target`: the target actor's."""
        from .bit_true import bit_true_forward, quantize

        actor, norm, integers = (self.actor_target if target else self.actor).single_view(), self.actor.norms[0], None
        if target and not torch.is_grad_enabled():
            if self._target_integers is None:
                self._target_integers = quantize(actor, self.fixed_point, norm)
            integers = self._target_integers
        return bit_true_forward(actor, raw_obs, self.fixed_point, norm=norm, integers=integers)

    def policy(self, target: bool, raw_obs: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        """The live (or target) actors' actions (K, B, act_dim) on the normalised `obs`, or on `raw_obs`
        through the integer actor (fixed point: the observation quantizer folds the normalisation in)."""
        if self.fixed_point is not None:
            return self.integer_action(raw_obs[0], target).unsqueeze(0)
        return (self.actor_target if target else self.actor).policy(obs)

    def target_noise(self, act: torch.Tensor) -> torch.Tensor:
        if self.generators is None:
            return torch.randn_like(act)
        return torch.stack([torch.randn(act.shape[1:], generator=g) for g in self.generators])

    def update(self, batch: Batch, critic_only: bool = False) -> None:
        """One TD3 update of every member; `batch` fields are (K, B, dim) (rewards, ends: (K, B)).
        `critic_only` trains the critics alone (their warm-up under a trained actor)."""
        cfg, limit = self.cfg, self.act_limit
        if cfg.poisson_anneal:
            for actor in (self.actor, self.actor_target):
                actor.set_poisson_share(cfg.poisson_share_at(self.updates))
        # Both critics and the target policy see observations normalised by the live actor's statistics.
        obs, next_obs = self.actor.normalise(batch.obs), self.actor.normalise(batch.next_obs)

        # Critic: clipped double-Q target with target-policy smoothing. Termination cuts the bootstrap;
        # a time-limit truncation does not (the buffer stores `terminated` only).
        with torch.no_grad():
            noise = (self.target_noise(batch.act) * cfg.target_noise).clamp(-cfg.noise_clip, cfg.noise_clip)
            next_act = (self.policy(True, batch.next_obs, next_obs) + noise * limit).clamp(-limit, limit)
            target_q = self.critic_target(next_obs, next_act).min(1).values  # (K, B)
            target = batch.rew + cfg.gamma * (1.0 - batch.terminated) * target_q
        q = self.critic(obs, batch.act)  # (K, 2, B)
        critic_loss = F.mse_loss(q, target.unsqueeze(1).expand_as(q), reduction="none").mean(-1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # Delayed policy update and soft (Polyak) target updates.
        self.updates += 1
        if critic_only:
            self.soft_update(self.critic)
        elif self.updates % cfg.policy_delay == 0 and not cfg.actor_learns_at(self.updates):
            self.soft_update(self.critic)  # the critics' targets keep TD3's delayed schedule
        elif self.updates % cfg.policy_delay == 0:
            self._target_integers = None  # the target actor moves below
            self.critic.requires_grad_(False)  # Q1 is only the loss here: skip gradients for its weights
            if cfg.drive_penalty:
                action, drive = self.actor.policy_and_drive(obs)
            else:
                action, drive = self.policy(False, batch.obs, obs), None
            q1 = self.critic(obs, action, only_first=True)[:, 0]
            actor_loss = -q1.mean(-1).sum()
            if drive is not None:  # each member's own mean penalty (as its single run's), summed as the losses
                params, K = self.actor.template.layers[-1].params, self.actor.members
                by_member = drive.reshape(drive.shape[0], K, -1, drive.shape[-1])
                penalty = sum(drive_penalty(by_member[:, k].contiguous(), params) for k in range(K))
                actor_loss = actor_loss + cfg.drive_penalty * penalty
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.critic.requires_grad_(True)
            set_learning_rate(self.actor_opt, cfg.actor_lr_at(self.updates))
            self.actor_opt.step()
            self.soft_update(self.actor.p, self.critic)

    @torch.no_grad()
    def soft_update(self, *nets: torch.nn.Module) -> None:
        """Polyak averaging of the target networks of `nets` (the live actor's parameters, the critic)."""
        targets = {id(self.actor.p): self.actor_target.p, id(self.critic): self.critic_target}
        for net in nets:
            torch._foreach_lerp_(list(targets[id(net)].parameters()), list(net.parameters()), self.cfg.tau)

    # -- one member's tensors (a seed's resume point) --------------------------------------------------
    def member_tensors(self, k: int) -> dict:
        """Member k's slice of every network and optimiser tensor (actor rows k, critic rows 2k, 2k+1)."""
        a, c = slice(k, k + 1), slice(2 * k, 2 * k + 2)
        out = {f"actor/{n}": p.detach()[a].clone() for n, p in self.actor.p.items()}
        out |= {f"actor_target/{n}": p.detach()[a].clone() for n, p in self.actor_target.p.items()}
        out |= {f"critic/{n}": p.detach()[c].clone() for n, p in self.critic.named_parameters()}
        out |= {f"critic_target/{n}": p.detach()[c].clone() for n, p in self.critic_target.named_parameters()}
        out |= {f"norm/{n}": b.clone() for n, b in self.actor.norms[k].named_buffers()}
        for name, opt, rows in (("actor_opt", self.actor_opt, a), ("critic_opt", self.critic_opt, c)):
            for i, state in opt.state_dict()["state"].items():
                for key, value in state.items():
                    out[f"{name}/{i}/{key}"] = value.clone() if value.dim() == 0 else value[rows].clone()
        return out

    def load_member_tensors(self, members: list[dict], updates: int) -> None:
        """Every member's tensors (`member_tensors` of each, in order) and the update count."""
        join = lambda key: torch.cat([m[key] for m in members])  # noqa: E731
        with torch.no_grad():
            for prefix, module in (("actor", self.actor.p), ("actor_target", self.actor_target.p)):
                for n, p in module.items():
                    p.copy_(join(f"{prefix}/{n}"))
            for prefix, module in (("critic", self.critic), ("critic_target", self.critic_target)):
                for n, p in module.named_parameters():
                    p.copy_(join(f"{prefix}/{n}"))
            for norm, m in zip(self.actor.norms, members):
                for n, b in norm.named_buffers():
                    b.copy_(m[f"norm/{n}"])
        for name, opt in (("actor_opt", self.actor_opt), ("critic_opt", self.critic_opt)):
            sd = opt.state_dict()
            keys = {tuple(k.split("/")[1:]) for k in members[0] if k.startswith(name + "/")}
            for i, key in keys:
                first = members[0][f"{name}/{i}/{key}"]
                sd["state"].setdefault(int(i), {})[key] = first if first.dim() == 0 else join(f"{name}/{i}/{key}")
            opt.load_state_dict(sd)
        self.updates = updates
        self._target_integers = None
