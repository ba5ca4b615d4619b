"""GaussianEncoder: integer Gaussian receptive fields and integer integrate-and-fire input neurons.

For observation dimension i and receptive field k, with the quantized observation q_i (F fraction
bits), the field's centre M_ik = round(mu_ik 2^F), its inverse width S_ik = round(2^(G+R-F) / sigma_ik),
G = table_frac_bits and R = index_shift:

    d_ik = |q_i - M_ik|                                         (int32)
    j_ik = min((d_ik S_ik + 2^(R-1)) >> R, L - 1)               (|z - mu| / sigma in steps of 2^-G)
    A_ik = TABLE[j_ik],  TABLE[j] = round(exp(-(j 2^-G)^2 / 2) * 2^E),  TABLE[L-1] = 0

with E = stim_bits (A = 2^E stands for a stimulation of 1.0). Over timesteps t = 1..T, the coding:

    pop-det:  u(t) = u(t-1) + A;  e(t) = [u(t) > THETA];  u(t) <- u(t) - THETA e(t);  u(0) = 0
    pop:      e(t) = A  (graded; the first spiking layer then divides its input sum by 2^E)

THETA = round(theta 2^E) (theta = 0.999 in PopSAN). The bound analysis proves d S + 2^(R-1) < 2^31.

`run` computes pop-det in closed form: by induction on t, the number of spikes up to t is
n(t) = #{k >= 1 : k THETA < t A} = max(0, ceil(t A / THETA) - 1), provided a neuron can fire at most
once per step, which holds while T (A - THETA) < THETA (checked on construction: A <= 2^E).
Then e(t) = n(t) - n(t-1): the same spikes as the recurrence, in a few array operations. Since the
spike train of a field depends on its table index j alone, `run` reads it from a (T, L) table of
these trains, built once from the closed form: one lookup per inference instead of the arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..choice import Choice


class Coding(Choice):
    """How the encoder turns the stimulation A of its receptive fields into its output over T timesteps
    (the module docstring states the two that deploy in integers; training/encoders.py all four in torch):

    - `pop-det`:     deterministic integrate-and-fire spikes (PopSAN's encoder)
    - `pop`:         A itself at every timestep (graded, no spikes)
    - `pop-poisson`: Bernoulli(A) spikes, drawn at every timestep
    - `pop-uniform`: `pop-det` from a uniformly random initial phase

    The stochastic two train only: they need a random number generator on chip, which the netlist does
    not specify.
    """

    POP_DET = "pop-det"
    POP = "pop"
    POP_POISSON = "pop-poisson"
    POP_UNIFORM = "pop-uniform"

    @property
    def graded(self) -> bool:
        """The output is the stimulation itself: the first spiking layer divides its input sum by 2^E."""
        return self is Coding.POP

    @property
    def deploys(self) -> bool:
        """The netlist, the integer ONNX model and the C code implement it (no random numbers)."""
        return self in (Coding.POP_DET, Coding.POP)


@dataclass(frozen=True)
class GaussianEncoder:
    centers: np.ndarray        # int32 (obs_dim, pop): M_ik
    inv_width: np.ndarray      # int32 (obs_dim, pop): S_ik
    index_shift: int           # R
    table: np.ndarray          # int32 (L,): TABLE, last entry 0
    table_frac_bits: int       # G
    stim_bits: int             # E
    threshold: int             # THETA
    coding: Coding             # pop-det or pop (`Coding.deploys`)
    timesteps: int             # T

    def __post_init__(self) -> None:
        if self.centers.shape != self.inv_width.shape or self.centers.ndim != 2:
            raise ValueError("encoder centers and inv_width must both be (obs_dim, pop)")
        object.__setattr__(self, "coding", Coding.coerce(self.coding))
        if not (isinstance(self.coding, Coding) and self.coding.deploys):
            deployable = [c.value for c in Coding if c.deploys]
            raise ValueError(f"encoder coding must be one of {', '.join(deployable)}, not {self.coding!r}")
        if self.table.ndim != 1 or self.table.size < 2 or self.table[-1] != 0:
            raise ValueError("encoder table must be a vector whose last entry is 0")
        if np.any(self.inv_width < 0) or self.index_shift < 1 or self.timesteps < 1 or self.threshold < 1:
            raise ValueError("encoder widths, shift, threshold and timesteps must be positive")
        if np.any(self.table < 0) or np.any(self.table > (1 << self.stim_bits)):
            raise ValueError("encoder table entries must lie in [0, 2^stim_bits]")
        if (self.coding is Coding.POP_DET
                and self.timesteps * (int(self.table.max()) - self.threshold) >= self.threshold):
            raise ValueError("encoder threshold too low for its table: a neuron could fire twice in one step")

    @property
    def size(self) -> int:
        return self.centers.size

    def table_index(self, q: np.ndarray) -> np.ndarray:
        """(B, obs_dim) int32 -> j, (B, obs_dim * pop) int32."""
        d = np.abs(q[:, :, None] - self.centers[None])
        j = (d * self.inv_width + (1 << (self.index_shift - 1))) >> self.index_shift
        np.minimum(j, self.table.size - 1, out=j)
        return j.reshape(q.shape[0], -1)

    def stimulation(self, q: np.ndarray) -> np.ndarray:
        """(B, obs_dim) int32 -> A, (B, obs_dim * pop) int32."""
        return self.table[self.table_index(q)]

    def spike_trains(self, a: np.ndarray) -> np.ndarray:
        """pop-det in closed form: A (B, M) int32 -> e (T, B, M) int32 spikes."""
        t = np.arange(1, self.timesteps + 1, dtype=np.int32).reshape(-1, 1, 1)
        n = (t * a + (self.threshold - 1)) // self.threshold - 1   # ceil(t A / THETA) - 1
        np.maximum(n, 0, out=n)
        return np.diff(n, axis=0, prepend=0).astype(np.int32)

    @cached_property
    def _train_table(self) -> np.ndarray:
        """(T, L) int32: column j is the spike train of a field whose table index is j."""
        return np.ascontiguousarray(self.spike_trains(self.table[None, :])[:, 0, :])

    def run(self, q: np.ndarray) -> np.ndarray:
        """(B, obs_dim) int32 -> encoder output e, (T, B, obs_dim * pop) int32 (spikes 0/1, or A for `pop`)."""
        if self.coding.graded:
            a = self.stimulation(q)
            return np.broadcast_to(a, (self.timesteps, *a.shape))
        return self._train_table[:, self.table_index(q)]
