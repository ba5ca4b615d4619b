"""The float actor as plain numpy arrays: what quantization and the float ONNX graph start from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lisan_deploy.config import ActorConfig
from lisan_deploy.errors import LisanError


@dataclass(frozen=True)
class FloatLayer:
    weight: np.ndarray               # (N, M)
    bias: np.ndarray                 # (N,)
    lateral: np.ndarray | None       # (N, N) effective (masked) lateral weights, or None


@dataclass(frozen=True)
class FloatActorSpec:
    config: ActorConfig
    obs_mean: np.ndarray             # (obs_dim,) float64
    obs_var: np.ndarray              # (obs_dim,) float64
    enc_mean: np.ndarray             # (obs_dim, pop)
    enc_std: np.ndarray              # (obs_dim, pop)
    layers: tuple[FloatLayer, ...]
    dec_weight: np.ndarray           # (act_dim, pop)
    dec_bias: np.ndarray             # (act_dim,)


def spec_from_actor(actor) -> FloatActorSpec:
    """Read a training.actor.SpikingActor's parameters (torch) into numpy."""
    cfg: ActorConfig = actor.config
    if cfg.architecture != "spiking":
        raise LisanError(f"preset {cfg.preset!r} is not a spiking actor: only spiking actors export to a netlist")
    np_ = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    layers = []
    for layer in actor.layers:
        lat = layer.effective_lateral()
        layers.append(FloatLayer(np_(layer.ff.weight), np_(layer.ff.bias), None if lat is None else np_(lat)))
    if cfg.obs_norm:
        mean, var = np_(actor.obs_norm.mean), np_(actor.obs_norm.var)
    else:
        mean, var = np.zeros(cfg.obs_dim), None
    return FloatActorSpec(cfg, mean, var, np_(actor.encoder.mean)[0], np_(actor.encoder.std)[0], tuple(layers),
                          np_(actor.decoder.weight), np_(actor.decoder.bias))
