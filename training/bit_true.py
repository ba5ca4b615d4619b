"""The bit-true fixed-point forward: a float SpikingActor computed exactly as its integer netlist runs.

docs/fixed-point.md defines the integer actor; `exporters/quantize.py` turns float parameters into its
integers (numpy) and `runtime/engine.py` runs them. This module does both in torch, on every call, from
the actor's current float parameters and a `FixedPointConfig` (weight width, the exponent K of each
spiking layer), so that TD3 or distillation can train the integer actor itself:

    values     every observation integer, encoder spike, current, voltage, spike, count, pre-activation
               and `action_int` is the engine's, and the action is the engine's float32 bits
               (tests/test_bit_true.py compares every integer, for every export configuration the ONNX
               tests cover);
    gradients  straight through the roundings: a quantized weight passes its gradient to the float
               weight it came from (the scales s_i count as constants), a truncating decay x D / 4096
               passes d/dx = D / 4096, the encoder table passes the Gaussian's derivative at the
               quantized observation, the tanh table tanh's at the quantized pre-activation. The spike
               keeps the float model's rectangular surrogate (LISAN eq. 9), evaluated on the integer
               voltage in float units v / (s_i 2^K): the backward of every spiking layer is the float
               layer's closed-form backward (`neurons.recurrence_backward`, native where built) run on
               the integer layer's spikes and voltages, with the 12-bit decays.

Exactness of the arithmetic: the integers live in float64 tensors (int64 where they index a table).
Every state is below 2^21 in magnitude, a decay product x D / 4096 needs at most 33 significant bits,
truncation and sums of such integers are exact below 2^53; the feed-forward products W x are done in
float32 where the bound analysis' condition (row sum of |W| times the input maximum below 2^24) holds,
as the engine does, else in float64. So float64 here computes the int32 equations bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from lisan_deploy.config import OBS_NORM_EPS, FixedPointConfig
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.reset import Reset
from lisan_deploy.fixedpoint.arith import ACTION_FRAC_BITS, DECAY_ONE, INT32_MAX, STATE_MAX, quantize_decay, symmetric_limit

from .neurons import NeuronParams, SpikingRecurrence, recurrence_backward


# -- straight-through value replacement ------------------------------------------------------------
class _ValueOf(torch.autograd.Function):
    """Forward: `value`, exactly. Backward: the gradient goes to `carrier` unchanged."""

    @staticmethod
    def forward(ctx, carrier, value):
        return value.clone()

    @staticmethod
    def backward(ctx, grad):
        return grad, None


def straight_through(carrier: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
    """`value` in the forward pass, `carrier`'s gradient path in the backward (x + (y - x).detach() is
    not exact in floating point; this is)."""
    return _ValueOf.apply(carrier, value) if carrier.requires_grad else value


# -- the integers of one actor, quantized in torch ----------------------------------------------------
@dataclass
class IntegerLayer:
    """One spiking layer's integers (float64 tensors holding integers) and its gradient carriers."""

    name: str
    weights: torch.Tensor         # (N, M) integer mantissas, in the exact matmul dtype
    bias: torch.Tensor            # (N,) float64
    threshold: torch.Tensor       # (N,) float64
    spike_matrix: torch.Tensor | None   # (N, N) float32 integers: (W_N 2^K - diag(R))^T, what o(t-1) adds to v(t)
    state_scale: torch.Tensor     # (N,) float64: s_i 2^K, integer units per float unit
    current_decay: int            # D_a
    voltage_decay: int            # D_b
    hard_reset: bool
    input_shift: int              # s
    weight_shift: int             # K
    lateral: torch.Tensor | None        # (N, N) float64 integer lateral mantissas (for tests)
    reset_decrement: torch.Tensor | None  # (N,) float64 R (for tests)
    weight_grad: torch.Tensor     # (N, M) float32: W's dequantized value, carrying W's gradient
    bias_grad: torch.Tensor       # (N,) carrying b's gradient
    lateral_grad: torch.Tensor | None  # (N, N) float32 dequantized W_N, carrying W_N's gradient
    params: NeuronParams          # the float neuron with the 12-bit decays, for the backward


@dataclass
class IntegerActor:
    """Every integer of a netlist, from the float actor's parameters (mirrors exporters/quantize.py)."""

    gain: torch.Tensor            # (obs_dim,) float32
    offset: torch.Tensor          # (obs_dim,) float32
    q_max: int
    centers: torch.Tensor         # (obs_dim, pop) float64
    inv_width: torch.Tensor       # (obs_dim, pop) float64
    index_shift: int              # R
    gauss_table: torch.Tensor     # (L,) int64
    enc_threshold: int            # THETA
    layers: list[IntegerLayer]
    dec_weights: torch.Tensor     # (act_dim, pop) int64
    dec_bias: torch.Tensor        # (act_dim,) int64
    dec_scale: torch.Tensor       # (act_dim,) float64
    index_mult: torch.Tensor      # (act_dim,) int64
    dec_shift: int                # f
    tanh_table: torch.Tensor      # (2L + 1,) int64
    action_step: torch.Tensor     # float32 scalar: action_limit / 2^14


_TABLES: dict[str, torch.Tensor] = {}


def _table(name: str, build) -> torch.Tensor:
    """The encoder's Gaussian and the decoder's tanh table (fixed by the format), built once."""
    if name not in _TABLES:
        _TABLES[name] = torch.from_numpy(build().astype(np.int64))
    return _TABLES[name]


def _round(x: torch.Tensor) -> torch.Tensor:
    return torch.round(x)  # half to even, as np.rint


def quantize(actor, fp: FixedPointConfig, norm=None) -> IntegerActor:
    """The integers of `actor` at `fp`, computed as exporters/quantize.py computes them (same float64
    operations in the same order, so the same integers; tests/test_bit_true.py compares them).
    `norm`: the observation statistics to fold in (default the actor's own)."""
    from lisan_deploy.exporters.quantize import (GAUSS_TABLE_FRAC_BITS, OBS_FRAC_BITS, STIM_BITS, TANH_TABLE_FRAC_BITS,
                                    gaussian_table, observation_clip, tanh_table)

    cfg = actor.config
    if len(fp.weight_shifts) != len(actor.layers):
        raise LisanError(f"fixed-point configuration has {len(fp.weight_shifts)} weight exponents for "
                         f"{len(actor.layers)} spiking layers")
    norm = actor.obs_norm if norm is None else norm
    d64 = lambda t: t.detach().double()  # noqa: E731
    mu, sigma = d64(actor.encoder.mean)[0], d64(actor.encoder.std)[0]

    # observation: folded normalisation
    F = OBS_FRAC_BITS
    mean = d64(norm.mean) if cfg.obs_norm else torch.zeros(cfg.obs_dim, dtype=torch.float64)
    inv_std = 1.0 / torch.sqrt(d64(norm.var) + OBS_NORM_EPS) if cfg.obs_norm else torch.ones_like(mean)
    gain = (inv_std * (1 << F)).float()
    offset = (-mean * gain.double()).float()
    clip = observation_clip(cfg, mu.numpy(), sigma.numpy())
    q_max = int(round(clip * (1 << F)))

    # encoder
    centers = _round(mu * (1 << F))
    width = sigma.abs()
    if bool((width < 1e-6).any()):
        raise LisanError("a receptive field has (almost) zero width: cannot quantize the encoder")
    d_max = q_max + int(centers.abs().max())
    factor = 2.0 ** (GAUSS_TABLE_FRAC_BITS - F) / width
    f_max = float(factor.max())
    shift = 20
    while shift > 1 and d_max * np.rint(f_max * 2 ** shift) + 2 ** (shift - 1) > INT32_MAX:
        shift -= 1
    inv_width = _round(factor * 2 ** shift)

    # spiking layers
    limit = symmetric_limit(fp.bits)
    layers = []
    for i, (layer, K) in enumerate(zip(actor.layers, fp.weight_shifts)):
        name = f"hidden{i + 1}" if i < len(cfg.hidden) else "output"
        input_shift = STIM_BITS if (i == 0 and cfg.coding == "pop") else 0
        w, b = d64(layer.ff.weight), d64(layer.ff.bias)
        lat_float = layer.effective_lateral()
        m = torch.maximum(w.abs().amax(1), b.abs())
        if lat_float is not None:
            m = torch.maximum(m, d64(lat_float).abs().amax(1))
        scale = limit / torch.clamp_min(m, 1e-12)
        state_scale = scale * (1 << K)
        q = lambda x: _round(x * scale[:, None]).clamp_(-limit, limit)  # noqa: E731
        wq = q(w)
        row_max = int(wq.abs().sum(1).max()) * (1 << input_shift)
        exact = torch.float32 if row_max < 2 ** 24 else torch.float64
        threshold = _round(cfg.threshold * state_scale)
        n = wq.shape[0]
        spike_matrix = torch.zeros(n, n, dtype=torch.float64)
        lat_q = decrement = lat_grad = None
        if lat_float is not None:
            lat_q = q(d64(lat_float))
            spike_matrix += lat_q * (1 << K)
            lat_grad = straight_through(lat_float, (lat_q / scale[:, None]).float())
        if cfg.reset.subtracts_threshold:
            decrement = _round(cfg.threshold * state_scale * cfg.voltage_decay)
            spike_matrix -= torch.diag(decrement)
        da, db = quantize_decay(cfg.current_decay), quantize_decay(cfg.voltage_decay)
        layers.append(IntegerLayer(
            name=name, weights=wq.to(exact), bias=_round(b * state_scale), threshold=threshold,
            spike_matrix=spike_matrix.t().float().contiguous() if (lat_q is not None or decrement is not None) else None,
            state_scale=state_scale, current_decay=da, voltage_decay=db, hard_reset=cfg.reset.zeroes_voltage,
            input_shift=input_shift, weight_shift=K, lateral=lat_q, reset_decrement=decrement,
            weight_grad=straight_through(layer.ff.weight, (wq / scale[:, None]).float()),
            bias_grad=layer.ff.bias, lateral_grad=lat_grad,
            params=NeuronParams(da / DECAY_ONE, db / DECAY_ONE, cfg.threshold, cfg.surrogate_window, cfg.reset,
                                cfg.surrogate)))

    # decoder
    T = cfg.timesteps
    wd, bd = d64(actor.decoder.weight), d64(actor.decoder.bias)
    dec_scale = limit / torch.clamp_min(wd.abs().amax(1), 1e-12)
    dw = _round(wd * dec_scale[:, None]).clamp_(-limit, limit)
    db_ = _round(bd * T * dec_scale)
    p_max = int((dw.abs().sum(1) * T + db_.abs()).max())
    mult = lambda f: _round(2.0 ** (f + TANH_TABLE_FRAC_BITS) / (T * dec_scale))  # noqa: E731
    dshift = 24
    while dshift > 1 and p_max * float(mult(dshift).max()) + 2 ** (dshift - 1) > INT32_MAX:
        dshift -= 1
    return IntegerActor(
        gain=gain, offset=offset, q_max=q_max, centers=centers, inv_width=inv_width, index_shift=shift,
        gauss_table=_table("gauss", gaussian_table),
        enc_threshold=int(round(cfg.encoder_threshold * (1 << STIM_BITS))), layers=layers,
        dec_weights=dw.long(), dec_bias=db_.long(), dec_scale=dec_scale, index_mult=mult(dshift).long(),
        dec_shift=dshift, tanh_table=_table("tanh", tanh_table),
        action_step=torch.tensor(np.float32(cfg.act_limit / (1 << ACTION_FRAC_BITS))))


# -- the integer stages (no gradient) -----------------------------------------------------------------
def quantize_observation(ia: IntegerActor, obs: torch.Tensor) -> torch.Tensor:
    """(B, obs_dim) float -> q, float64 integers: round_half_even(clip(float32(float32(x g) + h)))."""
    t = torch.add(torch.mul(obs.to(torch.float32), ia.gain), ia.offset)
    lim = float(np.float32(ia.q_max))
    return torch.round(t.clamp_(-lim, lim)).double()


def encoder_integers(ia: IntegerActor, q: torch.Tensor, coding: str, T: int) -> tuple[torch.Tensor, torch.Tensor]:
    """q -> (stimulation A (B, M) int64, encoder output (T, B, M) float32: spikes, or A for `pop`)."""
    d = (q[:, :, None] - ia.centers[None]).abs_()
    j = torch.floor((d * ia.inv_width + (1 << (ia.index_shift - 1))) / (1 << ia.index_shift))
    j = j.clamp_(max=ia.gauss_table.numel() - 1).long().reshape(q.shape[0], -1)
    a = ia.gauss_table[j]
    if coding == "pop":
        return a, a.float().unsqueeze(0).expand(T, *a.shape)
    theta = ia.enc_threshold
    t = torch.arange(1, T + 1, dtype=torch.int64).view(-1, 1, 1)
    n = (torch.div(t * a + (theta - 1), theta, rounding_mode="floor") - 1).clamp_(min=0)  # ceil(tA/THETA) - 1
    return a, torch.diff(n, dim=0, prepend=torch.zeros_like(n[:1])).float()


def layer_integers(layer: IntegerLayer, x: torch.Tensor, currents: bool = False):
    """Inputs (T, B, M) in float units (spikes 0/1, or A / 2^s for graded input) -> spikes (T, B, N)
    float32 and voltages (T, B, N) float64 integers (with `currents`, also the currents): the equations
    of lisan_deploy/fixedpoint/lif.py, all integers, saturation applied at every step. The spike matrix
    product is float32, exact as in the engine (the bound analysis keeps its sums below 2^24)."""
    return _integer_recurrence(layer, _integer_feedforward(layer, x), currents)


def _integer_feedforward(layer: IntegerLayer, x: torch.Tensor) -> torch.Tensor:
    """ff(t) = div_trunc(W x(t) 2^K, 2^s) + b for all timesteps, (T, B, N) float64 integers."""
    T, B, M = x.shape
    xi = x * (1 << layer.input_shift) if layer.input_shift else x
    if T > 1 and x.stride(0) == 0:  # graded input, the same at every timestep
        acc = (xi[0].to(layer.weights.dtype) @ layer.weights.t()).double().unsqueeze(0).expand(T, B, -1)
    else:
        acc = (xi.reshape(T * B, M).to(layer.weights.dtype) @ layer.weights.t()).double().view(T, B, -1)
    if layer.weight_shift:
        acc = acc * (1 << layer.weight_shift)
    if layer.input_shift:
        acc = torch.trunc(acc / (1 << layer.input_shift))
    return acc + layer.bias


def _integer_recurrence(layer: IntegerLayer, ff: torch.Tensor, currents: bool):
    """The integer recurrence of `layer_integers`, one set of torch operations per timestep. (A native int32
    loop was tried: no faster at these sizes, where the per-step spike-matrix product dominates.)"""
    da, db = layer.current_decay / DECAY_ONE, layer.voltage_decay / DECAY_ONE
    T = ff.shape[0]
    spikes = torch.empty(ff.shape, dtype=torch.float32)
    volts = torch.empty(ff.shape, dtype=torch.float64)
    cur = torch.empty(ff.shape, dtype=torch.float64) if currents else None
    m = layer.spike_matrix
    c = v = None
    for t in range(T):
        if t == 0:
            c = ff[0].clamp(-STATE_MAX, STATE_MAX)
            v = volts[0]
            v.copy_(c)
        else:
            c = torch.trunc(c.mul_(da)).add_(ff[t]).clamp_(-STATE_MAX, STATE_MAX)
            v = volts[t]
            torch.mul(volts[t - 1], db, out=v).trunc_()
            o = spikes[t - 1]
            if layer.hard_reset:
                v.mul_(1.0 - o)
            if m is not None:
                v.add_(o @ m)
            v.add_(c).clamp_(-STATE_MAX, STATE_MAX)
        torch.gt(v, layer.threshold, out=spikes[t])
        if cur is not None:
            cur[t] = c
    return (spikes, volts, cur) if currents else (spikes, volts)


def decoder_integers(ia: IntegerActor, counts: torch.Tensor):
    """(B, act_dim * pop) counts -> (y int64, action float32, p int64), each (B, act_dim)."""
    B = counts.shape[0]
    act_dim, pop = ia.dec_weights.shape
    p = (counts.long().view(B, act_dim, pop) * ia.dec_weights).sum(-1) + ia.dec_bias
    i = (p.abs() * ia.index_mult + (1 << (ia.dec_shift - 1))) >> ia.dec_shift
    i = torch.where(p < 0, -i, i)
    L = ia.tanh_table.numel() // 2
    y = ia.tanh_table[i.clamp(-L, L) + L]
    return y, y.to(torch.float32) * ia.action_step, p


# -- the spiking layer with its surrogate backward ---------------------------------------------------
class _BitTrueLayer(torch.autograd.Function):
    """spikes = integer layer(x); backward: the float layer's closed-form backward on the integer
    spikes and voltages (in float units), then d(W x + b) for the quantized weights' carriers."""

    @staticmethod
    def forward(ctx, x, weight_grad, bias_grad, lateral_grad, layer: IntegerLayer):
        spikes, volts = layer_integers(layer, x)
        volts_float = (volts / layer.state_scale).float()
        ctx.save_for_backward(x, weight_grad, spikes, volts_float,
                              lateral_grad if lateral_grad is not None else torch.empty(0))
        ctx.layer_params, ctx.has_lateral = layer.params, lateral_grad is not None
        return spikes

    @staticmethod
    def backward(ctx, grad_spikes):
        x, weight, spikes, volts, lateral = ctx.saved_tensors
        grad_ff, grad_lat = recurrence_backward(grad_spikes.contiguous(), spikes, volts,
                                                lateral if ctx.has_lateral else None, ctx.layer_params)
        T, B, N = grad_ff.shape
        g = grad_ff.reshape(T * B, N)
        grad_x = (g @ weight).view(T, B, -1) if ctx.needs_input_grad[0] else None
        grad_w = g.t() @ x.reshape(T * B, -1) if ctx.needs_input_grad[1] else None
        grad_b = g.sum(0) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b, grad_lat if ctx.needs_input_grad[3] else None, None


def spiking_layer(layer: IntegerLayer, x: torch.Tensor) -> torch.Tensor:
    if not torch.is_grad_enabled():
        return layer_integers(layer, x)[0]
    return _BitTrueLayer.apply(x, layer.weight_grad, layer.bias_grad, layer.lateral_grad, layer)


# -- the whole actor -----------------------------------------------------------------------------------
def bit_true_forward(actor, obs: torch.Tensor, fp: FixedPointConfig, norm=None, trace: bool = False,
                     integers: IntegerActor | None = None):
    """The integer actor's float32 action for raw observations (B, obs_dim), differentiable in the
    actor's parameters (straight through). `norm`: the observation statistics to fold in (default the
    actor's own; TD3's target actor uses the live actor's). `trace` returns every integer as a dict.
    `integers`: `quantize(actor, fp, norm)` computed earlier by a caller that knows the parameters have
    not changed since (without autograd only: its gradient carriers belong to no graph)."""
    cfg = actor.config
    T = cfg.timesteps
    ia = quantize(actor, fp, norm) if integers is None else integers
    q = quantize_observation(ia, obs)
    a_int, enc = encoder_integers(ia, q, cfg.coding, T)
    grad = torch.is_grad_enabled() and not trace  # a trace reports integers; it carries no gradient
    from lisan_deploy.exporters.quantize import OBS_FRAC_BITS, STIM_BITS

    if grad:  # the float encoder at the quantized observation carries the gradient to mu and sigma
        z = (q / (1 << OBS_FRAC_BITS)).float()
        a_float = actor.encoder.stimulation(z)
        if cfg.coding == "pop":
            x = straight_through(a_float, a_int.float() / (1 << STIM_BITS)).unsqueeze(0).expand(T, *a_float.shape)
        else:
            as_neuron = NeuronParams(0.0, 1.0, actor.encoder.threshold, float("inf"), Reset.SOFT)
            x = straight_through(SpikingRecurrence.apply(a_float.unsqueeze(0).expand(T, *a_float.shape), None,
                                                         as_neuron), enc)
    else:
        x = enc / (1 << STIM_BITS) if cfg.coding == "pop" else enc
    spikes, volts, currents = [], [], []
    for layer in ia.layers:
        if trace:  # the same integers, with the states kept
            x, v, c = layer_integers(layer, x, currents=True)
            volts.append(v)
            currents.append(c)
        else:
            x = spiking_layer(layer, x)
        spikes.append(x)
    counts = x.detach().sum(0)
    y, action, p = decoder_integers(ia, counts)
    if grad:
        dec = actor.decoder
        w = straight_through(dec.weight, (ia.dec_weights / ia.dec_scale[:, None]).float())
        pre = (actor.decoder.rates(x) * w).sum(-1) + dec.bias
        pre = straight_through(pre, (p / (T * ia.dec_scale)).float())
        action = straight_through(torch.tanh(pre) * cfg.act_limit, action)
    if not trace:
        return action
    return {"obs_int": q, "stimulation": a_int, "encoder": enc, "spikes": spikes,
            "volts": volts, "currents": currents, "counts": counts,
            "pre_activation": p, "action_int": y, "action": action, "integers": ia}


def fixed_point_config(actor, bits: int) -> FixedPointConfig:
    """The exponents K that post-training export picks for `actor` at `bits` (the bound analysis):
    where fine-tuning starts."""
    from lisan_deploy.exporters.float_spec import spec_from_actor
    from lisan_deploy.exporters.quantize import quantize_actor

    _, _, layers, _ = quantize_actor(spec_from_actor(actor), bits)
    return FixedPointConfig(bits, tuple(layer.weight_shift for layer in layers))


class BitTrueActor(nn.Module):
    """A SpikingActor run bit-true at a fixed-point configuration: `forward(obs)` is the integer
    actor's action (its netlist's, bit for bit), with straight-through gradients to the float actor."""

    def __init__(self, actor, fp: FixedPointConfig):
        super().__init__()
        if actor.config.architecture != "spiking":
            raise LisanError(f"--fixed-point needs a spiking actor; preset {actor.config.preset!r} is not one")
        self.actor, self.fixed_point = actor, fp
        self.config = actor.config

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return bit_true_forward(self.actor, obs, self.fixed_point)

    @torch.no_grad()
    def trace(self, obs: torch.Tensor) -> dict:
        """Every integer of one inference (as `runtime.engine.Engine.run(obs, record=True)` reports them)."""
        return bit_true_forward(self.actor, obs, self.fixed_point, trace=True)
