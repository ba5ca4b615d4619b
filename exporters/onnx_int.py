"""The integer ONNX model of a netlist: int8 weights, int32 state, timesteps unrolled, dynamic batch.

It computes exactly the equations of lisan_deploy/fixedpoint (every docstring there has its ONNX
counterpart here, line for line): float32 Mul/Add/Clip/Round for the observation; Abs, Mul, Div,
Min and Gather for the encoder table; MatMulInteger (uint8 spikes x int8 weights -> int32) for
synapses from spikes, int32 MatMul for graded input; Div (toward zero), Clip, Greater for the
neurons; Gather on the tanh table and one float32 Mul for the action. Tested bit-exact against
runtime/engine.py.

Inputs: `obs` float32 (batch, obs_dim). Outputs: `action` float32 (batch, act_dim), `action_int`
int32, and with `debug_outputs` every integer intermediate: obs_int, encoder (T, batch, M0), and per
layer l spikes_l, volts_l, currents_l (T, batch, N_l), counts, pre_activation.
"""

from __future__ import annotations

import numpy as np
import onnx

from lisan_deploy.fixedpoint.arith import ACTION_FRAC_BITS, DECAY_ONE, STATE_MAX
from lisan_deploy.netlist import Netlist

from .onnx_graph import FLOAT, INT32, UINT8, GraphBuilder

# (value, output name, element type, shape) of a debug output
Debug = list[tuple[str, str, int, list]]


def _i32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.int32)


def build_integer_onnx(netlist: Netlist, debug_outputs: bool = True) -> onnx.ModelProto:
    """The graph stage by stage (observation, encoder, each spiking layer, decoder), then its outputs:
    action and action_int, and with `debug_outputs` every stage's integer intermediates in order."""
    g = GraphBuilder("lisan_integer_actor")
    q = _observation(g, netlist.observation)
    debug: Debug = [(q, "obs_int", INT32, ["batch", netlist.obs_dim])]
    inputs = _encoder(g, netlist.encoder, q, debug)
    graded = netlist.encoder.coding.graded
    for li, layer in enumerate(netlist.layers):
        inputs = _spiking_layer(g, li, layer, inputs, graded and li == 0, debug)
    dec = netlist.decoder
    counts, p, y, action = _decoder(g, dec, inputs)
    g.output(action, "action", FLOAT, ["batch", dec.act_dim])
    g.output(y, "action_int", INT32, ["batch", dec.act_dim])
    if debug_outputs:
        debug += [(counts, "counts", INT32, ["batch", dec.act_dim * dec.pop]),
                  (p, "pre_activation", INT32, ["batch", dec.act_dim])]
        for value, name, et, shape in debug:
            g.output(value, name, et, shape)
    meta = {"netlist_content_hash": netlist.to_dict()["content_hash"], "format": "lisan-integer-onnx"}
    return g.model("lisan-deploy integer spiking actor (see docs/fixed-point.md)", meta)


def _observation(g: GraphBuilder, o) -> str:
    """The input `obs` and q = round_half_even(clip(float32(float32(x * gain) + offset), -q_max, q_max))."""
    obs = g.input("obs", FLOAT, ["batch", o.dim])
    t = g.op("Add", g.op("Mul", obs, g.const(o.gain, "obs_gain")), g.const(o.offset, "obs_offset"))
    lim = np.float32(o.q_max)
    t = g.op("Clip", t, g.const(np.array(-lim, np.float32)), g.const(np.array(lim, np.float32)))
    return g.op("Cast", g.op("Round", t), to=INT32)


def _rounded_shift(g: GraphBuilder, x: str, mult: str, shift: int) -> str:
    """(x mult + 2^(shift-1)) / 2^shift: a table index rounded half up (x mult is never negative)."""
    return g.op("Div", g.op("Add", g.op("Mul", x, mult), g.const(_i32(1 << (shift - 1)))), g.const(_i32(1 << shift)))


def _times_pow2(g: GraphBuilder, x: str, shift: int) -> str:
    """x 2^shift (x itself for shift 0)."""
    return g.op("Mul", x, g.const(_i32(1 << shift))) if shift else x


def _encoder(g: GraphBuilder, e, q: str, debug: Debug) -> list[str]:
    """The encoder's output at each timestep: A = TABLE[min((|q - M| S + 2^(R-1)) / 2^R, L - 1)] itself
    (pop), or integrate-and-fire spikes (pop-det: u += A; e = [u > THETA]; u -= THETA e)."""
    d = g.op("Abs", g.op("Sub", g.op("Unsqueeze", q, g.const(np.array([2], np.int64))),
                         g.const(e.centers, "enc_centers")))
    j = _rounded_shift(g, d, g.const(e.inv_width, "enc_inv_width"), e.index_shift)
    j = g.op("Min", j, g.const(_i32(e.table.size - 1)))
    a = g.op("Gather", g.const(e.table, "enc_table"), j, axis=0)
    a = g.op("Reshape", a, g.const(np.array([-1, e.size], np.int64)))
    if e.coding.graded:
        inputs = [a] * e.timesteps
    else:
        inputs, u = [], None
        theta = g.const(_i32(e.threshold))
        for _ in range(e.timesteps):
            u = a if u is None else g.op("Add", u, a)
            s = g.op("Cast", g.op("Greater", u, theta), to=INT32)
            u = g.op("Sub", u, g.op("Mul", s, theta))
            inputs.append(s)
    debug.append((g.stack(inputs), "encoder", INT32, [e.timesteps, "batch", e.size]))
    return inputs


def _spiking_layer(g: GraphBuilder, li: int, layer, inputs: list[str], graded_input: bool, debug: Debug) -> list[str]:
    """Layer li over all timesteps: its spikes, with spikes_li, volts_li and currents_li in `debug`."""
    state = (g.const(_i32(DECAY_ONE)), g.const(_i32(-STATE_MAX)), g.const(_i32(STATE_MAX)))
    bias = g.const(layer.bias, f"{layer.name}_bias")
    if graded_input:
        ff = _graded_feedforward(g, layer, inputs[0], bias, len(inputs))
    else:
        ff = _spike_feedforward(g, layer, inputs, bias)
    spikes, volts, currents = _neurons(g, layer, ff, state)
    for name, values in (("spikes", spikes), ("volts", volts), ("currents", currents)):
        debug.append((g.stack(values), f"{name}_{li}", INT32, [len(values), "batch", layer.size]))
    return spikes


def _graded_feedforward(g: GraphBuilder, layer, a: str, bias: str, timesteps: int) -> list[str]:
    """ff = div_trunc(W A 2^K, 2^s) + b with int32 MatMul, once: the input is the same at every step."""
    w = g.const(np.ascontiguousarray(layer.weights.T.astype(np.int32)), f"{layer.name}_weights")
    acc = _times_pow2(g, g.op("MatMul", a, w), layer.weight_shift)
    if layer.input_shift:
        acc = g.op("Div", acc, g.const(_i32(1 << layer.input_shift)))
    return [g.op("Add", acc, bias)] * timesteps


def _spike_feedforward(g: GraphBuilder, layer, inputs: list[str], bias: str) -> list[str]:
    """ff(t) = W x(t) 2^K + b with x binary: MatMulInteger of uint8 spikes and int8 weights."""
    w = g.const(np.ascontiguousarray(layer.weights.T), f"{layer.name}_weights")
    ff = [g.op("MatMulInteger", g.op("Cast", x, to=UINT8), w) for x in inputs]
    ff = [_times_pow2(g, f, layer.weight_shift) for f in ff]
    return [g.op("Add", f, bias) for f in ff]


def _neurons(g: GraphBuilder, layer, ff: list[str], state: tuple[str, str, str]) -> tuple[list, list, list]:
    """c(t) = sat(div_trunc(c(t-1) D_a, 4096) + ff(t)); v(t) = sat(c(t)) at t = 0, else the reset voltage
    plus c(t) (`_voltage`); o(t) = [v(t) > THETA]. The spikes, voltages and currents of every step."""
    decay_one, lo, hi = state
    da, db = g.const(_i32(layer.current_decay)), g.const(_i32(layer.voltage_decay))
    theta = g.const(layer.threshold, f"{layer.name}_threshold")
    lat = None
    if layer.lateral_topology.connects:
        lat = g.const(np.ascontiguousarray(layer.lateral_weights.T), f"{layer.name}_lateral")
    dec_r = g.const(layer.reset_decrement, f"{layer.name}_reset") if layer.reset.subtracts_threshold else None
    c = v = s = None
    spikes, volts, currents = [], [], []
    for f in ff:
        c = f if c is None else g.op("Add", g.op("Div", g.op("Mul", c, da), decay_one), f)
        c = g.op("Clip", c, lo, hi)
        v = c if v is None else _voltage(g, layer, v, s, c, (db, decay_one, lat, dec_r))
        v = g.op("Clip", v, lo, hi)
        s = g.op("Cast", g.op("Greater", v, theta), to=INT32)
        spikes.append(s)
        volts.append(v)
        currents.append(c)
    return spikes, volts, currents


def _voltage(g: GraphBuilder, layer, v: str, s: str, c: str, consts: tuple) -> str:
    """r + c before the clip, with r = div_trunc(v D_b, 4096) (1 - o) (hard reset) or
    div_trunc(v D_b, 4096) - R o (soft reset), plus W_N o(t-1) 2^K with lateral weights."""
    db, decay_one, lat, dec_r = consts
    r = g.op("Div", g.op("Mul", v, db), decay_one)
    if layer.reset.zeroes_voltage:
        r = g.op("Mul", r, g.op("Sub", g.const(_i32(1)), s))
    else:
        r = g.op("Sub", r, g.op("Mul", s, dec_r))
    if lat is not None:
        r = g.op("Add", r, _times_pow2(g, g.op("MatMulInteger", g.op("Cast", s, to=UINT8), lat), layer.weight_shift))
    return g.op("Add", r, c)


def _decoder(g: GraphBuilder, dec, inputs: list[str]) -> tuple[str, str, str, str]:
    """n = the last layer's spike counts; p = sum_k W n + B; i = sign(p) ((|p| R + 2^(f-1)) / 2^f);
    y = TABLE[clip(i) + L]; action = float32(y) float32(action_limit / 2^ACTION_FRAC_BITS).
    Returns counts, p, y and the action."""
    counts = g.sum(inputs)
    n3 = g.op("Reshape", counts, g.const(np.array([-1, dec.act_dim, dec.pop], np.int64)))
    p = g.op("ReduceSum", g.op("Mul", n3, g.const(dec.weights, "dec_weights")), g.const(np.array([-1], np.int64)),
             keepdims=0)
    p = g.op("Add", p, g.const(dec.bias, "dec_bias"))
    i = _rounded_shift(g, g.op("Abs", p), g.const(dec.index_mult, "dec_index_mult"), dec.index_shift)
    i = g.op("Mul", i, g.op("Sign", p))
    L = dec.half_table
    i = g.op("Add", g.op("Clip", i, g.const(_i32(-L)), g.const(_i32(L))), g.const(_i32(L)))
    y = g.op("Gather", g.const(dec.table, "dec_tanh_table"), i, axis=0)
    action = g.op("Mul", g.op("Cast", y, to=FLOAT),
                  g.const(np.array(dec.act_limit / (1 << ACTION_FRAC_BITS), np.float32)))
    return counts, p, y, action
