"""The quantizer: pure functions from a float specification (lisan_deploy/float_spec.py) to the integer
primitives of this package.

Each function takes float arrays and bit widths and returns integers, or a frozen integer dataclass;
nothing is stored between calls. "Rounded" means round half to even (np.rint) throughout, in float64
unless a docstring says otherwise. docs/fixed-point.md explains the choices. The bit-true torch forward
(training/bit_true.py) takes its integers from these functions too, so that the integer actor trained
and the integer actor exported are one.
"""

from __future__ import annotations

import math

import numpy as np

from lisan_deploy.config import OBS_NORM_EPS, ActorConfig
from lisan_deploy.errors import LisanError
from lisan_deploy.float_spec import FloatActorSpec, FloatLayer

from .arith import ACTION_FRAC_BITS, INT32_MAX, STATE_MAX, check_weight_bits, quantize_decay, symmetric_limit
from .bounds import layer_bounds
from .decoder import IntegerDecoder
from .encoder import Coding, CountEncoder, GaussianEncoder
from .lif import ExactDtype, IntegerLIF, LateralTopology, lateral_mask
from .observation import ObservationQuantizer

OBS_FRAC_BITS = 10         # F: the normalised observation in steps of 2^-10
STIM_BITS = 12             # E: encoder stimulation 1.0 = 4096
GAUSS_TABLE_FRAC_BITS = 8  # G: Gaussian table index in steps of sigma / 256
TANH_TABLE_FRAC_BITS = 8   # tanh table index in steps of 1/256
MAX_WEIGHT_SHIFT = 8       # largest weight exponent K tried per layer
TANH_TABLE_RANGE = 6       # tanh table covers [-6, 6]; tanh(6) rounds to 1.0 at 14 fraction bits


def quantize_observation(mean: np.ndarray, var: np.ndarray | None, clip: float,
                         frac_bits: int = OBS_FRAC_BITS) -> ObservationQuantizer:
    """Fold z = clip((x - mean) / sqrt(var + eps), -clip, clip) into one float32 multiply-add (var None: z = x).

    gain = float32(2^F / sqrt(var + eps)), offset = float32(-mean * gain) (the product in float64),
    q_max = round(clip 2^F) (Python's round)."""
    inv_std = np.ones_like(mean) if var is None else 1.0 / np.sqrt(np.asarray(var, np.float64) + OBS_NORM_EPS)
    gain = (inv_std * (1 << frac_bits)).astype(np.float32)
    offset = (-np.asarray(mean, np.float64) * gain.astype(np.float64)).astype(np.float32)
    return ObservationQuantizer(gain, offset, frac_bits, int(round(clip * (1 << frac_bits))))


def gaussian_table(frac_bits: int = GAUSS_TABLE_FRAC_BITS, stim_bits: int = STIM_BITS) -> np.ndarray:
    """TABLE[j] = round(exp(-(j 2^-G)^2 / 2) 2^E), up to and including its first zero."""
    j_zero = math.ceil(math.sqrt(2 * math.log(2.0 ** (stim_bits + 1))) * (1 << frac_bits))
    j = np.arange(j_zero + 2, dtype=np.float64) / (1 << frac_bits)
    table = np.rint(np.exp(-0.5 * j * j) * (1 << stim_bits)).astype(np.int32)
    first_zero = int(np.argmax(table == 0))
    return table[: first_zero + 1]


def quantize_encoder(mu: np.ndarray, sigma: np.ndarray, coding: Coding | str, timesteps: int, threshold: float,
                     obs_frac_bits: int, q_max: int) -> GaussianEncoder:
    """The Gaussian receptive fields as integers on the quantized observation's grid.

    centers = round(mu 2^F); the table index of |q - center| is (|q - center| inv_width + 2^(R-1)) >> R
    with inv_width = round(2^(G - F) / |sigma| 2^R), R the largest shift in 1..20 at which the index
    product stays in int32 for every q up to q_max; the spike threshold is round(threshold 2^E).
    Refused: a coding that needs a random number generator on chip, a zero width, fields that cannot
    be indexed in int32."""
    coding = Coding.coerce(coding)
    if coding is Coding.COUNT:
        raise LisanError("coding count maps onto Xylo only (the xylo target): the lisan-int32 netlist, its integer "
                         "ONNX model and C take the receptive fields' pop-det and pop")
    if not (isinstance(coding, Coding) and coding.deploys):
        deployable = " and ".join(c.value for c in Coding if c.deploys)
        raise LisanError(f"coding {str(coding)!r} cannot be exported: it needs a random number generator on chip, "
                         f"which this netlist version does not specify ({deployable} deploy)")
    centers = np.rint(np.asarray(mu) * (1 << obs_frac_bits)).astype(np.int64)
    width = np.abs(np.asarray(sigma, np.float64))
    if np.any(width < 1e-6):
        raise LisanError("a receptive field has (almost) zero width: cannot quantize the encoder")
    d_max = q_max + int(np.abs(centers).max())
    factor = 2.0 ** (GAUSS_TABLE_FRAC_BITS - obs_frac_bits) / width  # index steps per observation step
    shift = 20
    while shift > 1 and d_max * np.rint(factor.max() * 2 ** shift) + 2 ** (shift - 1) > INT32_MAX:
        shift -= 1
    inv_width = np.rint(factor * 2 ** shift)
    if d_max * inv_width.max() + 2 ** (shift - 1) > INT32_MAX or np.abs(centers).max() > INT32_MAX // 2:
        raise LisanError("receptive fields too narrow or too far out to index in int32")
    return GaussianEncoder(centers.astype(np.int32), inv_width.astype(np.int32), shift, gaussian_table(),
                           GAUSS_TABLE_FRAC_BITS, STIM_BITS, int(round(threshold * (1 << STIM_BITS))), coding,
                           timesteps)


def neuron_scales(weight: np.ndarray, bias: np.ndarray, lateral: np.ndarray | None, bits: int) -> np.ndarray:
    """One scale per target neuron i over its feedforward row, its incoming lateral row and its bias:
    s_i = (2^(bits-1) - 1) / max(|W_i|, |b_i|, |W_N,i|), float64 (a zero row counts as 1e-12)."""
    m = np.maximum(np.abs(weight).max(1), np.abs(bias))
    if lateral is not None:
        m = np.maximum(m, np.abs(lateral).max(1))
    return symmetric_limit(bits) / np.maximum(m, 1e-12)


def quantize_layer(name: str, layer: FloatLayer, cfg: ActorConfig, bits: int, input_shift: int = 0,
                   weight_shift: int | None = None) -> IntegerLIF:
    """One spiking layer. Weights (feed-forward and lateral): round(w s_i), clipped to `bits`-bit
    mantissas, at one scale s_i per target neuron (`neuron_scales`). State, bias and threshold count in
    units of 1 / (s_i 2^K): bias round(b s_i 2^K), threshold round(theta s_i 2^K), the soft reset's
    decrement round(theta s_i 2^K beta); the decays are 12-bit fractions (`quantize_decay`). K (the
    weight exponent) is, unless given, the largest in 0..MAX_WEIGHT_SHIFT for which the bound analysis
    shows no saturation. Refused: thresholds below 1 or beyond the state width."""
    if weight_shift is None:
        for k in range(MAX_WEIGHT_SHIFT, -1, -1):
            candidate = quantize_layer(name, layer, cfg, bits, input_shift, k)
            b = layer_bounds(candidate, 1 << input_shift if input_shift else 1, cfg.timesteps)
            if k == 0 or not (b["current_saturates"] or b["voltage_saturates"]):
                return candidate
    scale = neuron_scales(layer.weight, layer.bias, layer.lateral, bits)
    state_scale = scale * (1 << weight_shift)
    limit = symmetric_limit(bits)
    q = lambda w: np.clip(np.rint(w * scale[:, None]), -limit, limit).astype(np.int8)  # noqa: E731
    threshold = np.rint(cfg.threshold * state_scale).astype(np.int64)
    if np.any(threshold < 1) or np.any(threshold > STATE_MAX):
        raise LisanError(f"layer {name}: thresholds do not fit the state width at this scale")
    lat = None
    if layer.lateral is not None:
        lat = q(layer.lateral)
        lat[~lateral_mask(lat.shape[0], cfg.lateral, cfg.lateral_k)] = 0
    decrement = None
    if cfg.reset.subtracts_threshold:
        decrement = np.rint(cfg.threshold * state_scale * cfg.voltage_decay).astype(np.int32)
    weights = q(layer.weight)
    return IntegerLIF(
        name=name, weights=weights, bias=np.rint(layer.bias * state_scale).astype(np.int32),
        threshold=threshold.astype(np.int32), current_decay=quantize_decay(cfg.current_decay),
        voltage_decay=quantize_decay(cfg.voltage_decay), reset=cfg.reset, scale=state_scale.astype(np.float32),
        input_shift=input_shift, weight_shift=weight_shift, reset_decrement=decrement,
        lateral_topology=cfg.lateral if lat is not None else LateralTopology.NONE,
        lateral_k=cfg.lateral_k if lat is not None and cfg.lateral is LateralTopology.BAND else 0, lateral_weights=lat,
        exact_dtype=ExactDtype.narrowest(_max_row_sum(weights, 1 << input_shift)),
    )


def _max_row_sum(w: np.ndarray, x_max: int) -> int:
    return int(np.abs(w.astype(np.int64)).sum(1).max()) * x_max


def tanh_table() -> np.ndarray:
    """TABLE[i + L] = round(tanh(i 2^-G) 2^14) for i in -L..L, L = TANH_TABLE_RANGE 2^G."""
    L = TANH_TABLE_RANGE << TANH_TABLE_FRAC_BITS
    x = np.arange(-L, L + 1, dtype=np.float64) / (1 << TANH_TABLE_FRAC_BITS)
    return np.rint(np.tanh(x) * (1 << ACTION_FRAC_BITS)).astype(np.int32)


def decoder_scales(weight: np.ndarray, bits: int) -> np.ndarray:
    """One scale per action j over its row of decoder weights: s_j = (2^(bits-1) - 1) / max|W_j|, float64."""
    return symmetric_limit(bits) / np.maximum(np.abs(weight).max(1), 1e-12)


def quantize_decoder(weight: np.ndarray, bias: np.ndarray, timesteps: int, act_limit: float,
                     bits: int) -> IntegerDecoder:
    """Weights round(W s_j), clipped to `bits`-bit mantissas (`decoder_scales`); bias round(b T s_j)
    (the counts sum T timesteps); index multiplier R_j = round(2^(f+G) / (T s_j)) with f the largest
    shift in 1..24 at which the largest pre-activation times R_j stays in int32. Refused: a
    pre-activation that does not fit int32."""
    limit = symmetric_limit(bits)
    scale = decoder_scales(weight, bits)
    w = np.clip(np.rint(weight * scale[:, None]), -limit, limit).astype(np.int64)
    b = np.rint(bias * timesteps * scale).astype(np.int64)
    p_max = int((np.abs(w).sum(1) * timesteps + np.abs(b)).max())
    mult = lambda f: np.rint(2.0 ** (f + TANH_TABLE_FRAC_BITS) / (timesteps * scale))  # noqa: E731
    shift = 24
    while shift > 1 and p_max * mult(shift).max() + 2 ** (shift - 1) > INT32_MAX:
        shift -= 1
    if np.abs(b).max() > INT32_MAX // 4 or p_max * mult(shift).max() > INT32_MAX:
        raise LisanError("decoder pre-activation does not fit int32")
    return IntegerDecoder(w.astype(np.int32), b.astype(np.int32), mult(shift).astype(np.int32), shift,
                          tanh_table(), TANH_TABLE_FRAC_BITS, float(act_limit), scale.astype(np.float32))


def observation_clip(cfg: ActorConfig, enc_mean: np.ndarray, enc_std: np.ndarray) -> float:
    """The clip of the normalised observation: the actor's, or without normalisation (no clip in the
    float actor) far enough to cover every receptive field out to where it is zero."""
    if cfg.obs_norm or cfg.coding.counts:  # the count coding clips z to obs_clip itself
        return cfg.obs_clip
    return float(np.abs(enc_mean).max() + 6 * np.abs(enc_std).max())


def quantize_count_encoder(cfg: ActorConfig, q_max: int) -> CountEncoder:
    """The `count` coding on the quantized observation's grid (|q| <= q_max): nothing to round."""
    return CountEncoder(cfg.obs_dim, cfg.count_split, q_max, cfg.timesteps)


def quantize_actor(spec: FloatActorSpec, bits: int, weight_shifts: tuple[int, ...] | None = None):
    """The whole actor: (observation, encoder, layers, decoder) of a netlist at `bits`-bit weights.

    `weight_shifts` fixes each spiking layer's exponent K (a fixed-point checkpoint records the K it
    was trained with); None picks each by the bound analysis (`quantize_layer`)."""
    check_weight_bits(bits)
    cfg = spec.config
    if weight_shifts is not None and len(weight_shifts) != len(spec.layers):
        raise LisanError(f"{len(weight_shifts)} weight exponents given for {len(spec.layers)} spiking layers")
    obs = quantize_observation(spec.obs_mean, spec.obs_var, observation_clip(cfg, spec.enc_mean, spec.enc_std))
    enc = quantize_encoder(spec.enc_mean, spec.enc_std, cfg.coding, cfg.timesteps, cfg.encoder_threshold,
                           obs.frac_bits, obs.q_max)
    if cfg.hidden_max_spikes > 1:
        raise LisanError(f"hidden_max_spikes {cfg.hidden_max_spikes}: a lisan-int32 neuron fires one spike a step; "
                         "an actor of bursting neurons maps onto Xylo only (the xylo target)")
    cfg.require_papers_neuron("the lisan-int32 profile")
    names = [f"hidden{i + 1}" for i in range(len(cfg.hidden))] + ["output"]
    layers = tuple(
        quantize_layer(name, layer, cfg, bits, input_shift=STIM_BITS if (i == 0 and cfg.coding.graded) else 0,
                       weight_shift=None if weight_shifts is None else weight_shifts[i])
        for i, (name, layer) in enumerate(zip(names, spec.layers))
    )
    dec = quantize_decoder(spec.dec_weight, spec.dec_bias, cfg.timesteps, cfg.act_limit, bits)
    return obs, enc, layers, dec
