"""The float actor as plain numpy arrays: what quantization and the float ONNX graph start from.

A spiking actor reads into a `FloatActorSpec` (`spec_from_actor`: the netlist, the integer and float ONNX
models and NIR start from it); a DAN actor (an MLP, no spikes) into a `FloatMLPSpec` (`mlp_spec_from_actor`:
its float ONNX model only)."""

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


@dataclass(frozen=True)
class FloatMLPSpec:
    """A DAN actor: action = act_limit * tanh(W_L relu(... relu(W_1 z + b_1) ...) + b_L), z normalised."""
    config: ActorConfig
    obs_mean: np.ndarray             # (obs_dim,) float64
    obs_var: np.ndarray | None       # (obs_dim,) float64, None without observation normalisation
    weights: tuple[np.ndarray, ...]  # (N_out, N_in) per layer, the last one to the action
    biases: tuple[np.ndarray, ...]


def _numpy(t) -> np.ndarray:
    return t.detach().cpu().double().numpy()


def _obs_stats(actor) -> tuple[np.ndarray, np.ndarray | None]:
    if actor.config.obs_norm:
        return _numpy(actor.obs_norm.mean), _numpy(actor.obs_norm.var)
    return np.zeros(actor.config.obs_dim), None


def spec_from_actor(actor) -> FloatActorSpec:
    """Read a training.actor.SpikingActor's parameters (torch) into numpy."""
    cfg: ActorConfig = actor.config
    if cfg.architecture != "spiking":
        raise LisanError(f"preset {cfg.preset!r} is not a spiking actor: a netlist, the integer ONNX model and "
                         "NIR take spiking actors; a DAN actor exports to float ONNX (mlp_spec_from_actor)")
    np_ = _numpy
    layers = []
    for layer in actor.layers:
        lat = layer.effective_lateral()
        layers.append(FloatLayer(np_(layer.ff.weight), np_(layer.ff.bias), None if lat is None else np_(lat)))
    mean, var = _obs_stats(actor)
    return FloatActorSpec(cfg, mean, var, np_(actor.encoder.mean)[0], np_(actor.encoder.std)[0], tuple(layers),
                          np_(actor.decoder.weight), np_(actor.decoder.bias))


def mlp_spec_from_actor(actor) -> FloatMLPSpec:
    """Read a training.actor.DeepActor's (DAN's) parameters (torch) into numpy."""
    cfg: ActorConfig = actor.config
    if cfg.architecture != "dan":
        raise LisanError(f"preset {cfg.preset!r} is a spiking actor, not a DAN (MLP) actor: read it with spec_from_actor")
    linears = [m for m in actor.net if hasattr(m, "weight")]
    mean, var = _obs_stats(actor)
    return FloatMLPSpec(cfg, mean, var, tuple(_numpy(m.weight) for m in linears), tuple(_numpy(m.bias) for m in linears))
