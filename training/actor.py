"""Actors built from an `ActorConfig`: the population-coded spiking actor and the deep (DAN) actor.

Both take raw observations: `forward(obs) = policy(obs_norm(obs))`. TD3 calls `obs_norm` and `policy`
separately so that the critics see the same normalised observations and target networks share the
live statistics.
"""

from __future__ import annotations

import torch
from torch import nn

from lisan_deploy.config import ActorConfig, Architecture
from lisan_deploy.fixedpoint.encoder import COUNT_MAX

from .decoder import PopulationDecoder
from .encoders import PopulationEncoder
from .neurons import NeuronParams, SpikingLayer, SpikingRecurrence
from .normalizer import RunningNorm


def neuron_params(cfg: ActorConfig, max_spikes: int = 1) -> NeuronParams:
    return NeuronParams(cfg.current_decay, cfg.voltage_decay, cfg.threshold, cfg.surrogate_window, cfg.reset,
                        cfg.surrogate, max_spikes, cfg.neuron_model)


class SpikingActor(nn.Module):
    """Population encoder -> spiking hidden layers -> output population -> population decoder."""

    def __init__(self, cfg: ActorConfig):
        super().__init__()
        self.config = cfg
        self.obs_norm = RunningNorm(cfg.obs_dim, cfg.obs_clip, cfg.obs_norm)
        self.encoder = PopulationEncoder(cfg.obs_dim, cfg.encoder_pop, cfg.coding, cfg.timesteps,
                                         cfg.encoder_threshold, cfg.mean_range, cfg.std_init, cfg.obs_clip,
                                         cfg.count_split)
        sizes = (cfg.in_pop_dim, *cfg.spiking_sizes)
        hidden, output = neuron_params(cfg, cfg.hidden_max_spikes), neuron_params(cfg)
        self.layers = nn.ModuleList(
            SpikingLayer(m, n, hidden if i < len(cfg.hidden) else output, lateral, cfg.lateral_k, cfg.lateral_init_std)
            for i, (m, n, lateral) in enumerate(zip(sizes[:-1], sizes[1:], cfg.layer_laterals))
        )
        self.decoder = PopulationDecoder(cfg.act_dim, cfg.decoder_pop, cfg.act_limit)
        if cfg.coding.counts:
            self._init_for_counts()

    @torch.no_grad()
    def _init_for_counts(self) -> None:
        """The count coding's first layer, initialised to act on z as the default initialisation acts on
        spikes: each weight per event divided by the events per unit of z, COUNT_MAX / (2 obs_clip), and the
        bias centred on the offset channels' midpoint (COUNT_MAX / 2 events at z = 0). Without this every
        neuron starts far above or below its threshold (16 channels of about 7.5 events each)."""
        cfg = self.config
        ff = self.layers[0].ff
        ff.weight.mul_(2 * cfg.obs_clip / COUNT_MAX)
        offset = cfg.obs_dim - cfg.count_split
        ff.bias.sub_(ff.weight[:, :offset].sum(1) * (COUNT_MAX / 2))

    def policy(self, obs_normed: torch.Tensor) -> torch.Tensor:
        return self.policy_and_drive(obs_normed)[0]

    def policy_and_drive(self, obs_normed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The action and the output layer's feedforward drive W x(t) + b (T, B, N) it came from."""
        x = self.encoder(obs_normed)
        for layer in self.layers[:-1]:
            x = layer(x)
        out = self.layers[-1]
        drive = out.feedforward(x)
        return self.decoder(SpikingRecurrence.apply(drive, out.effective_lateral(), out.params)), drive

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(self.obs_norm(obs))

    @torch.no_grad()
    def trace(self, obs: torch.Tensor) -> dict:
        """Every stage of one inference: encoder output, per-layer spikes and voltages (T, B, N), action."""
        x = self.encoder(self.obs_norm(obs))
        out = {"encoder": x, "spikes": [], "volts": []}
        for layer in self.layers:
            x, v = layer.trace(x)
            out["spikes"].append(x)
            out["volts"].append(v)
        out["action"] = self.decoder(x)
        return out


class DeepActor(nn.Module):
    """DAN: an MLP (hidden sizes, relu) with a tanh output times the action limit."""

    def __init__(self, cfg: ActorConfig):
        super().__init__()
        self.config = cfg
        self.obs_norm = RunningNorm(cfg.obs_dim, cfg.obs_clip, cfg.obs_norm)
        sizes = (cfg.obs_dim, *cfg.hidden)
        layers: list[nn.Module] = []
        for m, n in zip(sizes[:-1], sizes[1:]):
            layers += [nn.Linear(m, n), nn.ReLU()]
        layers.append(nn.Linear(sizes[-1], cfg.act_dim))
        self.net = nn.Sequential(*layers)

    def policy(self, obs_normed: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs_normed)) * self.config.act_limit

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(self.obs_norm(obs))


def build_actor(cfg: ActorConfig) -> nn.Module:
    if cfg.obs_dim <= 0 or cfg.act_dim <= 0:
        raise ValueError("the actor configuration needs obs_dim and act_dim (from the environment)")
    return DeepActor(cfg) if cfg.architecture is Architecture.DAN else SpikingActor(cfg)
