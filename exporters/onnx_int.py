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


def _i32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.int32)


def build_integer_onnx(netlist: Netlist, debug_outputs: bool = True) -> onnx.ModelProto:
    g = GraphBuilder("lisan_integer_actor")
    o, e, dec = netlist.observation, netlist.encoder, netlist.decoder
    T = e.timesteps
    debug: list[tuple[str, str, int, list]] = []

    def stack_time(values: list[str]) -> str:
        axis0 = g.const(np.array([0], np.int64))
        return g.op("Concat", *[g.op("Unsqueeze", v, axis0) for v in values], axis=0)

    # Observation: q = round_half_even(clip(float32(float32(x * gain) + offset), -q_max, q_max))
    obs = g.input("obs", FLOAT, ["batch", o.dim])
    t = g.op("Add", g.op("Mul", obs, g.const(o.gain, "obs_gain")), g.const(o.offset, "obs_offset"))
    lim = np.float32(o.q_max)
    t = g.op("Clip", t, g.const(np.array(-lim, np.float32)), g.const(np.array(lim, np.float32)))
    q = g.op("Cast", g.op("Round", t), to=INT32)
    debug.append((q, "obs_int", INT32, ["batch", o.dim]))

    # Encoder stimulation: A = TABLE[min((|q - M| S + 2^(R-1)) / 2^R, L - 1)]
    d = g.op("Abs", g.op("Sub", g.op("Unsqueeze", q, g.const(np.array([2], np.int64))), g.const(e.centers, "enc_centers")))
    j = g.op("Div", g.op("Add", g.op("Mul", d, g.const(e.inv_width, "enc_inv_width")), g.const(_i32(1 << (e.index_shift - 1)))),
             g.const(_i32(1 << e.index_shift)))
    j = g.op("Min", j, g.const(_i32(e.table.size - 1)))
    a = g.op("Gather", g.const(e.table, "enc_table"), j, axis=0)
    a = g.op("Reshape", a, g.const(np.array([-1, e.size], np.int64)))

    if e.coding == "pop":
        inputs = [a] * T
    else:  # pop-det: u += A; e = [u > THETA]; u -= THETA e
        inputs, u = [], None
        theta = g.const(_i32(e.threshold))
        for _ in range(T):
            u = a if u is None else g.op("Add", u, a)
            s = g.op("Cast", g.op("Greater", u, theta), to=INT32)
            u = g.op("Sub", u, g.op("Mul", s, theta))
            inputs.append(s)
    debug.append((stack_time(inputs), "encoder", INT32, [T, "batch", e.size]))

    # Spiking layers.
    four096, smax = g.const(_i32(DECAY_ONE)), (g.const(_i32(-STATE_MAX)), g.const(_i32(STATE_MAX)))
    graded = e.coding == "pop"
    for li, layer in enumerate(netlist.layers):
        n = layer.size
        bias = g.const(layer.bias, f"{layer.name}_bias")
        if graded:  # ff = div_trunc(W A, 2^s) + b, once: the input is the same at every step
            w = g.const(np.ascontiguousarray(layer.weights.T.astype(np.int32)), f"{layer.name}_weights")
            acc = g.op("MatMul", inputs[0], w)
            if layer.weight_shift:
                acc = g.op("Mul", acc, g.const(_i32(1 << layer.weight_shift)))
            if layer.input_shift:
                acc = g.op("Div", acc, g.const(_i32(1 << layer.input_shift)))
            ff = [g.op("Add", acc, bias)] * T
        else:  # ff = W x + b with x binary: uint8 spikes x int8 weights
            w = g.const(np.ascontiguousarray(layer.weights.T), f"{layer.name}_weights")
            ff = [g.op("MatMulInteger", g.op("Cast", x, to=UINT8), w) for x in inputs]
            if layer.weight_shift:
                ff = [g.op("Mul", f, g.const(_i32(1 << layer.weight_shift))) for f in ff]
            ff = [g.op("Add", f, bias) for f in ff]
        graded = False
        da, db = g.const(_i32(layer.current_decay)), g.const(_i32(layer.voltage_decay))
        theta = g.const(layer.threshold, f"{layer.name}_threshold")
        lat = None
        if layer.lateral_topology != "none":
            lat = g.const(np.ascontiguousarray(layer.lateral_weights.T), f"{layer.name}_lateral")
        dec_r = g.const(layer.reset_decrement, f"{layer.name}_reset") if layer.reset.subtracts_threshold else None
        c = v = s = None
        spikes, volts, currents = [], [], []
        for step in range(T):
            # c(t) = sat(div_trunc(c(t-1) D_a, 4096) + ff(t))
            c = ff[step] if c is None else g.op("Add", g.op("Div", g.op("Mul", c, da), four096), ff[step])
            c = g.op("Clip", c, *smax)
            if v is None:
                v = c
            else:
                r = g.op("Div", g.op("Mul", v, db), four096)
                if layer.reset.zeroes_voltage:  # r = div_trunc(v D_b, 4096) (1 - o)
                    r = g.op("Mul", r, g.op("Sub", g.const(_i32(1)), s))
                else:                      # r = div_trunc(v D_b, 4096) - R o
                    r = g.op("Sub", r, g.op("Mul", s, dec_r))
                if lat is not None:        # + W_N o(t-1) 2^K
                    latsum = g.op("MatMulInteger", g.op("Cast", s, to=UINT8), lat)
                    if layer.weight_shift:
                        latsum = g.op("Mul", latsum, g.const(_i32(1 << layer.weight_shift)))
                    r = g.op("Add", r, latsum)
                v = g.op("Add", r, c)
            v = g.op("Clip", v, *smax)
            s = g.op("Cast", g.op("Greater", v, theta), to=INT32)
            spikes.append(s)
            volts.append(v)
            currents.append(c)
        inputs = spikes
        for name, values in (("spikes", spikes), ("volts", volts), ("currents", currents)):
            debug.append((stack_time(values), f"{name}_{li}", INT32, [T, "batch", n]))

    # Decoder: p = sum_k W n + B; i = sign(p) ((|p| R + 2^(f-1)) / 2^f); y = TABLE[clip(i) + L]
    counts = inputs[0]
    for s in inputs[1:]:
        counts = g.op("Add", counts, s)
    n3 = g.op("Reshape", counts, g.const(np.array([-1, dec.act_dim, dec.pop], np.int64)))
    p = g.op("ReduceSum", g.op("Mul", n3, g.const(dec.weights, "dec_weights")), g.const(np.array([-1], np.int64)),
             keepdims=0)
    p = g.op("Add", p, g.const(dec.bias, "dec_bias"))
    i = g.op("Div", g.op("Add", g.op("Mul", g.op("Abs", p), g.const(dec.index_mult, "dec_index_mult")),
                         g.const(_i32(1 << (dec.index_shift - 1)))), g.const(_i32(1 << dec.index_shift)))
    i = g.op("Mul", i, g.op("Sign", p))
    L = dec.half_table
    i = g.op("Add", g.op("Clip", i, g.const(_i32(-L)), g.const(_i32(L))), g.const(_i32(L)))
    y = g.op("Gather", g.const(dec.table, "dec_tanh_table"), i, axis=0)
    action = g.op("Mul", g.op("Cast", y, to=FLOAT), g.const(np.array(dec.act_limit / (1 << ACTION_FRAC_BITS), np.float32)))
    g.output(action, "action", FLOAT, ["batch", dec.act_dim])
    g.output(y, "action_int", INT32, ["batch", dec.act_dim])
    if debug_outputs:
        debug += [(counts, "counts", INT32, ["batch", dec.act_dim * dec.pop]), (p, "pre_activation", INT32, ["batch", dec.act_dim])]
        for value, name, et, shape in debug:
            g.output(value, name, et, shape)
    meta = {"netlist_content_hash": netlist.to_dict()["content_hash"], "format": "lisan-integer-onnx"}
    return g.model("lisan-deploy integer spiking actor (see docs/fixed-point.md)", meta)
