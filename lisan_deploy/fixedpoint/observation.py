"""ObservationQuantizer: the float observation as an integer, with the actor's normalisation folded in.

For observation dimension i, with the actor's running statistics m_i, v_i, clip c and F fraction bits:

    g_i = float32(2^F / sqrt(v_i + eps)),   h_i = float32(-m_i * g_i)          (folded at export)
    t_i = float32(float32(x_i * g_i) + h_i)                    (two float32 operations, IEEE rounded)
    q_i = round_half_even(clip(t_i, -c 2^F, c 2^F))            (int32)

so q_i / 2^F is the normalised observation clip((x - m) / sqrt(v + eps), -c, c). float32 multiply,
add, clip and round-half-to-even give the same bits in numpy and in ONNX (Mul, Add, Clip, Round).
A NaN observation is refused before this stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ObservationQuantizer:
    gain: np.ndarray    # float32 (obs_dim,)
    offset: np.ndarray  # float32 (obs_dim,)
    frac_bits: int      # F
    q_max: int          # c * 2^F

    def __post_init__(self) -> None:
        if self.gain.dtype != np.float32 or self.offset.dtype != np.float32:
            raise ValueError("observation gain and offset must be float32")
        if self.gain.shape != self.offset.shape or self.gain.ndim != 1:
            raise ValueError("observation gain and offset must be vectors of one length")
        if not (np.all(np.isfinite(self.gain)) and np.all(self.gain > 0) and np.all(np.isfinite(self.offset))):
            raise ValueError("observation gain must be finite and positive, offset finite")
        if self.q_max <= 0:
            raise ValueError("observation q_max must be positive")

    @property
    def dim(self) -> int:
        return self.gain.shape[0]

    def run(self, obs: np.ndarray) -> np.ndarray:
        """(B, obs_dim) float observations -> (B, obs_dim) int32."""
        t = obs.astype(np.float32, copy=False) * self.gain + self.offset
        lim = np.float32(self.q_max)
        return np.rint(np.clip(t, -lim, lim)).astype(np.int32)
