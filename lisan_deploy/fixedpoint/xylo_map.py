"""A float spiking actor onto Xylo (the xylo-v2 profile, xylo.py): what fits, and its integers.

The host keeps the observation quantizer, the encoder (pop-det: one event or none per receptive field
and step, an input channel each; count: 0..15 events per channel and step, the observation itself) and
the decoder (spike counts to action), all as in the lisan-int32 profile (quantize.py). The hidden
layers become reservoir blocks, the output population the readout. Per target neuron i, with the
float weights W (synapse 1), W_N (lateral, synapse 2), bias b, threshold Vth, current retention
a = 1 - 2^-dash_syn (the step's input decays with the current) and the stage shifts K:

    S_i = min(L a 2^K_ff / max|W_i|,  L a 2^K_rec / max|W_N,i|,  (32767 - 1) / Vth,  32767 / |b_i|)
    w = round(W S_i / (a 2^K_ff)),  w_N = round(W_N S_i / (a 2^K_rec))       (L = 2^(bits-1) - 1)
    theta = round(Vth S_i) + 1   (v >= theta: the float actor's V > Vth),  bias = round(b S_i)

Each stage's K is the largest in 0..8 at which, for every neuron it feeds, the threshold stays within
THRESHOLD_TARGET (2^11: room for 16 thresholds of voltage in int16) and the current that one event per
source and step builds up before its decay, sum|w| 2^K / (1 - a), within int16 (bursts of several
spikes still saturate, as on the chip), and at which the median neuron's largest feed-forward weight
keeps at least half the int8 range (where another term of S_i binds, a larger K only shrinks the
weights: hidden1's S_i is often set by its lateral weights at the recurrent stage's shift).
Lateral weights decay with the feed-forward current's shift.
A hard-reset actor (PopSAN) runs with Xylo's subtractive reset, the chip's only one. What does not fit
is refused in one line naming the limit (`XyloLimits`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import LisanError
from .arith import check_weight_bits, symmetric_limit
from .encoder import COUNT_MAX, Coding
from .quantize import (observation_clip, quantize_count_encoder, quantize_decoder, quantize_encoder,
                       quantize_observation)
from .xylo import MAX_DASH, MAX_HIDDEN_SPIKES, MAX_WEIGHT_SHIFT, STATE_MAX, XyloBlock, retention

THRESHOLD_TARGET = 1 << 11


@dataclass(frozen=True)
class XyloLimits:
    """The resources of a Xylo device (None: no limit but xylosim's own)."""

    name: str = "Xylo Audio 2"
    input_channels: int | None = 16
    hidden_neurons: int | None = 1000
    readout_neurons: int | None = 8


XYLO_AUDIO2 = XyloLimits()
XYLOSIM_ONLY = XyloLimits("xylosim", None, None, None)  # any size xylosim simulates (the chip's limits aside)


def decay_shift(retain: float, what: str, allow_zero: bool) -> int:
    """The d with 1 - 2^-d == retain exactly; a one-line refusal otherwise."""
    for d in range(0 if allow_zero else 1, MAX_DASH + 1):
        if retention(d) == retain:
            return d
    lowest = "0 (d = 0), " if allow_zero else ""
    raise LisanError(f"{what} {retain:g} is not a shift decay: Xylo keeps 1 - 2^-d of the state per step "
                     f"({lowest}0.5, 0.75, 0.875, ... for d = 1..{MAX_DASH})")


def check_fits(spec, limits: XyloLimits) -> None:
    """Refuse, in one line naming the limit, an actor that the device cannot hold."""
    cfg = spec.config
    if cfg.coding not in (Coding.POP_DET, Coding.COUNT):
        raise LisanError(f"coding {cfg.coding} does not map onto Xylo: its inputs are event counts per channel "
                         "(the pop-det encoder's spikes or the count coding's counts)")
    channels = spec.layers[0].weight.shape[1]
    source = (f"observation {cfg.obs_dim} + {cfg.count_split} split" if cfg.coding.counts else
              f"observation {spec.enc_mean.shape[0]} x encoder population {spec.enc_mean.shape[1]}")
    hidden = [layer.weight.shape[0] for layer in spec.layers[:-1]]
    readout = spec.layers[-1].weight.shape[0]
    checks = [
        (limits.input_channels, channels, f"{channels} input channels ({source})", "input channels"),
        (limits.hidden_neurons, sum(hidden), f"{sum(hidden)} hidden neurons ({' + '.join(map(str, hidden))})",
         "hidden neurons"),
        (limits.readout_neurons, readout, f"{readout} readout neurons (actions {spec.dec_weight.shape[0]} x decoder "
                                          f"population {spec.dec_weight.shape[1]})", "readout neurons"),
    ]
    for limit, value, what, unit in checks:
        if limit is not None and value > limit:
            raise LisanError(f"{what}: {limits.name} has {limit} {unit}")
    if cfg.hidden_max_spikes not in (1, MAX_HIDDEN_SPIKES):
        raise LisanError(f"hidden_max_spikes {cfg.hidden_max_spikes}: Xylo's hidden neurons fire up to "
                         f"{MAX_HIDDEN_SPIKES} spikes a step (an actor trained with 1 or {MAX_HIDDEN_SPIKES} maps)")
    if spec.layers[-1].lateral is not None:
        raise LisanError("the output population has lateral weights: Xylo's readout neurons have no recurrent "
                         "synapses (train the actor with output_lateral false, as the lisan-xylo preset)")


def _row_max(w: np.ndarray | None, n: int) -> np.ndarray:
    return np.zeros(n) if w is None else np.abs(w).max(1)


def neuron_state_scales(layer, vth: float, a: float, k_ff: int, k_rec: int, limit: int) -> np.ndarray:
    """S_i of the module docstring (float64)."""
    n = layer.weight.shape[0]
    caps = [np.full(n, (STATE_MAX - 1) / vth)]
    with np.errstate(divide="ignore"):
        caps.append(limit * a * 2.0 ** k_ff / _row_max(layer.weight, n))
        if layer.lateral is not None:
            caps.append(limit * a * 2.0 ** k_rec / _row_max(layer.lateral, n))
        caps.append(STATE_MAX / np.abs(layer.bias))
    return np.min(np.stack(caps), 0)


def _thresholds(scale: np.ndarray, vth: float) -> np.ndarray:
    return np.rint(vth * scale) + 1


def _largest_shift(fits) -> int:
    """The largest K in 0..MAX_WEIGHT_SHIFT with fits(K) (0 if none)."""
    return next((k for k in range(MAX_WEIGHT_SHIFT, -1, -1) if fits(k)), 0)


def choose_shifts(spec, a: float, limit: int) -> dict[str, int]:
    """Each stage's shift: the largest at which the thresholds it feeds stay within THRESHOLD_TARGET (the
    first block's current for COUNT_MAX events per channel and step under the count coding)."""
    vth = spec.config.threshold
    hidden, out = spec.layers[:-1], spec.layers[-1]
    first_events = COUNT_MAX if spec.config.coding.counts else 1

    def fits(layers, k_ff, k_rec, events=1) -> bool:
        for x in layers:
            scale = neuron_state_scales(x, vth, a, k_ff, k_rec, limit)
            # A larger shift only helps while the feed-forward weights set S; beyond, they shrink.
            ff_cap = limit * a * 2.0 ** k_ff / np.maximum(_row_max(x.weight, len(scale)), 1e-300)
            if np.median(scale / ff_cap) < 0.5 and k_ff > 0:
                return False
            steady = np.abs(x.weight).sum(1) * events * scale / (a * (1 - a))  # sum|w| n 2^K / (1 - a), state units
            if x.lateral is not None:
                steady = np.maximum(steady, np.abs(x.lateral).sum(1) * scale / (a * (1 - a)))
            if _thresholds(scale, vth).max() > THRESHOLD_TARGET or steady.max() > STATE_MAX:
                return False
        return True

    if len(hidden) > 1:
        k_rec = _largest_shift(lambda k: fits(hidden[1:], k, k))
        k_in = _largest_shift(lambda k: fits(hidden[:1], k, k_rec, first_events))
    else:
        k_in = k_rec = _largest_shift(lambda k: fits(hidden, k, k, first_events))
    return {"input": k_in, "recurrent": k_rec, "readout": _largest_shift(lambda k: fits([out], k, 0))}


def quantize_block(name: str, layer, cfg, a: float, dash: tuple[int, int], shifts: tuple[int, int],
                   bits: int, readout: bool) -> XyloBlock:
    """One layer as a block at stage shifts (K_ff, K_rec); refused where a neuron's weights would all
    round to zero (a threshold too large for its weights in 16 bits)."""
    limit = symmetric_limit(bits)
    k_ff, k_rec = shifts
    s = neuron_state_scales(layer, cfg.threshold, a, k_ff, k_rec, limit)
    q = lambda w, k: np.clip(np.rint(w * (s / (a * 2.0 ** k))[:, None]), -limit, limit).astype(np.int8)  # noqa: E731
    w = q(layer.weight, k_ff)
    # A neuron whose weights all round to zero because its threshold or bias needs more than 16 bits at the
    # scale its weights ask for (lateral weights far larger than its own are the int8 width's, not refused).
    capped = s < limit * a * 2.0 ** k_ff / np.maximum(np.abs(layer.weight).max(1), 1e-300) * (1 - 1e-9)
    dead = (np.abs(w).max(1) == 0) & (np.abs(layer.weight).max(1) > 0) & capped
    if layer.lateral is not None:
        dead &= s < limit * a * 2.0 ** k_rec / np.maximum(np.abs(layer.lateral).max(1), 1e-300) * (1 - 1e-9)
    if dead.any():
        ratio = cfg.threshold / np.abs(layer.weight[dead]).max()
        raise LisanError(f"layer {name}: {int(dead.sum())} neuron(s) whose threshold or bias is too large for their "
                         f"weights (threshold / largest weight {ratio:.3g}): outside Xylo's weight range (int8 "
                         "weights, int16 thresholds and biases)")
    lat = None if layer.lateral is None else q(layer.lateral, k_rec)
    return XyloBlock(name=name, weights=w, bias=np.rint(layer.bias * s).astype(np.int32),
                     threshold=_thresholds(s, cfg.threshold).astype(np.int32), dash_syn=dash[0], dash_mem=dash[1],
                     weight_shift=k_ff, scale=s.astype(np.float32), readout=readout, lateral_weights=lat,
                     dash_syn2=dash[0], lateral_shift=k_rec if lat is not None else 0,
                     lateral_topology=cfg.lateral if lat is not None else "none",
                     lateral_k=cfg.lateral_k if lat is not None and cfg.lateral.value == "band" else 0)


def map_actor(spec, bits: int = 8, limits: XyloLimits = XYLO_AUDIO2, shifts: tuple[int, int, int] | None = None):
    """The whole actor on Xylo: (observation, encoder, blocks, decoder), or a one-line refusal.
    `shifts` fixes the stage shifts (input, recurrent, readout; a checkpoint fine-tuned bit-true for
    the xylo target records those it was trained with); None picks them (`choose_shifts`)."""
    check_weight_bits(bits)
    check_fits(spec, limits)
    cfg = spec.config
    dash = (decay_shift(cfg.current_decay, "current decay", allow_zero=False),
            decay_shift(cfg.voltage_decay, "voltage decay", allow_zero=True))
    a = retention(dash[0])
    if not (math.isfinite(cfg.threshold) and cfg.threshold > 0):
        raise LisanError("the neuron threshold must be positive")
    if shifts is None:
        shifts = choose_shifts(spec, a, symmetric_limit(bits))
    else:
        shifts = dict(zip(("input", "recurrent", "readout"), shifts))
    obs = quantize_observation(spec.obs_mean, spec.obs_var, observation_clip(cfg, spec.enc_mean, spec.enc_std))
    enc = (quantize_count_encoder(cfg, obs.q_max) if cfg.coding.counts else
           quantize_encoder(spec.enc_mean, spec.enc_std, cfg.coding, cfg.timesteps, cfg.encoder_threshold,
                            obs.frac_bits, obs.q_max))
    n_hidden = len(spec.layers) - 1
    blocks = []
    for i, layer in enumerate(spec.layers):
        readout = i == n_hidden
        k_ff = shifts["readout"] if readout else shifts["input"] if i == 0 else shifts["recurrent"]
        name = "output" if readout else f"hidden{i + 1}"
        blocks.append(quantize_block(name, layer, cfg, a, dash, (k_ff, shifts["recurrent"]), bits, readout))
    dec = quantize_decoder(spec.dec_weight, spec.dec_bias, cfg.timesteps, cfg.act_limit, bits)
    return obs, enc, tuple(blocks), dec
