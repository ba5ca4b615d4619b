"""All spiking layers of a netlist advanced together, as a wavefront over (layer, timestep).

`IntegerLIF.run` (lisan_deploy/fixedpoint/lif.py) states the equations and runs one layer through all
T timesteps. At the batch sizes of closed-loop control the engine is bound by the number of numpy
calls (a few microseconds each), not by arithmetic: T timesteps x L layers x about eight calls.

Layer l at timestep t needs the spikes of layer l-1 at t and its own at t-1. Schedule it at global
step g = t + l: both inputs were produced at step g-1. So at every global step all layers whose
timestep lies in [0, T) advance together, and with the states of all layers side by side in one
array (neurons of layer 0, then layer 1, ...) the active layers are one contiguous slice:

    for g = 0 .. T+L-2, active layers l with 0 <= g - l < T, spikes S[g] of step g (S[-1] = 0):
        ff_l = W_l 2^K o_{l-1}(t) + b_l       = S[g-1] (layer l-1's slice) @ W_l^T 2^K + b_l,  l >= 1
        ff_0 = layer 0's feedforward at t = g (all T at once, IntegerLIF.feedforward)
        (c, v) = trunc((c, v) D / 4096)        one multiply and one truncation for every active neuron
        c += ff;  c = sat(c)
        hard: v = v (1 - o(t-1))
        lateral: v += o(t-1) @ (W_N 2^K - diag R)^T (per layer);  soft without lateral: v -= R o(t-1)
        v += c;  v = sat(v);  o(t) = [v > THETA]

T + L - 1 steps of one set of elementwise calls instead of T x L. A layer's state is zero before its
first step, which is exactly the c(0) = v(0) = o(0) = 0 of the equations, so no step is special.

Exactness: as in IntegerLIF.run, the state is float64 holding integers (every product with D / 4096
and every sum is exact below 2^53), the matrix products are float32 when the bound analysis shows
every partial sum, scaled by 2^K, below 2^24 (else float64), and saturation is applied where the
analysis says it can be reached (elsewhere it is the identity). The results are the same integers
as the per-layer path and the integer ONNX model; tests/test_onnx_export.py compares every one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from lisan_deploy.fixedpoint.arith import DECAY_ONE, saturate
from lisan_deploy.fixedpoint.lif import ExactDtype, IntegerLIF

FLOAT32_EXACT = ExactDtype.FLOAT32.integer_limit


def wavefront_supported(layers: tuple[IntegerLIF, ...]) -> bool:
    """One reset rule for all layers, and only the first layer takes a graded (shifted) input."""
    return (len(layers) > 0 and len({layer.reset for layer in layers}) == 1
            and all(layer.input_shift == 0 for layer in layers[1:])
            and all(layers[i].fan_in == layers[i - 1].size for i in range(1, len(layers))))


class Wavefront:
    """The layers of one netlist, prepared for `run` (weights scaled and laid out once)."""

    def __init__(self, layers: tuple[IntegerLIF, ...], timesteps: int, bounds: list[dict]):
        """`bounds`: the layers' bound analysis (lisan_deploy.fixedpoint.bounds.spiking_layer_bounds)."""
        if not wavefront_supported(layers):
            raise ValueError("these layers cannot run as one wavefront (mixed resets or graded hidden inputs)")
        self.layers, self.timesteps = layers, timesteps
        sizes = [layer.size for layer in layers]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int).tolist()
        n = self.offsets[-1]
        exact32 = all(b["feedforward_max"] < FLOAT32_EXACT for b in bounds) and all(
            b["accumulator_max"] << b["weight_shift"] < FLOAT32_EXACT for b in bounds[1:])
        self.dtype = np.float32 if exact32 else np.float64
        self.decay = np.empty((2, 1, n), np.float64)
        self.theta = np.empty(n, np.float64)
        self.bias = np.zeros(n, np.float64)  # layers >= 1; layer 0's bias is in its feedforward
        self.decrement = np.zeros(n, self.dtype)  # R of soft-reset layers without lateral weights
        self.weights: list[np.ndarray | None] = [None]  # W_l^T 2^K, layer l >= 1
        self.spike_matrices: list[np.ndarray | None] = []
        for i, layer in enumerate(layers):
            s = slice(self.offsets[i], self.offsets[i + 1])
            self.decay[0, 0, s] = layer.current_decay / DECAY_ONE
            self.decay[1, 0, s] = layer.voltage_decay / DECAY_ONE
            self.theta[s] = layer.threshold
            if i:
                self.bias[s] = layer.bias
                w = layer.weights.T.astype(np.float64) * (1 << layer.weight_shift)
                self.weights.append(np.ascontiguousarray(w, dtype=self.dtype))
            if layer.lateral_topology.connects:  # (None when every lateral weight and R is zero)
                m = layer.spike_matrix
                self.spike_matrices.append(None if m is None else m.astype(self.dtype, copy=False))
            else:  # a diagonal spike matrix (the soft reset alone) is cheaper elementwise
                self.spike_matrices.append(None)
                if layer.reset.subtracts_threshold:
                    self.decrement[s] = layer.reset_decrement
        self.hard = layers[0].reset.zeroes_voltage
        reach = [layer.saturation_reachable(timesteps) for layer in layers]
        self.clip_c = any(r[0] for r in reach)
        self.clip_v = any(r[1] for r in reach)
        self._plans: dict[int, _Plan] = {}

    def _plan(self, batch: int) -> "_Plan":
        plan = self._plans.get(batch)
        if plan is None:
            if len(self._plans) >= 8:  # a few batch sizes recur (1 in the loop, one for verification)
                self._plans.clear()
            plan = self._plans[batch] = _Plan(self, batch)
        return plan

    def run(self, x: np.ndarray) -> list[np.ndarray]:
        """Layer 0's input (T, B, M0) -> spikes of every layer, each (T, B, N_l) float32 0/1.

        The returned arrays are fresh; the working buffers are reused by the next call, so one
        Wavefront must not run in several threads at once."""
        plan = self._plan(x.shape[1])
        ff0 = self.layers[0].feedforward(x)
        plan.spikes.fill(0)  # S[-1] = 0, and a layer's o(t-1) before its first step
        plan.state.fill(0)
        if plan.keep is not None:
            plan.keep.fill(1)
        for g, step in enumerate(plan.steps):
            ff0_dst, matmuls, st, decay, c, v, ff, bias, keep, laterals, reset, theta, out = step
            if ff0_dst is not None:
                ff0_dst[...] = ff0[g]
            for src, w, dst in matmuls:
                np.matmul(src, w, out=dst)
            np.multiply(st, decay, out=st)
            np.trunc(st, out=st)
            c += ff
            if bias is not None:
                c += bias
            if self.clip_c:
                saturate(c)
            if keep is not None:
                v *= keep
            for src, m, dst in laterals:
                dst += src @ m
            if reset is not None:
                prev_spikes, decrement, scratch = reset
                np.multiply(prev_spikes, decrement, out=scratch)
                v -= scratch
            v += c
            if self.clip_v:
                saturate(v)
            np.greater(v, theta, out=out)
            if keep is not None:  # the hard reset of the next step: 1 - o(t)
                np.less_equal(v, theta, out=keep)
        spikes = plan.spikes.astype(np.float32)  # a copy: the plan's buffers are reused by the next call
        off, T = self.offsets, self.timesteps
        return [spikes[1 + i: 1 + i + T, :, off[i]: off[i + 1]] for i in range(len(self.layers))]


class _Step(NamedTuple):
    """The views one global step works on (slicing costs as much as a small ufunc call here)."""

    ff0_dst: np.ndarray | None   # where layer 0's feedforward goes, if layer 0 is active
    matmuls: list                # (spikes of layer l-1, W_l^T 2^K, feedforward slot of layer l)
    state: np.ndarray            # (2, B, active) c and v of the active layers
    decay: np.ndarray            # (2, 1, active) D_a / 4096, D_b / 4096
    current: np.ndarray          # state[0]
    voltage: np.ndarray          # state[1]
    ff: np.ndarray               # feedforward of the active layers
    bias: np.ndarray | None      # bias of active layers >= 1 (zeros in layer 0's slice)
    keep: np.ndarray | None      # hard reset: 1 - o(t-1), rewritten as 1 - o(t)
    laterals: list               # (o(t-1) of layer l, its spike matrix, its voltage slice)
    reset: tuple | None          # soft reset without lateral: (o(t-1), R, scratch)
    theta: np.ndarray            # thresholds of the active layers
    out: np.ndarray              # where o(t) of the active layers goes


class _Plan:
    """Buffers for one batch size and the views of every global step."""

    def __init__(self, wf: Wavefront, batch: int):
        T, L, off = wf.timesteps, len(wf.layers), wf.offsets
        n = off[-1]
        self.spikes = np.zeros((T + L, batch, n), wf.dtype)  # spikes[g + 1] = o of global step g
        self.state = np.zeros((2, batch, n), np.float64)
        ff = np.zeros((batch, n), wf.dtype)
        self.keep = np.ones((batch, n), np.float64) if wf.hard else None
        self.steps = []
        scratch = np.zeros((batch, n), wf.dtype)
        for g in range(T + L - 1):
            first, last = max(0, g - T + 1), min(L - 1, g)
            a, b = off[first], off[last + 1]
            prev = self.spikes[g]
            matmuls = [(prev[:, off[i - 1]: off[i]], wf.weights[i], ff[:, off[i]: off[i + 1]])
                       for i in range(max(first, 1), last + 1)]
            st = self.state[:, :, a:b]
            v = st[1]
            laterals = [(prev[:, off[i]: off[i + 1]], wf.spike_matrices[i], v[:, off[i] - a: off[i + 1] - a])
                        for i in range(first, last + 1) if wf.spike_matrices[i] is not None]
            keep = None if self.keep is None else self.keep[:, a:b]
            reset = (prev[:, a:b], wf.decrement[a:b], scratch[:, a:b]) if wf.decrement[a:b].any() else None
            self.steps.append(_Step(
                ff[:, : off[1]] if first == 0 else None, matmuls, st, wf.decay[:, :, a:b], st[0], v,
                ff[:, a:b], wf.bias[a:b] if last >= 1 else None, keep, laterals, reset, wf.theta[a:b],
                self.spikes[g + 1][:, a:b]))
