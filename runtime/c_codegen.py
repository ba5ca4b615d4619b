"""A netlist as one dependency-free C99 source file and its header: the integer actor for a microcontroller.

The generated code computes the equations of docs/fixed-point.md literally, timestep by timestep
through all layers (so the state is one row per layer, no heap):

    q      = round_half_even(clip(float32(float32(x g) + h)))     the only float stage before the action
    A      = TABLE[min((|q - M| S + 2^(R-1)) >> R, L - 1)]          encoder;
                                                                     pop-det: u += A, e = [u > THETA], u -= THETA e
    ff     = div_trunc(W x(t) 2^K, 2^s) + b                          event-driven over the active inputs
    c      = sat(div_trunc(c D_a, 4096) + ff)
    v      = sat(r + c + W_N o(t-1) 2^K),  r = div_trunc(v D_b, 4096) (1 - o(t-1)) | ... - R o(t-1)
    o      = [v > THETA]
    p      = sum_k W_jk n_jk + B_j;  i = sign(p) ((|p| R_j + 2^(f-1)) >> f);  y = TANH[clip(i) + L]
    action = float32(y) * float32(action_limit / 2^14)

C's integer division truncates toward zero (C99 6.5.5), which is div_trunc; every product and sum is
int32 by the netlist's bound analysis (checked on load, before any code is written). Float constants
are written as hexadecimal literals, so they are the netlist's float32 bits exactly; compile with
-ffp-contract=off (ISO C's default under -std=c99 in gcc; the pragma below for clang) so that
x g + h is two roundings, as in numpy and ONNX.

Nothing from the netlist's strings reaches code: identifiers are fixed (L0, L1, ...), and the
provenance in the leading comment is reduced to a safe character set.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from lisan_deploy import __version__
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.arith import ACTION_FRAC_BITS, DECAY_ONE, STATE_MAX, symmetric_limit
from lisan_deploy.netlist import Netlist

PREFIX = "lisan"
HEADER_NAME = "lisan_actor.h"
INT16_MAX = symmetric_limit(16)  # the largest int16_t: an accumulator row whose sum of |W| fits is int16

# lisan_infer's parameters, written once for the prototype in the header and the definition
_INFER_SIGNATURE = (
    "int lisan_infer(const float *obs, int32_t *obs_int, int32_t *encoder, uint8_t *spikes, int32_t *counts,",
    "                int32_t *pre, int32_t *action_int, float *action)",
)


@dataclass(frozen=True)
class GeneratedC:
    source: str
    header: str
    content_hash: str


def _safe(text: str) -> str:
    """Provenance for a comment: letters, digits and . _ - : / + = only (no '*/', no control characters)."""
    return re.sub(r"[^A-Za-z0-9._\-:/+= ]", "?", str(text))[:120]


def _hexf(x: float) -> str:
    """A float32 value as an exact C hexadecimal float literal."""
    v = float(np.float32(x))
    if v == 0.0:
        return "-0.0f" if np.signbit(v) else "0.0f"
    return f"{v.hex()}f"


def _array(ctype: str, name: str, values, per_line: int = 24) -> str:
    vals = list(values)
    if not vals:
        vals = [0]  # C forbids empty arrays; never read
    if ctype == "float":
        items = [_hexf(v) for v in vals]
    else:
        items = [str(int(v)) for v in vals]
    rows = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
    body = ",\n    ".join(rows)
    return f"static const {ctype} {name}[{len(vals)}] = {{\n    {body}\n}};\n"


def generate_c(netlist: Netlist, content_hash: str, header_name: str = HEADER_NAME) -> GeneratedC:
    """C99 source and header of `netlist` (already loaded, so checked: schema, hash, bound analysis);
    the source includes the header as `header_name`.

    The source is, in order: the provenance comment, the prologue (includes, the hash string, sat and
    round_half_even), every stage's constant tables, the static state with lisan_reset, one function
    per spiking layer and timestep, and lisan_infer (observation, encoder, the timestep loop, decoder)."""
    if not re.fullmatch(r"[A-Za-z0-9._-]+\.h", header_name):
        raise LisanError(f"header name {header_name!r}: letters, digits, '.', '_' and '-' only, ending in .h")
    if not netlist.bounds.get("ok", False):
        raise LisanError("the netlist's bound analysis does not prove int32 arithmetic: no C code is written")
    hash_hex = content_hash.split(":")[-1]
    if not re.fullmatch(r"[0-9a-f]{64}", hash_hex):
        raise LisanError("content hash is not a sha256 hex digest")
    comment = _provenance_comment(netlist, hash_hex)
    graded = netlist.encoder.coding.graded
    acc_types = [_accumulator_types(layer, spikes_in=not (graded and i == 0)) for i, layer in enumerate(netlist.layers)]
    parts = [comment, _prologue(hash_hex, header_name), _tables(netlist), "\n", _state_and_reset(netlist, acc_types)]
    parts += [_layer_function(i, layer, graded and i == 0, acc_types[i][1]) for i, layer in enumerate(netlist.layers)]
    parts.append(_infer_function(netlist))
    return GeneratedC(source="".join(parts), header=comment + _header(netlist, hash_hex), content_hash=hash_hex)


# -- provenance, header and prologue ----------------------------------------------------------------
def _provenance_comment(n: Netlist, hash_hex: str) -> str:
    """The leading comment of both files: toolkit version, netlist hash, preset, env, weight bits, T."""
    prov = n.provenance
    return (f"/* Generated by lisan-deploy {__version__} from netlist sha256:{hash_hex}\n"
            f" * preset {_safe(prov.get('preset', '?'))}, env {_safe(prov.get('env_id', '?'))}, "
            f"{n.weight_bits}-bit weights, T = {n.timesteps}. docs/fixed-point.md defines every line below. */\n")


def _header(n: Netlist, hash_hex: str) -> str:
    """The header after the comment: the sizes as macros and the prototypes of lisan_reset and lisan_infer."""
    sizes = [layer.size for layer in n.layers]
    return f"""#ifndef LISAN_ACTOR_H
#define LISAN_ACTOR_H
#include <stdint.h>

#define LISAN_NETLIST_SHA256 "{hash_hex}"
#define LISAN_OBS_DIM {n.obs_dim}
#define LISAN_ACT_DIM {n.act_dim}
#define LISAN_TIMESTEPS {n.timesteps}
#define LISAN_ENCODER_SIZE {n.encoder.size}
#define LISAN_LAYERS {len(sizes)}
#define LISAN_SPIKES_SIZE {n.timesteps * sum(sizes)}
#define LISAN_COUNTS_SIZE {n.decoder.weights.size}

extern const char lisan_netlist_sha256[65];

/* Clear every neuron state (done at the start of each inference: state does not carry over). */
void lisan_reset(void);

/* One inference. obs: LISAN_OBS_DIM floats (no NaN: returns -1 and writes nothing). Outputs may be
 * NULL except action_int and action: obs_int (LISAN_OBS_DIM), encoder (T x LISAN_ENCODER_SIZE, spikes
 * 0/1 or the graded stimulation), spikes (each layer's T x N raster in order, LISAN_SPIKES_SIZE bytes),
 * counts (LISAN_COUNTS_SIZE), pre (LISAN_ACT_DIM pre-activations). Returns 0. */
{_INFER_SIGNATURE[0]}
{_INFER_SIGNATURE[1]};

#endif
"""


def _prologue(hash_hex: str, header_name: str) -> str:
    """Includes, the clang pragma against contraction, the hash string, sat() and round_half_even()."""
    return (f'#include "{header_name}"\n#include <stddef.h>\n\n'
            "#ifdef __clang__\n#pragma STDC FP_CONTRACT OFF\n#endif\n\n"
            f'const char lisan_netlist_sha256[65] = "{hash_hex}";\n\n'
            f"#define STATE_MAX {STATE_MAX}\n"
            "static int32_t sat(int32_t x) "
            "{ return x > STATE_MAX ? STATE_MAX : (x < -STATE_MAX ? -STATE_MAX : x); }\n\n"
            # round half to even without libm; |t| is at most q_max after the clip
            "static int32_t round_half_even(float t) {\n"
            "    int32_t i = (int32_t)t;\n"
            "    float d = t - (float)i;\n"
            "    int odd = (i % 2) != 0;\n"
            "    if (d > 0.5f || (d == 0.5f && odd)) return i + 1;\n"
            "    if (d < -0.5f || (d == -0.5f && odd)) return i - 1;\n"
            "    return i;\n}\n\n")


# -- tables and state -------------------------------------------------------------------------------
def _tables(n: Netlist) -> str:
    """Every constant array, stage by stage: observation gain and offset, the encoder's centres,
    inverse widths and Gaussian table, each layer's weights (input-major), bias, threshold, lateral
    weights and reset decrement, the decoder's weights, bias, index multipliers and tanh table."""
    obs, enc, dec = n.observation, n.encoder, n.decoder
    parts = [_array("float", "OBS_GAIN", obs.gain), _array("float", "OBS_OFFSET", obs.offset),
             _array("int32_t", "ENC_CENTER", enc.centers.ravel()),
             _array("int32_t", "ENC_INV_WIDTH", enc.inv_width.ravel()), _array("int32_t", "GAUSS", enc.table)]
    for i, layer in enumerate(n.layers):
        # transposed (input-major) so that one active input adds one contiguous column
        parts.append(_array("int8_t", f"L{i}_WT", np.ascontiguousarray(layer.weights.T).ravel()))
        parts.append(_array("int32_t", f"L{i}_B", layer.bias))
        parts.append(_array("int32_t", f"L{i}_TH", layer.threshold))
        if layer.lateral_weights is not None:
            parts.append(_array("int8_t", f"L{i}_WNT", np.ascontiguousarray(layer.lateral_weights.T).ravel()))
        if layer.reset.subtracts_threshold:
            parts.append(_array("int32_t", f"L{i}_R", layer.reset_decrement))
    parts += [_array("int32_t", "DEC_W", dec.weights.ravel()), _array("int32_t", "DEC_B", dec.bias),
              _array("int32_t", "DEC_MULT", dec.index_mult), _array("int32_t", "TANH", dec.table)]
    return "".join(parts)


def _max_row_sum(weights: np.ndarray | None) -> int:
    """The largest sum of |W| over a row (0 without weights): the accumulator's bound for 0/1 inputs."""
    return 0 if weights is None else int(np.abs(weights.astype(np.int64)).sum(1).max())


def _accumulator_types(layer, spikes_in: bool) -> tuple[str, str]:
    """C types of a layer's feed-forward and lateral accumulators: int16_t where every row's sum of |W|
    fits (the bound analysis' accumulator maximum for 0/1 inputs; twice the lanes per vector instruction,
    the same integers), int32_t otherwise and for graded input."""
    ff = "int16_t" if spikes_in and _max_row_sum(layer.weights) <= INT16_MAX else "int32_t"
    lat = "int16_t" if _max_row_sum(layer.lateral_weights) <= INT16_MAX else "int32_t"
    return ff, lat


def _state_and_reset(n: Netlist, acc_types: list[tuple[str, str]]) -> str:
    """The static state (the encoder's integrators and stimulation, one row per layer, the counts)
    and lisan_reset, which zeroes the integrators, every layer's state and the counts."""
    m0, n_counts = n.encoder.size, n.decoder.weights.size
    parts = [f"static int32_t enc_u[{m0}];\nstatic int32_t enc_x[{m0}];\n"]
    reset_lines = [f"    for (i = 0; i < {m0}; ++i) enc_u[i] = 0;"]
    for i, layer in enumerate(n.layers):
        N = layer.size
        parts.append(f"static int32_t l{i}_c[{N}], l{i}_v[{N}];\nstatic {acc_types[i][0]} l{i}_acc[{N}];\n"
                     f"static uint8_t l{i}_o[{N}], l{i}_prev[{N}];\n")
        reset_lines.append(f"    for (i = 0; i < {N}; ++i) {{ l{i}_c[i] = 0; l{i}_v[i] = 0; l{i}_o[i] = 0; "
                           f"l{i}_prev[i] = 0; }}")
    parts.append(f"static int32_t cnt[{n_counts}];\n\n")
    reset_lines.append(f"    for (i = 0; i < {n_counts}; ++i) cnt[i] = 0;")
    parts.append("void lisan_reset(void) {\n    int i;\n" + "\n".join(reset_lines) + "\n}\n\n")
    return "".join(parts)


# -- spiking layers ---------------------------------------------------------------------------------
def _layer_function(i: int, layer, graded_input: bool, lat_type: str) -> str:
    """`static void layer{i}(int t, x)`: one timestep of layer i, state in place; x is int32 (the
    encoder's spikes or graded stimulation) for layer 0 and the previous layer's uint8 spikes after."""
    x_decl = "const int32_t *x" if i == 0 else "const uint8_t *x"
    lines = [f"static void layer{i}(int t, {x_decl}) {{", "    int m, k;"]
    lines += _feedforward_lines(i, layer, graded_input)
    if layer.lateral_weights is not None:
        lines += _lateral_lines(i, layer.size, lat_type)
    lines += _neuron_lines(i, layer)
    lines.append(f"    for (k = 0; k < {layer.size}; ++k) l{i}_prev[k] = l{i}_o[k];")
    lines.append("}\n")
    return "\n".join(lines) + "\n"


def _feedforward_lines(i: int, layer, graded_input: bool) -> list[str]:
    """acc = W x: graded input multiplies every column; spikes add the columns of the active inputs."""
    N, M = layer.size, layer.fan_in
    column = f"const int8_t *w = L{i}_WT + (size_t)m * {N};"
    if graded_input:
        accumulate = (f"    for (m = 0; m < {M}; ++m) {{ {column} "
                      f"int32_t a = x[m]; if (a) for (k = 0; k < {N}; ++k) l{i}_acc[k] += w[k] * a; }}")
    else:
        accumulate = (f"    for (m = 0; m < {M}; ++m) if (x[m]) {{ {column} "
                      f"for (k = 0; k < {N}; ++k) l{i}_acc[k] += w[k]; }}")
    return [f"    for (k = 0; k < {N}; ++k) l{i}_acc[k] = 0;", accumulate]


def _lateral_lines(i: int, N: int, lat_type: str) -> list[str]:
    """lat = W_N o(t-1): the columns of the neurons that spiked at the previous timestep (none at t = 0)."""
    return [f"    static {lat_type} lat[{N}];",
            f"    for (k = 0; k < {N}; ++k) lat[k] = 0;",
            f"    if (t > 0) for (m = 0; m < {N}; ++m) if (l{i}_prev[m]) {{ "
            f"const int8_t *w = L{i}_WNT + (size_t)m * {N}; for (k = 0; k < {N}; ++k) lat[k] += w[k]; }}"]


def _shifted(term: str, shift: int) -> str:
    """`term` times 2^shift as C (the term itself for shift 0)."""
    return f"{term} * {1 << shift}" if shift else term


def _neuron_lines(i: int, layer) -> list[str]:
    """Per neuron: ff = div_trunc(acc 2^K, 2^s) + b; c = sat(div_trunc(c D_a, 4096) + ff);
    v = sat(r + c + lat 2^K) with r the decayed voltage after the reset; o = [v > THETA]."""
    K, s = layer.weight_shift, layer.input_shift
    ff = _shifted(f"l{i}_acc[k]", K)
    if s:
        ff = f"({ff}) / {1 << s}"
    lines = [f"    for (k = 0; k < {layer.size}; ++k) {{",
             f"        int32_t ff = {ff} + L{i}_B[k];",
             "        int32_t c, v;",
             "        if (t == 0) { c = sat(ff); v = c; } else {",
             f"            int32_t r = l{i}_v[k] * {layer.voltage_decay} / {DECAY_ONE};",
             f"            c = sat(l{i}_c[k] * {layer.current_decay} / {DECAY_ONE} + ff);"]
    if layer.reset.zeroes_voltage:
        lines.append(f"            if (l{i}_prev[k]) r = 0;")
    if layer.reset.subtracts_threshold:
        lines.append(f"            if (l{i}_prev[k]) r -= L{i}_R[k];")
    lat_term = " + " + _shifted("lat[k]", K) if layer.lateral_weights is not None else ""
    lines += [f"            v = sat(r + c{lat_term});",
              "        }",
              f"        l{i}_c[k] = c; l{i}_v[k] = v; l{i}_o[k] = (uint8_t)(v > L{i}_TH[k]);",
              "    }"]
    return lines


# -- lisan_infer ------------------------------------------------------------------------------------
def _infer_function(n: Netlist) -> str:
    """lisan_infer: refuse NaN, reset, quantize the observation, look up the encoder's stimulation,
    run the timesteps through every layer, decode the counts into the action."""
    body = [_INFER_SIGNATURE[0], _INFER_SIGNATURE[1] + " {",
            f"    int32_t q[{n.obs_dim}];",
            "    int i, k, t;",
            f"    for (i = 0; i < {n.obs_dim}; ++i) if (obs[i] != obs[i]) return -1;",
            "    lisan_reset();"]
    body += _observation_lines(n.observation)
    body += _encoder_lines(n.encoder)
    body += _timestep_lines(n)
    body += _decoder_lines(n.decoder)
    body += ["    return 0;", "}"]
    return "\n".join(body) + "\n"


def _observation_lines(obs) -> list[str]:
    """q = round_half_even(clip(float32(float32(x g) + h), -q_max, q_max)), recorded in obs_int."""
    return [f"    for (i = 0; i < {obs.dim}; ++i) {{",
            "        float g = obs[i] * OBS_GAIN[i];",
            "        float u = g + OBS_OFFSET[i];",
            f"        const float lim = {_hexf(float(np.float32(obs.q_max)))};",
            "        if (u > lim) u = lim;",
            "        if (u < -lim) u = -lim;",
            "        q[i] = round_half_even(u);",
            "        if (obs_int) obs_int[i] = q[i];",
            "    }"]


def _rounded_index(value: str, mult: str, shift: int) -> str:
    """(value mult + 2^(shift-1)) >> shift as C: a table index rounded half up."""
    return f"({value} * {mult} + {1 << (shift - 1)}) >> {shift}"


def _encoder_lines(enc) -> list[str]:
    """The stimulation enc_x = GAUSS[min((|q - M| S + 2^(R-1)) >> R, L - 1)], once per inference."""
    pop_in, last = enc.centers.shape[1], enc.table.size - 1
    return [f"    for (i = 0; i < {enc.centers.shape[0]}; ++i) for (k = 0; k < {pop_in}; ++k) {{",
            f"        int32_t d = q[i] - ENC_CENTER[i * {pop_in} + k];",
            "        int32_t j;",
            "        if (d < 0) d = -d;",
            f"        j = {_rounded_index('d', f'ENC_INV_WIDTH[i * {pop_in} + k]', enc.index_shift)};",
            f"        if (j > {last}) j = {last};",
            f"        enc_x[i * {pop_in} + k] = GAUSS[j];",
            "    }"]


def _encoder_step_lines(enc) -> list[str]:
    """The encoder's output e at timestep t, recorded in `encoder`: the stimulation itself (pop), or
    integrate-and-fire spikes (pop-det: u += A, e = [u > THETA], u -= THETA e)."""
    m0, theta = enc.size, enc.threshold
    if enc.coding.graded:
        lines = ["        const int32_t *e = enc_x;"]
    else:
        lines = [f"        static int32_t e[{m0}];",
                 f"        for (i = 0; i < {m0}; ++i) {{ enc_u[i] += enc_x[i]; e[i] = enc_u[i] > {theta}; "
                 f"enc_u[i] -= {theta} * e[i]; }}"]
    lines.append(f"        if (encoder) for (i = 0; i < {m0}; ++i) encoder[t * {m0} + i] = e[i];")
    return lines


def _timestep_lines(n: Netlist) -> list[str]:
    """The loop over timesteps: the encoder's output, each layer on its input (recorded in `spikes`,
    layer after layer, each T x N), and the last layer's spikes added to the counts."""
    T = n.timesteps
    lines = [f"    for (t = 0; t < {T}; ++t) {{", *_encoder_step_lines(n.encoder)]
    offset = 0
    for i, layer in enumerate(n.layers):
        N, src = layer.size, "e" if i == 0 else f"l{i - 1}_o"
        lines.append(f"        layer{i}(t, {src});")
        lines.append(f"        if (spikes) for (k = 0; k < {N}; ++k) spikes[{offset} + t * {N} + k] = l{i}_o[k];")
        offset += T * N
    lines.append(f"        for (k = 0; k < {n.decoder.weights.size}; ++k) cnt[k] += l{len(n.layers) - 1}_o[k];")
    lines.append("    }")
    return lines


def _decoder_lines(dec) -> list[str]:
    """p = sum_k W n + B; i = sign(p) ((|p| R + 2^(f-1)) >> f); y = TANH[clip(i) + L];
    action = float32(y) float32(action_limit / 2^ACTION_FRAC_BITS)."""
    act_dim, pop_out = dec.weights.shape
    half = dec.half_table
    return [f"    if (counts) for (k = 0; k < {act_dim * pop_out}; ++k) counts[k] = cnt[k];",
            f"    for (i = 0; i < {act_dim}; ++i) {{",
            "        int32_t p = DEC_B[i], a, idx;",
            f"        for (k = 0; k < {pop_out}; ++k) p += DEC_W[i * {pop_out} + k] * cnt[i * {pop_out} + k];",
            "        if (pre) pre[i] = p;",
            "        a = p < 0 ? -p : p;",
            f"        idx = {_rounded_index('a', 'DEC_MULT[i]', dec.index_shift)};",
            "        if (p < 0) idx = -idx;",
            f"        if (idx > {half}) idx = {half};",
            f"        if (idx < -{half}) idx = -{half};",
            f"        action_int[i] = TANH[idx + {half}];",
            f"        action[i] = (float)action_int[i] * {_hexf(dec.act_limit / (1 << ACTION_FRAC_BITS))};",
            "    }"]
