"""A torch actor's parameters read into the numpy float specification (lisan_deploy/float_spec.py) that
the quantizer, the float ONNX graph and NIR start from."""

from __future__ import annotations

import numpy as np

from lisan_deploy.config import ActorConfig, Architecture
from lisan_deploy.errors import LisanError
from lisan_deploy.float_spec import FloatActorSpec, FloatLayer, FloatMLPSpec


def _numpy(t) -> np.ndarray:
    return t.detach().cpu().double().numpy()


def _obs_stats(actor, norm=None) -> tuple[np.ndarray, np.ndarray | None]:
    if actor.config.obs_norm:
        norm = actor.obs_norm if norm is None else norm
        return _numpy(norm.mean), _numpy(norm.var)
    return np.zeros(actor.config.obs_dim), None


def spec_from_actor(actor, norm=None) -> FloatActorSpec:
    """Read a training.actor.SpikingActor's parameters (torch) into numpy. `norm`: the observation
    statistics to fold in (default the actor's own; TD3's target actor uses the live actor's)."""
    cfg: ActorConfig = actor.config
    if cfg.architecture is not Architecture.SPIKING:
        raise LisanError(f"preset {cfg.preset!r} is not a spiking actor: a netlist, the integer ONNX model and "
                         "NIR take spiking actors; a DAN actor exports to float ONNX (mlp_spec_from_actor)")
    np_ = _numpy
    layers = []
    for layer in actor.layers:
        lat = layer.effective_lateral()
        layers.append(FloatLayer(np_(layer.ff.weight), np_(layer.ff.bias), None if lat is None else np_(lat)))
    mean, var = _obs_stats(actor, norm)
    return FloatActorSpec(cfg, mean, var, np_(actor.encoder.mean)[0], np_(actor.encoder.std)[0], tuple(layers),
                          np_(actor.decoder.weight), np_(actor.decoder.bias))


def mlp_spec_from_actor(actor) -> FloatMLPSpec:
    """Read a training.actor.DeepActor's (DAN's) parameters (torch) into numpy."""
    cfg: ActorConfig = actor.config
    if cfg.architecture is not Architecture.DAN:
        raise LisanError(f"preset {cfg.preset!r} is a spiking actor, not a DAN (MLP) actor: "
                         "read it with spec_from_actor")
    linears = [m for m in actor.net if hasattr(m, "weight")]
    mean, var = _obs_stats(actor)
    return FloatMLPSpec(cfg, mean, var, tuple(_numpy(m.weight) for m in linears),
                        tuple(_numpy(m.bias) for m in linears))
