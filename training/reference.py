"""A plain per-timestep implementation of the PopSAN network, written as PopSAN's public code is.

It loops over timesteps and, inside, over layers, with one autograd node per operation; the neuron is
the paper's or, for an actor of Xylo's neuron model, Xylo's (bias on the voltage, lateral weights in
the current: lisan_deploy.config.NeuronModel), each written out as its equations read. It exists as
the independent baseline that the fast implementation in `neurons.py` is tested against (same spikes,
same gradients) and benchmarked against (`benchmarks/bench_training.py`). It takes its parameters from
a `SpikingActor`, so both run the very same weights.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from lisan_deploy.config import NeuronModel
from lisan_deploy.fixedpoint.encoder import Coding

from .actor import SpikingActor
from .surrogate import SpikeFunction, ThresholdST


def reference_policy(actor: SpikingActor, obs_normed: torch.Tensor, record: bool = False):
    cfg = actor.config
    a, beta, vth, win = cfg.current_decay, cfg.voltage_decay, cfg.threshold, cfg.surrogate_window
    xylo = cfg.neuron_model is NeuronModel.XYLO
    B = obs_normed.shape[0]
    stim = actor.encoder.stimulation(obs_normed)  # the receptive fields are shared code, the coding is not
    theta = actor.encoder.threshold
    enc_u = torch.zeros_like(stim)
    states = [[torch.zeros(B, layer.ff.out_features, dtype=obs_normed.dtype) for _ in range(3)]
              for layer in actor.layers]  # current, volt, spike per layer
    counts = 0
    trace = [[] for _ in actor.layers]
    for t in range(cfg.timesteps):
        if cfg.coding is Coding.POP:
            x = stim
        elif cfg.coding is Coding.POP_DET:  # PopSAN's deterministic encoder, one step at a time
            enc_u = enc_u + stim
            x = ThresholdST.apply(enc_u, theta)
            enc_u = enc_u - x * theta
        else:
            raise ValueError(f"the reference implements the pop and pop-det codings, not {cfg.coding.value!r}")
        for i, layer in enumerate(actor.layers):
            c, v, s = states[i]
            lat = layer.effective_lateral()
            if xylo:  # Xylo's neuron model: the lateral term in the current, the bias on the voltage
                c = c * a + F.linear(x, layer.ff.weight) + (0.0 if lat is None else F.linear(s, lat))
            else:
                c = c * a + F.linear(x, layer.ff.weight, layer.ff.bias)
            if cfg.reset.zeroes_voltage:
                v = v * beta * (1.0 - s) + c
            else:
                v = (v - s * vth) * beta + c
            if xylo:
                v = v + layer.ff.bias
            elif lat is not None:
                v = v + F.linear(s, lat)
            s = SpikeFunction.apply(v, vth, win, cfg.surrogate)
            states[i] = [c, v, s]
            trace[i].append(s)
            x = s
        counts = counts + x
    rates = (counts / cfg.timesteps).view(B, cfg.act_dim, cfg.decoder_pop)
    action = torch.tanh((rates * actor.decoder.weight).sum(-1) + actor.decoder.bias) * cfg.act_limit
    if record:
        return action, [torch.stack(tr) for tr in trace]
    return action


class ReferenceActor(torch.nn.Module):
    """Wraps a SpikingActor so that TD3 can train it through the plain per-timestep forward."""

    def __init__(self, actor: SpikingActor):
        super().__init__()
        self.inner = actor
        self.config = actor.config
        self.obs_norm = actor.obs_norm

    def policy(self, obs_normed: torch.Tensor) -> torch.Tensor:
        return reference_policy(self.inner, obs_normed)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.policy(self.obs_norm(obs))
