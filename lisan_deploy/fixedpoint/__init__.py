"""The fixed-point model of a spiking actor, defined once (docs/fixed-point.md is its prose form).

One module per family of primitives, each a dataclass whose docstring states the integer equations
that its `run` method executes in numpy:

    arith        integer helpers every stage uses (truncating division, saturation) and bit widths,
                 the weight width's range 2..8 and its one check
    observation  ObservationQuantizer: float observation -> integer, normalisation folded in
    encoder      GaussianEncoder: integer receptive fields (a table) and integer integrate-and-fire;
                 Coding, the encoder's codings
    reset        Reset, the reset modes, and the questions every implementation asks them
    lif          IntegerLIF: a layer of integer current-based LIF neurons, hard/soft reset, lateral;
                 LateralTopology and ExactDtype (the type its matrix product is exact in)
    decoder      IntegerDecoder: spike counts -> integer pre-activation -> tanh table -> action
    bounds       the static bound analysis: which integer can reach what magnitude
    quantize     the quantizer: a float actor (lisan_deploy/float_spec.py) to these dataclasses

The netlist (lisan_deploy/netlist.py) and the bit-true torch forward (training/bit_true.py) take
their integers from `quantize`; the exporter (`exporters/`) builds the integer ONNX graph from the
same fields, and the runtime (`runtime/engine.py`) chains their `run` methods. `quantize` is not
imported here: it reads lisan_deploy.config, which imports this package.
"""

from .arith import ACTION_FRAC_BITS, DECAY_BITS, DECAY_ONE, STATE_BITS, STATE_MAX, div_trunc, div_trunc_pow2, saturate
from .decoder import IntegerDecoder
from .encoder import GaussianEncoder
from .lif import IntegerLIF
from .observation import ObservationQuantizer

__all__ = [
    "ACTION_FRAC_BITS", "DECAY_BITS", "DECAY_ONE", "STATE_BITS", "STATE_MAX", "div_trunc", "div_trunc_pow2", "saturate",
    "ObservationQuantizer", "GaussianEncoder", "IntegerLIF", "IntegerDecoder",
]
