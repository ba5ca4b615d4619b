"""Static bound analysis: the largest magnitude every integer intermediate can reach.

For each stage it derives, from the integer parameters alone (any input, any spike pattern), a bound
on each accumulator and checks it against the type the stage computes in: int32 everywhere, and
2^24 (float32) or 2^53 (float64) for the matrix products done in floating point. Neuron current and
voltage saturate at +-(2^19 - 1) by definition; the analysis says whether saturation can be reached.
"""

from __future__ import annotations

import numpy as np

from .arith import DECAY_ONE, INT32_MAX, STATE_MAX
from .lif import ExactDtype


def _geometric(ratio: float, terms: int | None) -> float:
    """1 + r + ... + r^(terms-1); with terms None the infinite sum (any number of timesteps)."""
    if terms is None:
        return float("inf") if ratio >= 1.0 else 1.0 / (1.0 - ratio)
    return sum(ratio ** t for t in range(terms))


def layer_bounds(layer, x_max: int, timesteps: int | None) -> dict:
    """Bounds of one IntegerLIF layer for inputs in [0, x_max] over `timesteps` steps (None: any)."""
    w = np.abs(layer.weights.astype(np.int64))
    acc = int(w.sum(1).max()) * x_max
    shifted = acc << layer.weight_shift
    ff = (shifted >> layer.input_shift) + int(np.abs(layer.bias).max())
    c_bound = ff * _geometric(layer.current_decay / DECAY_ONE, timesteps)
    lat = 0
    if layer.lateral_weights is not None:
        lat = int(np.abs(layer.lateral_weights.astype(np.int64)).sum(1).max()) << layer.weight_shift
    # The soft reset subtracts R after the decay: |r(t)| <= beta |v(t-1)| + R, so R joins the inputs.
    decrement = int(layer.reset_decrement.max()) if layer.reset.subtracts_threshold else 0
    v_bound = (min(c_bound, STATE_MAX) + lat + decrement) * _geometric(layer.voltage_decay / DECAY_ONE, timesteps)
    decay_product = STATE_MAX * DECAY_ONE
    pre_saturation_sum = 3 * STATE_MAX
    ok = (acc < layer.exact_dtype.integer_limit and shifted <= INT32_MAX
          and lat + decrement < ExactDtype.FLOAT32.integer_limit  # the spike matrix product is float32
          and decay_product <= INT32_MAX and pre_saturation_sum <= INT32_MAX and ff <= INT32_MAX - STATE_MAX)
    finite = lambda x: int(np.ceil(x)) if np.isfinite(x) else None  # noqa: E731
    return {
        "stage": layer.name, "matmul_dtype": layer.exact_dtype.value, "accumulator_max": acc,
        "weight_shift": layer.weight_shift,
        "feedforward_max": ff, "current_max": finite(c_bound), "lateral_max": lat,
        "voltage_max": finite(v_bound), "decay_product_max": decay_product,
        "current_saturates": bool(c_bound > STATE_MAX), "voltage_saturates": bool(v_bound > STATE_MAX),
        "ok": bool(ok),
    }


def spiking_layer_bounds(encoder, layers) -> list[dict]:
    """`layer_bounds` of every spiking layer over the encoder's T, each for the inputs it receives:
    the stimulation (up to the table's maximum) for the first layer under `pop`, else spikes."""
    x_max = int(encoder.table.max()) if encoder.coding.graded else 1
    out = []
    for layer in layers:
        out.append(layer_bounds(layer, x_max, encoder.timesteps))
        x_max = 1
    return out


def analyze(observation, encoder, layers, decoder) -> dict:
    T = encoder.timesteps
    report: dict = {"int32_max": INT32_MAX, "state_max": STATE_MAX, "stages": []}

    d_max = observation.q_max + int(np.abs(encoder.centers).max())
    idx = d_max * int(encoder.inv_width.max()) + (1 << (encoder.index_shift - 1))
    stim_max = int(encoder.table.max())
    report["stages"].append({
        "stage": "encoder", "index_product_max": idx, "stimulation_max": stim_max,
        "integrator_max": T * stim_max, "ok": bool(idx <= INT32_MAX and T * stim_max <= INT32_MAX),
    })

    report["stages"].extend(spiking_layer_bounds(encoder, layers))

    p_max = int((np.abs(decoder.weights.astype(np.int64)).sum(1) * T + np.abs(decoder.bias)).max())
    index = p_max * int(decoder.index_mult.max()) + (1 << (decoder.index_shift - 1))
    report["stages"].append({"stage": "decoder", "count_max": T, "pre_activation_max": p_max,
                             "index_product_max": index, "ok": bool(index <= INT32_MAX)})
    report["ok"] = all(s["ok"] for s in report["stages"])
    report["saturating"] = [s["stage"] for s in report["stages"]
                            if s.get("current_saturates") or s.get("voltage_saturates")]
    return report
