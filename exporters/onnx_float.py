"""A float32 ONNX model of the float actor: for comparison with the integer model, and a DAN actor's only export.

The same equations as training/ (encoders.py, neurons.py, decoder.py; actor.py's DeepActor for DAN),
written with ONNX float ops; it is built from the actor's parameters rather than traced, so it needs no
torch exporter. Input `obs` float32 (batch, obs_dim); outputs `action` (batch, act_dim) and, for a
spiking actor, per layer `spikes_l` (T, batch, N).
"""

from __future__ import annotations

import numpy as np
import onnx

from lisan_deploy.config import OBS_NORM_EPS
from lisan_deploy.errors import LisanError
from lisan_deploy.float_spec import FloatActorSpec, FloatMLPSpec

from .onnx_graph import FLOAT, GraphBuilder


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _normalised(g: GraphBuilder, spec: FloatActorSpec | FloatMLPSpec) -> str:
    """The input `obs`, normalised as the actor does: clip((x - mean) / sqrt(var + eps), -clip, clip)."""
    cfg = spec.config
    z = g.input("obs", FLOAT, ["batch", cfg.obs_dim])
    if cfg.obs_norm:
        z = g.op("Div", g.op("Sub", z, g.const(_f32(spec.obs_mean), "obs_mean")),
                 g.const(_f32(np.sqrt(spec.obs_var + OBS_NORM_EPS)), "obs_std"))
        z = g.op("Clip", z, g.const(_f32(-cfg.obs_clip)), g.const(_f32(cfg.obs_clip)))
    return z


def build_mlp_onnx(spec: FloatMLPSpec) -> onnx.ModelProto:
    """A DAN actor: relu hidden layers, tanh output times the action limit."""
    cfg = spec.config
    if cfg.coding.counts:
        raise LisanError("coding count: the float ONNX model carries the receptive fields' codings (pop-det, pop); "
                         "a count-coded actor deploys on Xylo (the xylo target)")
    g = GraphBuilder("lisan_float_actor")
    x = _normalised(g, spec)
    last = len(spec.weights) - 1
    for li, (w, b) in enumerate(zip(spec.weights, spec.biases)):
        x = g.op("Add", g.op("MatMul", x, g.const(_f32(w.T), f"w{li}")), g.const(_f32(b), f"b{li}"))
        if li < last:
            x = g.op("Relu", x)
    action = g.op("Mul", g.op("Tanh", x), g.const(_f32(cfg.act_limit)))
    g.output(action, "action", FLOAT, ["batch", cfg.act_dim])
    return g.model("lisan-deploy float DAN actor (MLP)", {"format": "lisan-float-onnx", "preset": cfg.preset})


def build_float_onnx(spec: FloatActorSpec | FloatMLPSpec) -> onnx.ModelProto:
    if isinstance(spec, FloatMLPSpec):
        return build_mlp_onnx(spec)
    cfg = spec.config
    if cfg.coding.counts:
        raise LisanError("coding count: the float ONNX model carries the receptive fields' codings (pop-det, pop); "
                         "a count-coded actor deploys on Xylo (the xylo target)")
    if cfg.hidden_max_spikes > 1:
        raise LisanError(f"hidden_max_spikes {cfg.hidden_max_spikes}: the float ONNX model fires one spike a step; "
                         "an actor of bursting neurons deploys on Xylo (the xylo target)")
    cfg.require_papers_neuron("the float ONNX model")
    g = GraphBuilder("lisan_float_actor")
    T = cfg.timesteps
    z = _normalised(g, spec)
    # A = exp(-0.5 (z - mu)^2 / sigma^2)
    diff = g.op("Sub", g.op("Unsqueeze", z, g.const(np.array([2], np.int64))), g.const(_f32(spec.enc_mean), "enc_mean"))
    a = g.op("Exp", g.op("Div", g.op("Mul", g.op("Mul", diff, diff), g.const(_f32(-0.5))),
                         g.const(_f32(spec.enc_std ** 2), "enc_var")))
    a = g.op("Reshape", a, g.const(np.array([-1, cfg.in_pop_dim], np.int64)))
    if cfg.coding.graded:
        inputs = [a] * T
    else:
        inputs, u, theta = [], None, g.const(_f32(cfg.encoder_threshold))
        for _ in range(T):
            u = a if u is None else g.op("Add", u, a)
            s = g.op("Cast", g.op("Greater", u, theta), to=FLOAT)
            u = g.op("Sub", u, g.op("Mul", s, theta))
            inputs.append(s)
    ca, cb, vth = g.const(_f32(cfg.current_decay)), g.const(_f32(cfg.voltage_decay)), g.const(_f32(cfg.threshold))
    one = g.const(_f32(1.0))
    for li, layer in enumerate(spec.layers):
        w = g.const(_f32(layer.weight.T), f"w{li}")
        b = g.const(_f32(layer.bias), f"b{li}")
        lat = g.const(_f32(layer.lateral.T), f"lat{li}") if layer.lateral is not None else None
        c = v = s = None
        spikes = []
        for t in range(T):
            ff = g.op("Add", g.op("MatMul", inputs[t], w), b)
            c = ff if c is None else g.op("Add", g.op("Mul", c, ca), ff)
            if v is None:
                v = c
            else:
                if cfg.reset.zeroes_voltage:
                    r = g.op("Mul", g.op("Mul", v, cb), g.op("Sub", one, s))
                else:
                    r = g.op("Mul", g.op("Sub", v, g.op("Mul", s, vth)), cb)
                v = g.op("Add", r, c)
                if lat is not None:
                    v = g.op("Add", v, g.op("MatMul", s, lat))
            s = g.op("Cast", g.op("Greater", v, vth), to=FLOAT)
            spikes.append(s)
        inputs = spikes
        g.output(g.stack(spikes), f"spikes_{li}", FLOAT, [T, "batch", len(layer.bias)])
    rates = g.op("Reshape", g.op("Div", g.sum(inputs), g.const(_f32(T))),
                 g.const(np.array([-1, cfg.act_dim, cfg.decoder_pop], np.int64)))
    pre = g.op("Add", g.op("ReduceSum", g.op("Mul", rates, g.const(_f32(spec.dec_weight), "dec_w")),
                           g.const(np.array([-1], np.int64)), keepdims=0), g.const(_f32(spec.dec_bias), "dec_b"))
    action = g.op("Mul", g.op("Tanh", pre), g.const(_f32(cfg.act_limit)))
    g.output(action, "action", FLOAT, ["batch", cfg.act_dim])
    return g.model("lisan-deploy float spiking actor", {"format": "lisan-float-onnx", "preset": cfg.preset})
