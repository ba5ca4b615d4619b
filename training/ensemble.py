"""K networks of one configuration evaluated as one: the actors and critics of K independent seeds.

Every parameter of the single-seed module gains a leading members axis of size K, and each
operation runs once for all members: matrix products become batched products (`baddbmm`, one matrix
per member), elementwise operations and the spiking recurrence run over the members' batches side
by side (the recurrence takes a (K, N, N) lateral tensor, one W_N per member). Members never mix:
member k's outputs and gradients depend on member k's parameters and inputs alone, so K seeds
trained together are K independent learners that share the fixed cost of each tensor operation.

Layouts: observations and actions (K, B, dim); spikes in the recurrence's layout (T, K * B, N),
member k owning batch rows [k B, (k + 1) B).

`member(k)` returns member k as the single-seed module (SpikingActor, DeepActor), with copies of its
tensors: what checkpoints, evaluation and export take.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from lisan_deploy.config import Architecture

from .actor import build_actor
from .critic import TwinCritic
from .neurons import SpikingRecurrence, add_voltage_bias


def linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None) -> torch.Tensor:
    """x_k W_k^T + b_k for each member: (K, R, M), (K, N, M), (K, N) or None -> (K, R, N). One member
    takes F.linear, the single-seed module's own operation (so a group of one seed is its single run,
    bit for bit; a batched product of one matrix can round otherwise where R or N is 1)."""
    if w.shape[0] == 1:
        return F.linear(x[0], w[0], None if b is None else b[0]).unsqueeze(0)
    if b is None:
        return torch.bmm(x, w.transpose(1, 2))
    return torch.baddbmm(b.unsqueeze(1), x, w.transpose(1, 2))


def _key(name: str) -> str:
    return name.replace(".", "/")  # ParameterDict keys cannot hold dots


def _built(cfg) -> nn.Module:
    """A module to receive existing tensors: built without drawing from torch's global generator (a
    stochastic coding draws from it in training, so a draw here would move the training's spikes)."""
    with torch.random.fork_rng():
        return build_actor(cfg)


class EnsembleActor(nn.Module):
    """K actors of one ActorConfig (spiking or DAN), built from K single actors (their initialisation)."""

    def __init__(self, actors: list[nn.Module]):
        super().__init__()
        cfg = actors[0].config
        self.config, self.members = cfg, len(actors)
        # Structure, coding and neuron constants only: kept out of the module tree (not a parameter holder).
        object.__setattr__(self, "template", build_actor(cfg).requires_grad_(False))
        self.template.obs_norm.enabled = False  # template(x) is then template.policy(x)
        self.norms = nn.ModuleList(a.obs_norm for a in actors)  # K running statistics, updated one by one
        params = {n for n, _ in actors[0].named_parameters()}
        self._names = sorted(params)
        self.p = nn.ParameterDict({_key(n): nn.Parameter(torch.stack([dict(a.named_parameters())[n].detach()
                                                                       for a in actors]).clone())
                                   for n in sorted(params)})
        masks = {n: b for n, b in actors[0].named_buffers() if n.endswith("lateral_mask") and b is not None}
        for n, b in masks.items():
            self.register_buffer(_key(n).replace("/", "_"), b.clone())

    def single_view(self) -> nn.Module:
        """Member 0 as the single-seed module, its parameters views of the stacked ones (built once;
        gradients reach the stacked tensors, optimiser steps on them show through). Its observation
        normalisation is off: the statistics are `norms[0]`."""
        single = self.__dict__.get("_single_module")
        if single is None:
            single = _built(self.config)
            single.obs_norm.enabled = False
            for name in self._names:
                owner, _, attr = name.rpartition(".")
                module = single.get_submodule(owner) if owner else single
                del module._parameters[attr]
                with torch.enable_grad():  # a view made under no_grad would carry no gradient back
                    setattr(module, attr, self.p[_key(name)][0])
            self.__dict__["_single_module"] = single
        return single

    def __deepcopy__(self, memo):
        """A copy without the one-member view module (its views would copy as detached tensors)."""
        import copy

        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        new.__dict__.update({k: copy.deepcopy(v, memo) for k, v in self.__dict__.items() if k != "_single_module"})
        return new

    def wrap_single(self, wrap) -> None:
        """One member: compute its policy with `wrap(single_view())` instead, a second implementation of
        the same network on the same tensors (benchmarks/bench_training.py's plain reference)."""
        self.__dict__["_single_module"] = wrap(self.single_view())

    def set_poisson_share(self, share: float) -> None:
        """The share of Poisson-coded samples of the pop-det encoder (encoders.py), for every member."""
        self.template.encoder.poisson_share = share
        self.single_view().encoder.poisson_share = share

    def weight(self, name: str) -> torch.Tensor:
        return self.p[_key(name)]

    # -- members ------------------------------------------------------------------------------------
    def member(self, k: int) -> nn.Module:
        """Member k as the single-seed module, with copies of its tensors."""
        actor = _built(self.config)
        state = {n: self.p[_key(n)][k].detach().clone() for n, _ in actor.named_parameters()}
        state.update({f"obs_norm.{n}": b.clone() for n, b in self.norms[k].named_buffers()})
        actor.load_state_dict(state, strict=False)
        return actor

    # -- forward ------------------------------------------------------------------------------------
    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """(K, B, obs_dim) raw -> normalised by each member's statistics (RunningNorm's arithmetic)."""
        norm = self.norms[0]
        if not norm.enabled:
            return obs
        if self.members == 1:
            return norm(obs[0]).unsqueeze(0)
        from .normalizer import EPS

        mean = torch.stack([n.mean for n in self.norms]).unsqueeze(1).to(obs.dtype)
        std = torch.sqrt(torch.stack([n.var for n in self.norms]) + EPS).unsqueeze(1).to(obs.dtype)
        return torch.clamp((obs - mean) / std, -norm.clip, norm.clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(self.normalise(obs))

    def policy(self, obs: torch.Tensor) -> torch.Tensor:
        if self.members == 1:  # the single-seed module itself, on views of member 0's tensors
            return self.single_view()(obs[0]).unsqueeze(0)
        return self._spiking(obs)[0] if self.config.architecture is Architecture.SPIKING else self._deep(obs)

    def policy_and_drive(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A spiking ensemble's actions (K, B, act_dim) on normalised `obs` and its output layers' drives
        W x(t) + b, (T, K B, N): member k's rows [k B, (k + 1) B)."""
        if self.members == 1:
            action, drive = self.single_view().policy_and_drive(obs[0])
            return action.unsqueeze(0), drive
        return self._spiking(obs)

    def _deep(self, x: torch.Tensor) -> torch.Tensor:
        n = len(self.template.net) // 2 + 1
        for i in range(n):
            w, b = self.weight(f"net.{2 * i}.weight"), self.weight(f"net.{2 * i}.bias")
            x = linear(x, w, b)
            if i < n - 1:
                x = torch.relu(x)
        return torch.tanh(x) * self.config.act_limit

    def _spiking(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        K, B, _ = obs.shape
        enc = self.template.encoder
        if enc.coding.counts:  # no receptive fields: the observation itself as counts (T, K * B, channels)
            x = enc.counts(obs.reshape(K * B, enc.obs_dim))
        else:
            mean, std = self.weight("encoder.mean"), self.weight("encoder.std")  # (K, 1, obs_dim, pop)
            a = torch.exp(-0.5 * (obs.unsqueeze(-1) - mean).pow(2) / std.pow(2))  # (K, B, obs_dim, pop)
            x = enc.code(a.reshape(K * B, enc.obs_dim * enc.pop))  # (T, K * B, obs_dim * pop)
        for i, layer in enumerate(self.template.layers):
            w, b = self.weight(f"layers.{i}.ff.weight"), self.weight(f"layers.{i}.ff.bias")
            lateral = None
            if layer.lateral_weight is not None:
                lateral = self.weight(f"layers.{i}.lateral_weight") * getattr(self, f"layers_{i}_lateral_mask")
            if layer.params.model.bias_in_voltage:  # Xylo's neuron model (neurons.py's add_voltage_bias)
                B = obs.shape[1]
                drive = add_voltage_bias(self._feedforward(x, w, None, K), b.repeat_interleave(B, 0),
                                         layer.params.current_decay)
            else:
                drive = self._feedforward(x, w, b, K)
            x = SpikingRecurrence.apply(drive, lateral, layer.params)
        dec = self.template.decoder
        T = x.shape[0]
        rates = (x.sum(0) / T).view(K, B, dec.act_dim, dec.pop)
        pre = (rates * self.weight("decoder.weight").unsqueeze(1)).sum(-1) + self.weight("decoder.bias").unsqueeze(1)
        return torch.tanh(pre) * dec.act_limit, drive

    @staticmethod
    def _feedforward(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor | None, K: int) -> torch.Tensor:
        """W_k x_k(t) + b_k (b None: W_k x_k(t)) for every member and timestep: (T, K * B, M) -> (T, K * B, N)."""
        T, KB, M = x.shape
        B = KB // K
        if T > 1 and x.stride(0) == 0:  # a time-constant input (graded coding): once, then expanded
            out = linear(x[0].view(K, B, M), w, b)
            return out.reshape(KB, -1).unsqueeze(0).expand(T, KB, -1)
        by_member = x.view(T, K, B, M).transpose(0, 1).reshape(K, T * B, M)
        out = linear(by_member, w, b)  # (K, T * B, N)
        return out.view(K, T, B, -1).transpose(0, 1).reshape(T, KB, -1)


class EnsembleCritic(nn.Module):
    """K twin critics: one TwinCritic of 2K stacked MLPs, member k's two at indices 2k and 2k + 1."""

    def __init__(self, critics: list[TwinCritic]):
        super().__init__()
        self.members = len(critics)
        self.weights = nn.ParameterList(nn.Parameter(torch.cat([c.weights[i].detach() for c in critics]).clone())
                                        for i in range(len(critics[0].weights)))
        self.biases = nn.ParameterList(nn.Parameter(torch.cat([c.biases[i].detach() for c in critics]).clone())
                                       for i in range(len(critics[0].biases)))

    def member(self, k: int) -> TwinCritic:
        """Member k as a TwinCritic, with copies of its tensors."""
        critic = TwinCritic.__new__(TwinCritic)
        nn.Module.__init__(critic)
        critic.weights = nn.ParameterList(nn.Parameter(w.detach()[2 * k:2 * k + 2].clone()) for w in self.weights)
        critic.biases = nn.ParameterList(nn.Parameter(b.detach()[2 * k:2 * k + 2].clone()) for b in self.biases)
        return critic

    def forward(self, obs: torch.Tensor, act: torch.Tensor, only_first: bool = False) -> torch.Tensor:
        """(K, B, .) inputs -> Q values (K, 2, B), or (K, 1, B) with `only_first` (Q1 alone)."""
        K, B = obs.shape[:2]
        if K == 1:  # TwinCritic's own forward: its weights are exactly these (2, m, k) tensors
            return TwinCritic.forward(self, obs[0], act[0], only_first).unsqueeze(0)
        x = torch.cat([obs, act], dim=-1)
        per_member = 1 if only_first else 2
        x = x.unsqueeze(1).expand(K, per_member, B, x.shape[-1]).reshape(K * per_member, B, x.shape[-1])
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if only_first:
                w, b = w[0::2], b[0::2]
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu(x)
        return x.view(K, per_member, B)
