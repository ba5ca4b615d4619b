"""The reset modes of a spiking neuron: one named type, its semantics stated once.

What a spike o(t-1) does to its neuron's voltage at the next timestep, before the new current and the
lateral term are added (v(t) = r(t) + c(t) + W_N o(t-1)):

    HARD   r(t) = decay(v(t-1)) (1 - o(t-1))          the voltage restarts from zero (PopSAN, eq. 4)
    SOFT   r(t) = decay(v(t-1)) - R o(t-1)            the threshold is subtracted (LISAN, eq. 7);
           float: beta (V - Vth O); integer: R = round(Vth beta s 2^K), subtracted after the decay

Every implementation (torch training layers and their native kernel, the bit-true forward, the numpy
engine and its wavefront, the integer and float ONNX graphs, the bound analysis, the quantizer, the
netlist) asks the mode one of the two questions below, so that a new mode is one new member here and
an answer to each question, not a string compared across files. A `Reset` is a `Choice`
(lisan_deploy/choice.py): a `str` whose value is the name in configurations, checkpoints and
netlists, so it serialises as plain text.
"""

from __future__ import annotations

from ..choice import Choice


class Reset(Choice):
    HARD = "hard"
    SOFT = "soft"

    @property
    def zeroes_voltage(self) -> bool:
        """A spike multiplies the next decayed voltage by (1 - o)."""
        return self is Reset.HARD

    @property
    def subtracts_threshold(self) -> bool:
        """A spike subtracts the (decayed) threshold from the next voltage: the neuron needs R."""
        return self is Reset.SOFT
