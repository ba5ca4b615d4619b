"""IntegerDecoder: output-population spike counts to actions, integers up to the last float multiply.

For action j with K output neurons, spike counts n_jk = sum_t o_jk(t), int32 weights W_jk and bias
B_j (the float bias times T times the action's scale s_j), index multiplier R_j and shift f:

    p_j = sum_k W_jk n_jk + B_j                        (p_j / (T s_j) is the float pre-activation)
    i_j = sign(p_j) ((|p_j| R_j + 2^(f-1)) >> f)       (pre-activation in steps of 2^-G)
    i_j = clip(i_j, -L, L)
    y_j = TABLE[i_j + L],   TABLE[i] = round(tanh((i - L) 2^-G) 2^14)       (int32, 14 fraction bits)
    action_j = float32(y_j) * float32(action_limit / 2^14)

R_j = round(2^(f+G) / (T s_j)). The last line is the only float stage; int32 -> float32 is exact and
one float32 multiply is IEEE-rounded, so numpy and ONNX give the same action bits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arith import ACTION_FRAC_BITS


@dataclass(frozen=True)
class IntegerDecoder:
    weights: np.ndarray      # int32 (act_dim, pop)
    bias: np.ndarray         # int32 (act_dim,)
    index_mult: np.ndarray   # int32 (act_dim,): R_j
    index_shift: int         # f
    table: np.ndarray        # int32 (2L + 1,)
    table_frac_bits: int     # G
    act_limit: float
    scale: np.ndarray        # float32 (act_dim,): s_j (for verification)

    def __post_init__(self) -> None:
        a, k = self.weights.shape
        if self.bias.shape != (a,) or self.index_mult.shape != (a,) or self.scale.shape != (a,):
            raise ValueError("decoder bias, index_mult and scale must have one entry per action")
        if self.table.ndim != 1 or self.table.size % 2 != 1:
            raise ValueError("decoder table must have an odd length 2L + 1")
        if np.any(np.abs(self.table) > (1 << ACTION_FRAC_BITS)) or self.index_shift < 1:
            raise ValueError("decoder table entries must lie in [-2^14, 2^14] and the shift be positive")
        if not self.act_limit > 0:
            raise ValueError("action limit must be positive")

    @property
    def act_dim(self) -> int:
        return self.weights.shape[0]

    @property
    def pop(self) -> int:
        return self.weights.shape[1]

    @property
    def half_table(self) -> int:
        return self.table.size // 2

    def pre_activation(self, counts: np.ndarray) -> np.ndarray:
        """(B, act_dim * pop) int32 spike counts -> p, (B, act_dim) int32."""
        n = counts.reshape(counts.shape[0], self.act_dim, self.pop)
        return (n * self.weights).sum(-1, dtype=np.int32) + self.bias

    def run(self, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Spike counts -> (integer action y, float32 action, pre-activation p), each (B, act_dim)."""
        p = self.pre_activation(counts)
        i = (np.abs(p) * self.index_mult + (1 << (self.index_shift - 1))) >> self.index_shift
        i[p < 0] *= -1
        L = self.half_table
        y = self.table[np.clip(i, -L, L) + L]
        return y, y.astype(np.float32) * np.float32(self.act_limit / (1 << ACTION_FRAC_BITS)), p
