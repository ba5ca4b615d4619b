"""Spiking layers: current-based LIF with hard or soft reset and optional lateral interactions.

For a layer of N neurons with feedforward weights W (N x M), bias b, lateral weights W_N (N x N, zero
diagonal, `full` or `band` topology), current decay a, voltage decay beta, threshold Vth and input
spikes x(t) from the layer below *at the same timestep* (as in PopSAN's code), for t = 1..T:

    I(t) = a I(t-1) + W x(t) + b                                       (eq. 3)
    hard reset (PopSAN, eq. 4):  V(t) = beta V(t-1) (1 - O(t-1)) + I(t)
    soft reset (eq. 7):          V(t) = beta (V(t-1) - Vth O(t-1)) + I(t)
    lateral (eq. 8), either reset:  V(t) += W_N O(t-1)
    O(t) = [V(t) > Vth]                                                (eq. 5)
    (or, with NeuronParams.max_spikes = m > 1 and the soft reset, O(t) = min(floor(V(t) / Vth), m):
    every whole multiple of the threshold fires, as Xylo's hidden neurons do)

with I(0) = V(0) = O(0) = 0 at every inference (the paper's neuron model, NeuronModel.PAPER).
Xylo's neuron model (NeuronModel.XYLO, lisan_deploy/config.py) moves the bias and the lateral term:

    I(t) = a I(t-1) + W x(t) + W_N O(t-1),   V(t) = r(t) + I(t) + b

where r(t) is the reset's term above: the bias enters every step's voltage, and the lateral input
joins the current. (Xylo keeps it in a second synapse decaying as the first, I2(t) = a I2(t-1) +
W_N O(t-1); with equal decays their sum is this one current.) The bias is carried as a current input
too, b at the first step and b (1 - a) after, which adds exactly b to every step's voltage (real
arithmetic; the float sums round differently), so the recurrence below has one current in both models.

The backward pass uses a `Surrogate` shape
for dO/dV: the rectangle [|V - Vth| < window] (eq. 9) or the fast sigmoid; gradients also flow through the
reset and lateral terms.

Speed: the feedforward input of all T timesteps is one matrix product, (T*B, M) x (M, N), and the
recurrence over T runs in a hand-written autograd function (forward and backward in closed form), so
autograd records a handful of nodes per layer rather than several per timestep. The recurrence itself
runs in native code (csrc/spiking_recurrence.cpp, one pass over the state per timestep) when it can be
built, and in the Python loops below otherwise; both compute the same equations in the same order.

Members: `lateral` may also be (K, N, N), K independent networks ("members") sharing one call. B must be
divisible by K; batch rows [k B/K, (k+1) B/K) belong to member k and see only lateral[k] (forward
O(t-1)[rows_k] @ lateral[k]^T, backward dL/dV(t+1)[rows_k] @ lateral[k]), and dL/dW_N is (K, N, N). Each
member's spikes, voltages and gradients are bit-identical to a separate call with its rows and lateral[k]:
the member products are one matrix product per member, not a batched product (bmm), which on this BLAS
sums in another order than mm (checked for float32 and float64), and every product takes copies of its
operands in their own allocations (`_own`). Without lateral weights the recurrence is elementwise and K
members are just a larger batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from lisan_deploy.config import NeuronModel, Surrogate
from lisan_deploy.fixedpoint.lif import LateralTopology
from lisan_deploy.fixedpoint.lif import lateral_mask as fixedpoint_lateral_mask
from lisan_deploy.fixedpoint.reset import Reset

from .native import native_recurrence
from .surrogate import burst_surrogate, spike_counts, surrogate


@dataclass(frozen=True)
class NeuronParams:
    current_decay: float
    voltage_decay: float
    threshold: float
    window: float
    reset: Reset  # what a spike does to the next voltage (lisan_deploy/fixedpoint/reset.py)
    surrogate: Surrogate = Surrogate.RECTANGLE  # the backward's dO/dV (lisan_deploy/config.py)
    # Spikes per timestep: 1, O = [V > Vth]; m > 1, O = min(floor(V / Vth), m), each one subtracting
    # Vth (soft reset only; ActorConfig.hidden_max_spikes).
    max_spikes: int = 1
    model: NeuronModel = NeuronModel.PAPER  # where the bias and the lateral term enter (module docstring)

    def __post_init__(self) -> None:
        object.__setattr__(self, "reset", Reset.parse(self.reset, "reset"))
        object.__setattr__(self, "surrogate", Surrogate.parse(self.surrogate, "surrogate"))
        object.__setattr__(self, "model", NeuronModel.parse(self.model, "neuron model"))


def lateral_mask(n: int, topology: LateralTopology | str, k: int = 8) -> torch.Tensor:
    """Which lateral synapses exist, as a float tensor: mask[i, j] = 1 if neuron j feeds neuron i.
    One definition, lisan_deploy.fixedpoint.lif.lateral_mask (the netlist's): `full` every other neuron,
    `band` the k nearest on a ring, k/2 on each side."""
    return torch.from_numpy(fixedpoint_lateral_mask(n, topology, k)).float()


def _native_can_run(x: torch.Tensor) -> bool:
    """The native kernel takes float32/float64 CPU tensors; anything else runs the Python loops."""
    return x.device.type == "cpu" and x.dtype in (torch.float32, torch.float64) and x.shape[0] >= 1


def lateral_members(lateral: torch.Tensor | None, batch: int, n: int) -> int:
    """The number of members K of `lateral` (0 for None or one (N, N) matrix, K for (K, N, N)), after
    checking its shape against a batch of `batch` rows of `n` neurons; ValueError if it does not fit."""
    if lateral is None:
        return 0
    if lateral.dim() == 2:
        if tuple(lateral.shape) != (n, n):
            raise ValueError(f"lateral must be ({n}, {n}) or (K, {n}, {n}) for N = {n} neurons, "
                             f"got {tuple(lateral.shape)}")
        return 0
    if lateral.dim() != 3 or tuple(lateral.shape[1:]) != (n, n) or lateral.shape[0] < 1:
        raise ValueError(f"lateral must be ({n}, {n}) or (K, {n}, {n}) for N = {n} neurons, "
                         f"got {tuple(lateral.shape)}")
    k = lateral.shape[0]
    if batch % k:
        raise ValueError(f"a batch of {batch} rows does not split into K = {k} members (lateral "
                         f"{tuple(lateral.shape)}): B must be divisible by K")
    return k


def _own(x: torch.Tensor) -> torch.Tensor:
    """x copied into its own allocation. torch's MKL can round a product of the same numbers differently
    with where an operand sits in memory (measured on an AMD EPYC, float32 and float64: a (1, 5) x (5, 5)
    product one ulp off with W_N[k] 200 bytes into its tensor, and with the spikes' row at some offsets).
    A fresh allocation is always 64-byte aligned, so products of copies give a member's rows the bits of
    its own call, whatever their offsets in the batch."""
    return x.clone(memory_format=torch.contiguous_format)


def _lateral_weights(lateral: torch.Tensor, members: int, transpose: bool) -> list[torch.Tensor]:
    """W_N (or W_N^T) of each member in its own allocation; one (N, N) matrix is one member."""
    mats = [lateral[k] for k in range(members)] if members else [lateral]
    return [_own(w).t() if transpose else _own(w) for w in mats]


def _add_lateral_product(out: torch.Tensor, x: torch.Tensor, weights: list[torch.Tensor]) -> None:
    """out[rows_k] += x[rows_k] @ weights[k] for each member k (its B/K rows; one member: all rows)."""
    m = x.shape[0] // len(weights)
    for k, w in enumerate(weights):
        out[k * m:(k + 1) * m].add_(_own(x[k * m:(k + 1) * m]) @ w)


def run_dynamics(feedforward: torch.Tensor, lateral: torch.Tensor | None, p: NeuronParams):
    """Run the recurrence on precomputed feedforward input W x(t) + b of shape (T, B, N).

    Returns spikes O and voltages V, both (T, B, N). No autograd: `SpikingRecurrence` wraps it.
    Native code when available (see the module docstring), else `run_dynamics_python`. `lateral` is
    None, (N, N) or (K, N, N) (members, see the module docstring).
    """
    lateral_members(lateral, feedforward.shape[1], feedforward.shape[2])
    native = native_recurrence() if _native_can_run(feedforward) else None
    if native is not None:
        spikes, volts = native.forward(feedforward, lateral, p.current_decay, p.voltage_decay, p.threshold,
                                       p.reset.zeroes_voltage, max_spikes=p.max_spikes,
                                       lateral_in_current=p.model.lateral_in_current)
        return spikes, volts
    return run_dynamics_python(feedforward, lateral, p)


def run_dynamics_python(feedforward: torch.Tensor, lateral: torch.Tensor | None, p: NeuronParams):
    """`run_dynamics` in PyTorch operations. Every step writes into preallocated buffers: at these
    sizes the cost is the number of tensor operations, not arithmetic."""
    T, B, N = feedforward.shape
    members = lateral_members(lateral, B, N)
    a, beta, vth = p.current_decay, p.voltage_decay, p.threshold
    spikes = feedforward.new_empty(T, B, N)
    volts = feedforward.new_empty(T, B, N)
    c = feedforward[0].clone()
    lat_t = None if lateral is None else _lateral_weights(lateral, members, transpose=True)
    for t in range(T):
        v = volts[t]
        if t == 0:
            v.copy_(c)  # V(0) = O(0) = 0
        else:
            c.mul_(a).add_(feedforward[t])
            if lat_t is not None and p.model.lateral_in_current:  # I(t) += W_N O(t-1)
                _add_lateral_product(c, spikes[t - 1], lat_t)
            if p.reset.zeroes_voltage:
                torch.mul(volts[t - 1], beta, out=v).mul_(1.0 - spikes[t - 1]).add_(c)
            else:
                torch.sub(volts[t - 1], spikes[t - 1], alpha=vth, out=v).mul_(beta).add_(c)
            if lat_t is not None and not p.model.lateral_in_current:  # V(t) += W_N O(t-1), summed after
                _add_lateral_product(v, spikes[t - 1], lat_t)             # the rest as in the native code
        if p.max_spikes == 1:
            torch.gt(v, vth, out=spikes[t])
        else:
            spikes[t] = spike_counts(v, vth, p.max_spikes)
    return spikes, volts


class SpikingRecurrence(torch.autograd.Function):
    """O = recurrence(F, W_N) with the closed-form backward of the equations in this module's docstring."""

    @staticmethod
    def forward(ctx, feedforward, lateral, p: NeuronParams):
        with torch.no_grad():
            spikes, volts = run_dynamics(feedforward, lateral, p)
        ctx.save_for_backward(spikes, volts, lateral if lateral is not None else torch.empty(0))
        ctx.p, ctx.has_lateral = p, lateral is not None
        return spikes

    @staticmethod
    def backward(ctx, grad_spikes):
        spikes, volts, lateral = ctx.saved_tensors
        grad_ff, grad_lat = recurrence_backward(grad_spikes, spikes, volts, lateral if ctx.has_lateral else None,
                                                ctx.p)
        return grad_ff, grad_lat, None


def recurrence_backward(grad_spikes, spikes, volts, lateral, p: NeuronParams):
    """(dL/d feedforward, dL/dW_N or None) of `run_dynamics`: native code when available, else
    `recurrence_backward_python`. With K members (lateral (K, N, N)) dL/dW_N is (K, N, N)."""
    lateral_members(lateral, volts.shape[1], volts.shape[2])
    native = native_recurrence() if _native_can_run(volts) else None
    if native is not None:
        return native.backward(grad_spikes, spikes, volts, lateral, p.current_decay, p.voltage_decay,
                               p.threshold, p.window, p.reset.zeroes_voltage, p.surrogate.code,
                               max_spikes=p.max_spikes, lateral_in_current=p.model.lateral_in_current)
    return recurrence_backward_python(grad_spikes, spikes, volts, lateral, p)


def recurrence_backward_python(grad_spikes, spikes, volts, lateral, p: NeuronParams):
    """The closed-form backward in PyTorch operations: (dL/d feedforward, dL/dW_N or None)."""
    has_lateral = lateral is not None
    a, beta, vth = p.current_decay, p.voltage_decay, p.threshold
    T = spikes.shape[0]
    B, N = volts.shape[1], volts.shape[2]
    members = lateral_members(lateral, B, N)
    lat_w = _lateral_weights(lateral, members, transpose=False) if has_lateral else None
    # dO(t)/dV(t), all timesteps at once
    surr = surrogate(volts, vth, p.window, p.surrogate) if p.max_spikes == 1 else \
        burst_surrogate(volts, vth, p.window, p.surrogate, p.max_spikes)
    # dV(t+1)/dV(t) and dV(t+1)/dO(t) (without the lateral part), all timesteps at once.
    if p.reset.zeroes_voltage:
        dv_dv = (1.0 - spikes) * beta
        dv_ds = volts * (-beta)
    else:
        dv_dv, dv_ds = None, None
    grad_ff = torch.empty_like(volts)
    grad_v = torch.empty_like(volts) if has_lateral and not p.model.lateral_in_current else None  # for dL/dW_N
    dv_next = None  # dL/dV(t+1)
    for t in range(T - 1, -1, -1):
        if dv_next is None:
            dv = grad_spikes[t] * surr[t]
            grad_ff[t].copy_(dv)
        else:
            # O(t) enters V(t+1) through the reset and the lateral term; V(t) through the decay.
            if dv_ds is not None:
                ds = torch.addcmul(grad_spikes[t], dv_next, dv_ds[t])
            else:
                ds = torch.add(grad_spikes[t], dv_next, alpha=-beta * vth)
            if lat_w is not None:  # member k: its rows of dL/dV(t+1) (dL/dI(t+1), Xylo's) through lateral[k]
                _add_lateral_product(ds, grad_ff[t + 1] if p.model.lateral_in_current else dv_next, lat_w)
            dv = ds.mul_(surr[t])
            if dv_dv is not None:
                dv.addcmul_(dv_next, dv_dv[t])
            else:
                dv.add_(dv_next, alpha=beta)
            torch.add(dv, grad_ff[t + 1], alpha=a, out=grad_ff[t])  # dL/dI(t) = dL/dV(t) + a dL/dI(t+1)
        if grad_v is not None:
            grad_v[t].copy_(dv)
        dv_next = dv
    if not has_lateral:
        return grad_ff, None
    # dL/dW_N = sum_t dL/dV(t+1)^T O(t) (dL/dI(t+1) in Xylo's model), one matrix product over all timesteps
    # per member (its rows of all timesteps: (T-1, K, B/K, N) -> (K, (T-1) B/K, N)); one (N, N) matrix is
    # one member.
    k = max(members, 1)

    def by_member(x):
        return x.reshape(T - 1, k, B // k, N).permute(1, 0, 2, 3).reshape(k, (T - 1) * (B // k), N)

    gv, sp = by_member((grad_ff if p.model.lateral_in_current else grad_v)[1:]), by_member(spikes[:-1])
    grad_lat = torch.stack([_own(gv[j]).t() @ _own(sp[j]) for j in range(k)])
    return grad_ff, (grad_lat if members else grad_lat[0])


def add_voltage_bias(wx: torch.Tensor, bias: torch.Tensor, a: float) -> torch.Tensor:
    """W x(t) (T, B, N) plus the current input that adds the bias b to every step's voltage in Xylo's
    neuron model: b at the first step, b (1 - a) after (module docstring). `bias` (N,), or (B, N)."""
    steps = torch.full((wx.shape[0], 1, 1), 1.0 - a, dtype=wx.dtype, device=wx.device)
    steps[0] = 1.0
    return wx + steps * bias


class SpikingLayer(nn.Module):
    """N spiking neurons fed by M inputs (see the module docstring for the equations)."""

    def __init__(self, in_features: int, out_features: int, params: NeuronParams,
                 lateral: LateralTopology | str = LateralTopology.NONE, lateral_k: int = 8,
                 lateral_init_std: float = 0.05):
        super().__init__()
        self.ff = nn.Linear(in_features, out_features)
        self.params = params
        self.topology = LateralTopology.parse(lateral, "lateral topology")
        if self.topology.connects:
            mask = lateral_mask(out_features, self.topology, lateral_k)
            self.register_buffer("lateral_mask", mask)
            self.lateral_weight = nn.Parameter(torch.randn(out_features, out_features) * lateral_init_std * mask)
        else:
            self.register_buffer("lateral_mask", None)
            self.lateral_weight = None

    def effective_lateral(self) -> torch.Tensor | None:
        return None if self.lateral_weight is None else self.lateral_weight * self.lateral_mask

    def feedforward(self, x: torch.Tensor) -> torch.Tensor:
        """W x(t) + b for all timesteps at once; a time-constant input (graded coding) is computed once.
        In Xylo's neuron model the bias term is b at the first step and b (1 - a) after (module docstring)."""
        T, B, M = x.shape
        if self.params.model.bias_in_voltage:
            wx = nn.functional.linear(x.reshape(T * B, M), self.ff.weight).view(T, B, -1)
            return add_voltage_bias(wx, self.ff.bias, self.params.current_decay)
        if T > 1 and x.stride(0) == 0:
            return self.ff(x[0]).unsqueeze(0).expand(T, B, -1)
        return self.ff(x.reshape(T * B, M)).view(T, B, -1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Input (T, B, M) spikes or currents; output (T, B, N) spikes."""
        return SpikingRecurrence.apply(self.feedforward(x), self.effective_lateral(), self.params)

    def trace(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Spikes and voltages (T, B, N) without gradients, for verification against fixed point."""
        with torch.no_grad():
            return run_dynamics(self.feedforward(x), self.effective_lateral(), self.params)
