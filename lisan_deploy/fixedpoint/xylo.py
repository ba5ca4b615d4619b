"""The xylo-v2 profile: Xylo core v2 (Xylo Audio 2, syns61201) as xylosim 0.1.3 computes it, in numpy.

The rules below are read from xylosim 0.1.3's sources (src/v2/cpp/XyloIAFNeuron.cpp, XyloLayer.cpp);
tests/test_xylo.py checks this module against xylosim itself, every current, voltage and spike.

The network is one recurrent population of hidden neurons (the reservoir) and a few readout neurons.
An actor's spiking layers map onto it as blocks: the hidden layers are blocks of the reservoir, the
output population is the readout. Each hidden neuron has two synapses: synapse 1 takes the block's
feed-forward input (the input channels for the first block, the previous block's spikes otherwise),
synapse 2 its lateral weights (the block's own spikes). Every quantity is an integer:

    int8 weights w, a left shift s per stage (input, recurrent, readout): an event adds w << s (int16)
    16-bit state: i (each synapse), v; sat(x) clips to [-32768, 32767]
    dec(x, d) = x >> d (arithmetic shift, i.e. floor), or sign(x) where that is 0: the decay never stalls
    D(x, d)   = x - dec(x, d)      (retention about 1 - 2^-d; positive x rounds up, negative toward zero)

Timestep t (xylosim's order): deliver, then evolve every neuron, then the readout:

    i <- sat(... sat(sat(i + n_1 (w_1 << s)) + n_2 (w_2 << s)) ...)   one saturating add per source, in
         source order (input channels, then hidden neurons by index); n_j the events of source j:
         input counts at t, capped at 15; hidden spike counts of t-1 (at most 31)
    i <- D(i, dash_syn)                                   (the step's own input decays with it)
    dv = sat(sat(-dec(v, dash_mem) + i_1 + i_2) + bias)
    v  <- sat(v + dv)
    n  = min(floor(v / theta), max_spikes) if v >= theta else 0;   v <- v - n theta   (subtractive reset)

max_spikes is 31 for hidden neurons and 1 for readout neurons; theta >= 1. Since the recurrent weights
carry the previous step's spikes, block k (1-based) answers input of step t at step t + k - 1 and the
readout at t + H (H hidden blocks): the input's T steps are followed by H steps without input, and the
decoder counts the readout's spikes of the last T steps (`readout_window`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .lif import LateralTopology, Synapses, lateral_weights_problem
from .reset import Reset

STATE_BITS = 16
STATE_MIN, STATE_MAX = -(1 << (STATE_BITS - 1)), (1 << (STATE_BITS - 1)) - 1
MAX_INPUT_COUNT = 15     # xylosim MAX_NUM_INP_SPIKES: events per input channel and step that reach synapses
MAX_HIDDEN_SPIKES = 31   # MAX_NUM_SPIKES: spikes per hidden neuron and step
MAX_READOUT_SPIKES = 1   # MAX_NUM_OUT_SPIKES
MAX_DASH = 15            # 4-bit decay shifts
MAX_WEIGHT_SHIFT = 8     # (w << s) of every int8 w fits int16 up to s = 8


def wrap16(x: np.ndarray) -> np.ndarray:
    """x as C's conversion to int16_t gives it (two's complement wrap-around)."""
    return ((x.astype(np.int64) + (1 << 15)) & 0xFFFF) - (1 << 15)


def sat16(x: np.ndarray) -> np.ndarray:
    return np.clip(x, STATE_MIN, STATE_MAX)


def decay_step(x: np.ndarray, dash: int) -> np.ndarray:
    """dec(x, d): x >> d, or sign(x) where the shift gives 0 (xylosim's `decay`)."""
    d = x >> dash
    return np.where((d == 0) & (x != 0), np.sign(x), d)


def decayed(x: np.ndarray, dash: int) -> np.ndarray:
    """D(x, d) = x - dec(x, d)."""
    return x - decay_step(x, dash)


def retention(dash: int) -> float:
    """The float retention a shift decay stands for: 1 - 2^-d."""
    return 1.0 - 2.0 ** -dash


def accumulate(i0: np.ndarray, n: np.ndarray, w: np.ndarray, pos_t: np.ndarray, neg_t: np.ndarray) -> np.ndarray:
    """The saturating sum of xylosim's delivery: i0 (B, N) plus n (B, M) events through w (N, M) shifted
    weights (int64), one saturating add per source m in order. pos_t, neg_t: w's positive and negative
    parts, transposed, float64 (their products are exact: every sum is far below 2^53).

    Where no partial sum can leave the int16 range (i0 plus all positive contributions, and plus all
    negative ones, both inside it) the result is the plain sum; elsewhere `saturating_sum` runs the adds."""
    x = n.astype(np.float64)
    pos = (x @ pos_t).astype(np.int64)
    neg = (x @ neg_t).astype(np.int64)
    out = i0 + pos + neg
    unsafe = (i0 + pos > STATE_MAX) | (i0 + neg < STATE_MIN)
    if unsafe.any():
        b, k = np.nonzero(unsafe)
        counts = n.astype(np.int64)
        for c in range(0, b.size, _ROWS_AT_ONCE):
            bc, kc = b[c:c + _ROWS_AT_ONCE], k[c:c + _ROWS_AT_ONCE]
            out[bc, kc] = saturating_sum(i0[bc, kc], counts[bc] * w[kc])
    return out


_ROWS_AT_ONCE = 2048  # rows of (rows, M) int64 terms held at once by `accumulate`
_UNBOUNDED = 1 << 62  # the identity map's bounds: beyond every sum of int16 terms


def saturating_sum(start: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """clip(...clip(clip(start + t_0) + t_1)... + t_(M-1)), each add saturating to int16, per row:
    start (R,), terms (R, M) int64.

    Each add is the map x -> clip(x + a, lo, hi), and such maps compose into one of the same form:
    clip(clip(x + a1, lo1, hi1) + a2, lo2, hi2) = clip(x + a1 + a2, clip(lo1 + a2, lo2, hi2),
    clip(hi1 + a2, lo2, hi2)). Composing neighbours pairwise takes log2(M) array operations instead of M
    in-order adds; the integers are the same."""
    a = terms
    lo = np.full_like(a, STATE_MIN)
    hi = np.full_like(a, STATE_MAX)
    while a.shape[1] > 1:
        if a.shape[1] % 2:  # the identity map, last
            a, lo, hi = (np.pad(x, ((0, 0), (0, 1)), constant_values=v) for x, v in
                         ((a, 0), (lo, -_UNBOUNDED), (hi, _UNBOUNDED)))
        a1, a2, lo1, lo2, hi1, hi2 = a[:, 0::2], a[:, 1::2], lo[:, 0::2], lo[:, 1::2], hi[:, 0::2], hi[:, 1::2]
        a, lo, hi = a1 + a2, np.clip(lo1 + a2, lo2, hi2), np.clip(hi1 + a2, lo2, hi2)
    return np.clip(start + a[:, 0], lo[:, 0], hi[:, 0])


@dataclass(frozen=True)
class XyloBlock(Synapses):
    """One layer of the actor on Xylo: hidden neurons of the reservoir, or (`readout`) the readout.

    `weight_shift` is the shift of the stage that carries synapse 1's events (input for the first block,
    recurrent for the others, readout for the readout); `lateral_shift` the recurrent stage's, which
    carries synapse 2. `scale` (state units per float unit, per neuron) is for verification only."""

    name: str
    weights: np.ndarray          # int8 (N, M): synapse 1
    bias: np.ndarray             # int32 (N,), int16 range
    threshold: np.ndarray        # int32 (N,), 1..32767
    dash_syn: int                # synapse 1's decay shift
    dash_mem: int                # the voltage's decay shift
    weight_shift: int
    scale: np.ndarray            # float32 (N,)
    readout: bool = False
    lateral_weights: np.ndarray | None = None   # int8 (N, N): synapse 2, the block's own spikes of t-1
    dash_syn2: int = 1
    lateral_shift: int = 0
    lateral_topology: LateralTopology = LateralTopology.NONE
    lateral_k: int = 0
    meta: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lateral_topology", LateralTopology.coerce(self.lateral_topology))
        for message in self.problems():
            raise ValueError(f"layer {self.name}: {message}")

    def problems(self) -> list[str]:
        """What makes this block impossible for xylosim, one sentence each ([] for a sound block)."""
        w, n = self.weights, self.weights.shape[0] if self.weights.ndim == 2 else 0
        out = []
        if w.ndim != 2 or w.dtype != np.int8:
            return ["weights must be an int8 matrix (neurons x inputs)"]
        if not (self.bias.shape == self.threshold.shape == self.scale.shape == (n,)):
            out.append("bias, threshold and scale must have one entry per neuron")
        elif np.any(self.threshold < 1) or np.any(self.threshold > STATE_MAX):
            out.append(f"thresholds must lie in 1..{STATE_MAX}")
        elif np.any(np.abs(self.bias.astype(np.int64)) > STATE_MAX + (self.bias < 0)):
            out.append("biases must fit int16")
        for what, d in (("dash_syn", self.dash_syn), ("dash_syn2", self.dash_syn2), ("dash_mem", self.dash_mem)):
            if not 0 <= d <= MAX_DASH:
                out.append(f"{what} {d} outside 0..{MAX_DASH}")
        for what, s in (("weight_shift", self.weight_shift), ("lateral_shift", self.lateral_shift)):
            if not 0 <= s <= MAX_WEIGHT_SHIFT:
                out.append(f"{what} {s} outside 0..{MAX_WEIGHT_SHIFT}")
        if not isinstance(self.lateral_topology, LateralTopology):
            out.append(LateralTopology.refusal(self.lateral_topology, "lateral topology"))
        elif self.lateral_topology.connects:
            problem = lateral_weights_problem(self.lateral_weights, n, self.lateral_topology, self.lateral_k)
            if self.readout:
                out.append("readout neurons have no recurrent synapses (no lateral weights)")
            elif problem is not None:
                out.append(problem)
        return out

    # What every netlist layer answers beside its synapses (reports).
    @property
    def input_shift(self) -> int:
        return 0  # events, never graded stimulation

    @property
    def reset(self) -> Reset:
        return Reset.SOFT

    @property
    def max_spikes(self) -> int:
        return MAX_READOUT_SPIKES if self.readout else MAX_HIDDEN_SPIKES

    @cached_property
    def _ff(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return _shifted(self.weights, self.weight_shift)

    @cached_property
    def _lat(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        if not self.lateral_topology.connects:
            return None
        return _shifted(self.lateral_weights, self.lateral_shift)

    def step(self, state: dict, x: np.ndarray, own_previous: np.ndarray) -> np.ndarray:
        """One timestep in place on `state` (i1, i2, v: (B, N) int64): x (B, M) events into synapse 1,
        own_previous (B, N) this block's spikes of the step before into synapse 2; returns the spikes."""
        w, pos, neg = self._ff
        i1 = decayed(accumulate(state["i1"], x, w, pos, neg), self.dash_syn)
        i2 = state["i2"]
        if self._lat is not None:
            lw, lpos, lneg = self._lat
            i2 = decayed(accumulate(i2, own_previous, lw, lpos, lneg), self.dash_syn2)
        v = state["v"]
        dv = sat16(wrap16(-decay_step(v, self.dash_mem)) + i1 + i2)
        v = sat16(v + sat16(dv + self.bias))
        theta = self.threshold.astype(np.int64)
        spikes = np.where(v >= theta, np.minimum(v // theta, self.max_spikes), 0)
        v = v - spikes * theta
        state.update(i1=i1, i2=i2, v=v)
        return spikes


def _shifted(w: np.ndarray, shift: int):
    """(w << shift as int16, its positive part^T, its negative part^T) for `accumulate`."""
    ws = wrap16(w.astype(np.int64) << shift)
    return ws, np.ascontiguousarray(np.maximum(ws, 0).T, np.float64), np.ascontiguousarray(np.minimum(ws, 0).T,
                                                                                           np.float64)


@dataclass
class XyloTrace:
    """Every block's spikes (S, B, N) int32 and, recorded, its i1, i2 and v after each step."""

    spikes: list = field(default_factory=list)
    i1: list = field(default_factory=list)
    i2: list = field(default_factory=list)
    v: list = field(default_factory=list)


def run_blocks(blocks, counts: np.ndarray, record: bool = False) -> XyloTrace:
    """Input events (S, B, C) through the blocks (hidden blocks in order, the readout last) for S steps,
    from rest: block 1 takes the events of step t, every later block the spikes of the block before at
    t-1, each block's synapse 2 its own spikes of t-1."""
    S, B, _ = counts.shape
    x_in = np.minimum(counts.astype(np.int64), MAX_INPUT_COUNT)
    states = [{k: np.zeros((B, b.size), np.int64) for k in ("i1", "i2", "v")} for b in blocks]
    previous = [np.zeros((B, b.size), np.int64) for b in blocks]
    trace = XyloTrace()
    for name in ("spikes", "i1", "i2", "v") if record else ("spikes",):
        getattr(trace, name).extend(np.zeros((S, B, b.size), np.int32) for b in blocks)
    for t in range(S):
        now = []
        for k, block in enumerate(blocks):
            x = x_in[t] if k == 0 else previous[k - 1]
            now.append(block.step(states[k], x, previous[k]))
            trace.spikes[k][t] = now[-1]
            if record:
                for name in ("i1", "i2", "v"):
                    getattr(trace, name)[k][t] = states[k][name]
        previous = now
    return trace


def hidden_blocks(blocks) -> int:
    """H: the number of reservoir blocks (every block but the readout)."""
    return sum(1 for b in blocks if not b.readout)


def readout_window(blocks, timesteps: int) -> slice:
    """The steps whose readout spikes the decoder counts: the last `timesteps` of timesteps + H."""
    h = hidden_blocks(blocks)
    return slice(h, h + timesteps)


def stage_shifts(blocks) -> dict[str, int]:
    """Xylo's three weight shifts (one per stage) as the blocks hold them."""
    hidden = [b for b in blocks if not b.readout]
    rec = [b.weight_shift for b in hidden[1:]] + [b.lateral_shift for b in hidden if b.lateral_topology.connects]
    return {"input": hidden[0].weight_shift if hidden else 0, "recurrent": rec[0] if rec else 0,
            "readout": blocks[-1].weight_shift}


def structure_problems(blocks) -> list[str]:
    """What the reservoir's structure forbids (the netlist checks that the blocks chain): the readout is
    the last block and the only one, after at least one hidden block, and one shift per stage (synapse 1
    of the first block: input; synapse 1 of every later hidden block and every synapse 2: recurrent)."""
    problems = []
    if not blocks or not blocks[-1].readout or any(b.readout for b in blocks[:-1]):
        return ["the last layer, and only it, must be the readout"]
    if hidden_blocks(blocks) < 1:
        return ["a xylo-v2 netlist needs at least one hidden block before the readout"]
    shifts = stage_shifts(blocks)
    hidden = blocks[:-1]
    rec = [(f"layer {b.name}", b.weight_shift) for b in hidden[1:]]
    rec += [(f"layer {b.name} lateral", b.lateral_shift) for b in hidden if b.lateral_topology.connects]
    odd = [where for where, s in rec if s != shifts["recurrent"]]
    if odd:
        problems.append(f"one recurrent weight shift for the whole reservoir: {', '.join(odd)} differ")
    return problems


def saturation_report(blocks) -> dict:
    """Which blocks' currents can reach the int16 limit (saturation is part of the profile, never an
    overflow): the largest current one step of events can add, against 32767."""
    stages = []
    for k, b in enumerate(blocks):
        events = MAX_INPUT_COUNT if k == 0 else MAX_HIDDEN_SPIKES
        step = int(np.abs(b._ff[0]).sum(1).max()) * events
        lat = int(np.abs(b._lat[0]).sum(1).max()) * MAX_HIDDEN_SPIKES if b._lat is not None else 0
        stages.append({"stage": b.name, "current_step_max": step, "lateral_step_max": lat,
                       "current_saturates": bool(max(step, lat) > STATE_MAX), "ok": True})
    return {"profile": "xylo-v2", "state_max": STATE_MAX, "stages": stages, "ok": True,
            "saturating": [s["stage"] for s in stages if s["current_saturates"]]}


def block_to_dict(b: XyloBlock, encode) -> dict:
    lateral = {"topology": b.lateral_topology.value, "k": b.lateral_k}
    if b.lateral_topology.connects:
        lateral.update(weights=encode(b.lateral_weights), dash_syn=b.dash_syn2, weight_shift=b.lateral_shift)
    return {"name": b.name, "neuron": "xylo-v2-iaf", "role": "readout" if b.readout else "hidden", "size": b.size,
            "fan_in": b.fan_in, "weights": encode(b.weights), "bias": encode(b.bias),
            "threshold": encode(b.threshold), "dash_syn": b.dash_syn, "dash_mem": b.dash_mem,
            "weight_shift": b.weight_shift, "scale": encode(b.scale), "lateral": lateral}


def block_from_dict(d: dict, array) -> XyloBlock:
    """array(dict, key, where) decodes one array field (netlist.py's `_arr`)."""
    where, lat = f"layer {d['name']}", d["lateral"]
    connects = LateralTopology.parse(lat["topology"], "lateral topology").connects
    block = XyloBlock(
        name=d["name"], weights=array(d, "weights", where), bias=array(d, "bias", where),
        threshold=array(d, "threshold", where), dash_syn=d["dash_syn"], dash_mem=d["dash_mem"],
        weight_shift=d["weight_shift"], scale=array(d, "scale", where), readout=d["role"] == "readout",
        lateral_weights=array(lat, "weights", where + " lateral") if connects else None,
        dash_syn2=lat.get("dash_syn", 1), lateral_shift=lat.get("weight_shift", 0),
        lateral_topology=lat["topology"], lateral_k=lat["k"])
    if (block.size, block.fan_in) != (d["size"], d["fan_in"]):
        raise ValueError(f"{where}: declares size {d['size']} and fan_in {d['fan_in']} but its weights are "
                         f"{block.size} x {block.fan_in}")
    return block


_INT = {"type": "integer"}
# The JSON Schema of a xylo-v2 layer and of its fixed_point section (netlist.py puts them in place of
# the lisan-int32 ones).
LAYER_SCHEMA = {
    "type": "object",
    "required": ["name", "neuron", "role", "size", "fan_in", "weights", "bias", "threshold", "dash_syn", "dash_mem",
                 "weight_shift", "scale", "lateral"],
    "properties": {
        "name": {"type": "string"}, "neuron": {"const": "xylo-v2-iaf"}, "role": {"enum": ["hidden", "readout"]},
        "size": {"type": "integer", "minimum": 1}, "fan_in": {"type": "integer", "minimum": 1},
        "weights": {"$ref": "#/$defs/int8_array"}, "bias": {"$ref": "#/$defs/int32_array"},
        "threshold": {"$ref": "#/$defs/int32_array"},
        "dash_syn": {"type": "integer", "minimum": 0, "maximum": MAX_DASH},
        "dash_mem": {"type": "integer", "minimum": 0, "maximum": MAX_DASH},
        "weight_shift": {"type": "integer", "minimum": 0, "maximum": MAX_WEIGHT_SHIFT},
        "scale": {"$ref": "#/$defs/float32_array"},
        "lateral": {"type": "object", "required": ["topology", "k"], "properties": {
            "topology": {"enum": LateralTopology.values()}, "k": _INT, "weights": {"$ref": "#/$defs/int8_array"},
            "dash_syn": {"type": "integer", "minimum": 0, "maximum": MAX_DASH},
            "weight_shift": {"type": "integer", "minimum": 0, "maximum": MAX_WEIGHT_SHIFT}},
            "additionalProperties": False},
    },
    "additionalProperties": False,
}
COUNT_ENCODER_SCHEMA = {
    "type": "object", "required": ["coding", "timesteps", "obs_dim", "split", "q_max", "count_max"],
    "properties": {"coding": {"const": "count"}, "timesteps": {"type": "integer", "minimum": 1, "maximum": 64},
                   "obs_dim": {"type": "integer", "minimum": 1}, "split": {"type": "integer", "minimum": 0},
                   "q_max": {"type": "integer", "minimum": 1},
                   "count_max": {"type": "integer", "minimum": 1, "maximum": MAX_INPUT_COUNT}},
    "additionalProperties": False,
}
FIXED_POINT = {"profile": "xylo-v2", "state_bits": STATE_BITS, "action_frac_bits": 14,
               "input_count_max": MAX_INPUT_COUNT, "hidden_spikes_max": MAX_HIDDEN_SPIKES,
               "readout_spikes_max": MAX_READOUT_SPIKES, "decay": "v - max(v >> d, sign v)",
               "simulator": "xylosim 0.1.3"}
FIXED_POINT_SCHEMA = {
    "type": "object", "required": ["profile", "weight_bits", "state_bits", "action_frac_bits"],
    "properties": {"profile": {"const": "xylo-v2"}, "weight_bits": {"type": "integer", "minimum": 2, "maximum": 8},
                   "state_bits": {"const": STATE_BITS}, "action_frac_bits": {"const": 14}},
}
