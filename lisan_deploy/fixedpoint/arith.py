"""Integer arithmetic shared by every stage, and the fixed bit widths of the model.

- Decays are 12-bit fractions D in [0, 4096] (retention D / 4096, as Loihi's), applied as
  `div_trunc(x * D, 4096)`: the product is exact in int32 and the division rounds toward zero,
  which is what ONNX Runtime's int32 Div does and what Loihi's shift of the magnitude does.
- Neuron current and voltage are int32 tensors saturated to STATE_BITS = 20 signed bits
  (|x| <= 2^19 - 1), so that x * D never leaves int32: (2^19 - 1) * 4096 < 2^31.
- Actions leave the decoder as ACTION_FRAC_BITS = 14 fraction-bit integers (1.0 = 16384).
- Weights are signed mantissas of MIN_WEIGHT_BITS..MAX_WEIGHT_BITS = 2..8 bits (int8 holds them all):
  `weight_bits_problem` is the one check of a width, in one wording, for every place that takes one.
"""

from __future__ import annotations

import numbers

import numpy as np

from ..errors import LisanError

DECAY_BITS = 12
DECAY_ONE = 1 << DECAY_BITS
STATE_BITS = 20
STATE_MAX = (1 << (STATE_BITS - 1)) - 1
ACTION_FRAC_BITS = 14
INT32_MAX = (1 << 31) - 1
MIN_WEIGHT_BITS, MAX_WEIGHT_BITS = 2, 8


def weight_bits_problem(bits: object) -> str | None:
    """What is wrong with `bits` as a weight width, `must lie in 2..8, got 9`, or None for a supported
    width. Library errors prefix the field (`weight bits ...`); argparse prefixes the flag's name."""
    if isinstance(bits, numbers.Integral) and not isinstance(bits, bool) and MIN_WEIGHT_BITS <= bits <= MAX_WEIGHT_BITS:
        return None
    return f"must lie in {MIN_WEIGHT_BITS}..{MAX_WEIGHT_BITS}, got {bits}"


def check_weight_bits(bits: object) -> int:
    """`bits` as an int if it is a supported weight width; LisanError `weight bits must lie in 2..8, got 9`."""
    problem = weight_bits_problem(bits)
    if problem is not None:
        raise LisanError(f"weight bits {problem}")
    return int(bits)


def div_trunc(x: np.ndarray, d: int) -> np.ndarray:
    """x / d rounded toward zero, for integer x and a positive integer d (ONNX int32 Div)."""
    q = np.abs(x) // d
    return np.where(x < 0, -q, q).astype(x.dtype, copy=False)


def div_trunc_pow2(x: np.ndarray, shift: int) -> np.ndarray:
    """x / 2^shift rounded toward zero for int32 x: add 2^shift - 1 to negatives, then shift (floor)."""
    return (x + ((x >> 31) & ((1 << shift) - 1))) >> shift


def saturate(x: np.ndarray, limit: int = STATE_MAX) -> np.ndarray:
    """Clip to [-limit, limit] in place (ONNX Clip). Two ufuncs: np.clip's Python wrapper costs more."""
    np.minimum(x, limit, out=x)
    return np.maximum(x, -limit, out=x)


def quantize_decay(retention: float) -> int:
    """A float retention in [0, 1] as a 12-bit fraction D = round(retention * 4096)."""
    if not 0.0 <= retention <= 1.0:
        raise ValueError(f"decay {retention} outside [0, 1]")
    return int(round(retention * DECAY_ONE))


def symmetric_limit(bits: int) -> int:
    """The largest magnitude of a signed `bits`-bit integer used symmetrically: 2^(bits-1) - 1."""
    return (1 << (bits - 1)) - 1
