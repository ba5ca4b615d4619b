"""Spiking layers against hand-computed traces, and the fast actor against the plain reference.

Every expected number below was worked out by hand from the equations in training/neurons.py:

    I(t) = a I(t-1) + W x(t) + b
    hard: V(t) = beta V(t-1) (1 - O(t-1)) + I(t)      soft: V(t) = beta (V(t-1) - Vth O(t-1)) + I(t)
    lateral: V(t) += W_N O(t-1)                         O(t) = [V(t) > Vth]

All the chosen values are dyadic fractions, so float32 reproduces them exactly.
"""

import itertools

import pytest
import torch

from lisan_deploy.config import NeuronModel, Surrogate, preset_config
from lisan_deploy.training.actor import SpikingActor, build_actor
from lisan_deploy.training.native import native_recurrence
from lisan_deploy.training.neurons import (NeuronParams, SpikingLayer, SpikingRecurrence, lateral_mask,
                                           recurrence_backward_python,
                              run_dynamics_python)
from lisan_deploy.training.reference import reference_policy
from lisan_deploy.training.surrogate import SpikeFunction, surrogate

A, BETA, VTH, WIN = 0.5, 0.75, 0.5, 0.5  # current decay differs from voltage decay on purpose

# Input spikes x(t), t = 1..5, for a layer of 2 inputs -> 2 neurons.
X = torch.tensor([[1, 0], [0, 1], [1, 1], [0, 0], [1, 0]], dtype=torch.float32).unsqueeze(1)  # (T, B=1, M=2)
W = torch.tensor([[0.375, 0.25], [0.25, 0.5]])
B = torch.tensor([0.0625, -0.125])
# Feedforward W x(t) + b:  neuron 1: 7/16, 5/16, 11/16, 1/16, 7/16;  neuron 2: 1/8, 3/8, 5/8, -1/8, 1/8.
# Currents I(t) (a = 0.5):  neuron 1: 0.4375, 0.53125, 0.953125, 0.5390625, 0.70703125
#                           neuron 2: 0.125, 0.4375, 0.84375, 0.296875, 0.2734375
W_LAT = torch.tensor([[9.0, -0.25],   # 2 -> 1 inhibitory; the 9.0 on the diagonal must be masked away
                      [0.5, 9.0]])    # 1 -> 2 excitatory


def make_layer(reset: str, lateral: str = "none") -> SpikingLayer:
    layer = SpikingLayer(2, 2, NeuronParams(A, BETA, VTH, WIN, reset), lateral=lateral)
    with torch.no_grad():
        layer.ff.weight.copy_(W)
        layer.ff.bias.copy_(B)
        if lateral != "none":
            layer.lateral_weight.copy_(W_LAT)
    return layer


# (reset, lateral) -> (V(t) rows t = 1..5, O(t) rows)
HAND_TRACES = {
    ("hard", "none"): (
        # n1: V1 = I1 = .4375 (no spike); V2 = .75*.4375 + .53125 = .859375 (spike);
        #     V3 = 0 + .953125; V4 = 0 + .5390625; V5 = 0 + .70703125 (all spike, hard reset to 0)
        # n2: .125; .75*.125 + .4375 = .53125 (spike); 0 + .84375 (spike); 0 + .296875;
        #     .75*.296875 + .2734375 = .49609375 (just below Vth: no spike)
        [[0.4375, 0.125], [0.859375, 0.53125], [0.953125, 0.84375], [0.5390625, 0.296875],
         [0.70703125, 0.49609375]],
        [[0, 0], [1, 1], [1, 1], [1, 0], [1, 0]],
    ),
    ("soft", "none"): (
        # n1: .4375; .859375; .75*(.859375-.5) + .953125 = 1.22265625; .75*(.72265625) + .5390625 = 1.0810546875;
        #     .75*(.5810546875) + .70703125 = 1.142822265625
        # n2: .125; .53125; .75*(.03125) + .84375 = .8671875; .75*(.3671875) + .296875 = .572265625;
        #     .75*(.072265625) + .2734375 = .32763671875
        [[0.4375, 0.125], [0.859375, 0.53125], [1.22265625, 0.8671875], [1.0810546875, 0.572265625],
         [1.142822265625, 0.32763671875]],
        [[0, 0], [1, 1], [1, 1], [1, 1], [1, 0]],
    ),
    ("hard", "full"): (
        # t3: V1 = 0 + .953125 - .25 (n2 spiked at t2) = .703125; V2 = 0 + .84375 + .5 = 1.34375
        # t4: V1 = 0 + .5390625 - .25 = .2890625 (no spike); V2 = 0 + .296875 + .5 = .796875
        # t5: V1 = .75*.2890625 + .70703125 - .25 = .673828125; V2 = 0 + .2734375 + 0 = .2734375
        [[0.4375, 0.125], [0.859375, 0.53125], [0.703125, 1.34375], [0.2890625, 0.796875],
         [0.673828125, 0.2734375]],
        [[0, 0], [1, 1], [1, 1], [0, 1], [1, 0]],
    ),
    ("soft", "full"): (
        # t3: V1 = .75*(.359375) + .953125 - .25 = .97265625; V2 = .75*(.03125) + .84375 + .5 = 1.3671875
        # t4: V1 = .75*(.47265625) + .5390625 - .25 = .6435546875; V2 = .75*(.8671875) + .296875 + .5 = 1.447265625
        # t5: V1 = .75*(.1435546875) + .70703125 - .25 = .564697265625;
        #     V2 = .75*(.947265625) + .2734375 + .5 = 1.48388671875
        [[0.4375, 0.125], [0.859375, 0.53125], [0.97265625, 1.3671875], [0.6435546875, 1.447265625],
         [0.564697265625, 1.48388671875]],
        [[0, 0], [1, 1], [1, 1], [1, 1], [1, 1]],
    ),
}


@pytest.mark.parametrize("reset,lateral", list(HAND_TRACES))
def test_layer_trace_by_hand(reset, lateral):
    layer = make_layer(reset, lateral)
    volts_expected, spikes_expected = (torch.tensor(v).unsqueeze(1) for v in HAND_TRACES[(reset, lateral)])
    spikes, volts = layer.trace(X)
    assert spikes.shape == volts.shape == (5, 1, 2)
    torch.testing.assert_close(volts, volts_expected, rtol=0, atol=1e-7)
    torch.testing.assert_close(spikes, spikes_expected.float(), rtol=0, atol=0)
    # The autograd path (SpikingRecurrence) gives the same spikes as the no-grad trace.
    torch.testing.assert_close(layer(X), spikes_expected.float(), rtol=0, atol=0)


def test_hand_traces_batch_independent():
    """A batch of different inputs: each row evolves on its own (no mixing across the batch)."""
    layer = make_layer("soft", "full")
    x = torch.cat([X, torch.zeros_like(X), X], dim=1)  # (T, 3, 2)
    spikes, volts = layer.trace(x)
    v_exp = torch.tensor(HAND_TRACES[("soft", "full")][0])
    torch.testing.assert_close(volts[:, 0], v_exp)
    torch.testing.assert_close(volts[:, 2], v_exp)
    # Zero input: V(t) = I(t) with I(t) = b (1 + a + ... + a^(t-1)), never above threshold here.
    geometric = torch.tensor([1.0, 1.5, 1.75, 1.875, 1.9375]).unsqueeze(1)
    torch.testing.assert_close(spikes[:, 1], torch.zeros(5, 2))
    # n1: b = 1/16 and no spikes, so V(t) = beta V(t-1) + I(t): .0625, .140625, .21484375, .27832..., ...
    i1 = 0.0625 * geometric[:, 0]
    v1 = [0.0]
    for t in range(5):
        v1.append(BETA * v1[-1] + float(i1[t]))
    torch.testing.assert_close(volts[:, 1, 0], torch.tensor(v1[1:]))


def xylo_neuron_by_hand(reset: str) -> tuple[list, list]:
    """V(t) and O(t) of make_layer(reset, "full") in Xylo's neuron model, written as Xylo keeps it: two
    synaptic currents, I1(t) = a I1(t-1) + W x(t) and I2(t) = a I2(t-1) + W_N O(t-1), the bias added to
    the voltage, V(t) = r(t) + I1(t) + I2(t) + b; in exact fractions, neuron by neuron."""
    from fractions import Fraction as Q

    w = [[Q(x).limit_denominator(1 << 20) for x in row] for row in W.tolist()]
    lat = [[Q(0), Q(-1, 4)], [Q(1, 2), Q(0)]]  # W_LAT with its diagonal masked away
    b = [Q(x).limit_denominator(1 << 20) for x in B.tolist()]
    a, beta, vth = Q(A), Q(BETA), Q(VTH)
    i1, i2, v, o = [Q(0)] * 2, [Q(0)] * 2, [Q(0)] * 2, [0, 0]
    volts, spikes = [], []
    for x in X[:, 0].tolist():
        x = [Q(int(e)) for e in x]
        i1 = [a * i1[n] + sum(w[n][m] * x[m] for m in range(2)) for n in range(2)]
        i2 = [a * i2[n] + sum(lat[n][m] * o[m] for m in range(2)) for n in range(2)]
        r = [beta * v[n] * (1 - o[n]) if reset == "hard" else beta * (v[n] - vth * o[n]) for n in range(2)]
        v = [r[n] + i1[n] + i2[n] + b[n] for n in range(2)]
        o = [int(v[n] > vth) for n in range(2)]
        volts.append([float(e) for e in v])
        spikes.append(o)
    return volts, spikes


@pytest.mark.parametrize("reset", ["hard", "soft"])
def test_xylo_neuron_model_equals_two_synapses_by_hand(reset, implementation):
    """The layer of Xylo's neuron model (one current, the bias as a current input b, b (1 - a), ...)
    against the two-synapse equations computed exactly: voltages to float32 rounding, every spike equal,
    and different from the paper's model on the same weights."""
    layer = make_layer(reset, "full")
    layer.params = NeuronParams(A, BETA, VTH, WIN, reset, model=NeuronModel.XYLO)
    volts_hand, spikes_hand = xylo_neuron_by_hand(reset)
    spikes, volts = layer.trace(X)
    torch.testing.assert_close(volts[:, 0], torch.tensor(volts_hand), rtol=0, atol=1e-6)
    assert spikes[:, 0].tolist() == [[float(o) for o in row] for row in spikes_hand]
    paper_volts = torch.tensor(HAND_TRACES[(reset, "full")][0])
    assert (volts[:, 0] - paper_volts).abs().max() > 0.1  # the models differ on these weights


# -- lateral topologies --------------------------------------------------------------------------------

def test_lateral_mask_full():
    expected = torch.tensor([[0, 1, 1],
                             [1, 0, 1],
                             [1, 1, 0]], dtype=torch.float32)
    torch.testing.assert_close(lateral_mask(3, "full"), expected)
    m = lateral_mask(7, "full")
    assert m.sum().item() == 7 * 6 and torch.diagonal(m).abs().sum().item() == 0


def test_lateral_mask_band_by_hand():
    # n = 6, k = 2: a ring, each neuron sees its two direct neighbours.
    expected = torch.tensor([
        [0, 1, 0, 0, 0, 1],
        [1, 0, 1, 0, 0, 0],
        [0, 1, 0, 1, 0, 0],
        [0, 0, 1, 0, 1, 0],
        [0, 0, 0, 1, 0, 1],
        [1, 0, 0, 0, 1, 0],
    ], dtype=torch.float32)
    torch.testing.assert_close(lateral_mask(6, "band", k=2), expected)
    # n = 7, k = 4: neuron 0 sees 1, 2 (right) and 6, 5 (left, wrapping around); neuron 3 sees 1, 2, 4, 5.
    m = lateral_mask(7, "band", k=4)
    assert torch.nonzero(m[0]).flatten().tolist() == [1, 2, 5, 6]
    assert torch.nonzero(m[3]).flatten().tolist() == [1, 2, 4, 5]


@pytest.mark.parametrize("n,k", [(9, 8), (10, 8), (11, 4), (64, 8), (33, 16)])
def test_lateral_mask_band_exactly_k(n, k):
    m = lateral_mask(n, "band", k=k)
    assert m.sum(1).tolist() == [float(k)] * n  # exactly k per neuron
    assert torch.equal(m, m.t())  # symmetric ring neighbourhoods
    assert torch.diagonal(m).sum().item() == 0
    # k/2 on each side: j = i+1..i+k/2 and i-1..i-k/2 (mod n), independent second implementation.
    for i in range(n):
        want = sorted({(i + d) % n for d in range(1, k // 2 + 1)} | {(i - d) % n for d in range(1, k // 2 + 1)})
        assert torch.nonzero(m[i]).flatten().tolist() == want


def test_layer_lateral_weight_masked():
    layer = SpikingLayer(4, 12, NeuronParams(A, BETA, VTH, WIN, "soft"), lateral="band", lateral_k=4)
    mask = lateral_mask(12, "band", 4)
    assert torch.all(layer.lateral_weight[mask == 0] == 0)  # initialised inside the topology only
    with torch.no_grad():
        layer.lateral_weight.fill_(1.0)  # even if weights outside appear, the effective matrix is masked
    torch.testing.assert_close(layer.effective_lateral(), mask)


# -- the surrogate gradient ----------------------------------------------------------------------------

@pytest.mark.parametrize("threshold,window", [(0.5, 0.5), (1.0, 0.25)])
def test_spike_function_surrogate(threshold, window):
    offsets = torch.tensor([-window - 0.01, -window + 0.01, -0.001, 0.0, 0.001, window - 0.01, window + 0.01],
                           dtype=torch.float64)
    v = (threshold + offsets).requires_grad_()
    out = SpikeFunction.apply(v, threshold, window)
    torch.testing.assert_close(out, torch.tensor([0, 0, 0, 0, 1, 1, 1], dtype=torch.float64))
    upstream = torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0], dtype=torch.float64)
    out.backward(upstream)
    # Inside the open window |v - Vth| < window the gradient passes unchanged; outside it is zero.
    torch.testing.assert_close(v.grad, torch.tensor([0, 2.0, 3.0, 4.0, 5.0, 6.0, 0], dtype=torch.float64))


def test_spike_function_fast_sigmoid_by_hand():
    """dO/dV = 1 / (1 + |V - Vth| / w)^2 with Vth = 0.5, w = 0.5: at |x| = 0, 0.5, 1.5, 4.5 the factors
    1 + |x|/w are 1, 2, 4, 10, so the gradients are 1, 1/4, 1/16, 1/100 of the upstream one."""
    v = torch.tensor([0.5, 1.0, 0.0, -1.0, 5.0, 0.5 + 1e-9], dtype=torch.float64, requires_grad=True)
    out = SpikeFunction.apply(v, 0.5, 0.5, Surrogate.FAST_SIGMOID)
    assert out.tolist() == [0, 1, 0, 0, 1, 1]  # the forward is the step, whatever the surrogate
    out.backward(torch.tensor([1.0, 1.0, 1.0, 2.0, 1.0, 1.0], dtype=torch.float64))
    torch.testing.assert_close(v.grad, torch.tensor([1.0, 0.25, 0.25, 2 / 16, 0.01, 1.0], dtype=torch.float64),
                               rtol=1e-8, atol=0)


@pytest.mark.parametrize("window", [0.5, 0.2])
def test_fast_sigmoid_has_the_rectangles_peak_and_area(window):
    """The same peak (1) and area (2 w) as the rectangle of half-width w (the trapezoid rule over
    |x| < 2000 w misses the tails' 2 w / 2001)."""
    x = torch.arange(-2_000_000, 2_000_001, dtype=torch.float64) * (window / 1000)  # x = 0 on the grid
    d = surrogate(x + 0.5, 0.5, window, Surrogate.FAST_SIGMOID)
    assert d.max().item() == 1.0
    area = torch.trapezoid(d, x).item()
    assert abs(area - 2 * window * (1 - 1 / 2001)) < 1e-6


def test_spike_function_window_edges_exact():
    v = torch.tensor([0.0, 1.0, 0.5], requires_grad=True)  # |v - 0.5| = 0.5 exactly: outside (strict <)
    SpikeFunction.apply(v, 0.5, 0.5).sum().backward()
    assert v.grad.tolist() == [0.0, 0.0, 1.0]


def _recurrence_grad(ff_values, reset, weights=(1.0, 2.0, 3.0)):
    ff = torch.tensor(ff_values, dtype=torch.float64).view(3, 1, 1).requires_grad_()
    spikes = SpikingRecurrence.apply(ff, None, NeuronParams(A, BETA, VTH, WIN, reset))
    loss = (spikes.view(3) * torch.tensor(weights, dtype=torch.float64)).sum()
    loss.backward()
    return spikes.view(3).tolist(), ff.grad.view(3).tolist()


def test_recurrence_backward_by_hand_hard_spiking():
    # F = 1.25, .25, .125; L = O1 + 2 O2 + 3 O3.
    # Forward: I = 1.25, .875, .5625; V = 1.25, .875, .5625 (all spike, so the hard reset zeroes beta V);
    # surrogates s = [|V - .5| < .5] = 0, 1, 1.
    # dL/dV3 = 3;  dL/dO2 = 2 + dL/dV3 (-beta V2) = 2 - 3 * .65625 = .03125;  dL/dV2 = .03125 (O2 = 1 cuts V1->V2)
    # dL/dO1 = 1 + .03125 (-.75 * 1.25) = .970703125;  dL/dV1 = dL/dO1 * s1 = 0
    # dL/dI3 = 3;  dL/dI2 = .03125 + .5 * 3 = 1.53125;  dL/dI1 = 0 + .5 * 1.53125 = .765625
    spikes, grad = _recurrence_grad([1.25, 0.25, 0.125], "hard")
    assert spikes == [1.0, 1.0, 1.0]
    assert grad == pytest.approx([0.765625, 1.53125, 3.0], abs=1e-12)


def test_recurrence_backward_by_hand_hard_silent():
    # F = .25, .125, .5: V = .25, .4375, .953125; O = 0, 0, 1; s = 1, 1, 1.
    # dL/dV3 = 3
    # dL/dO2 = 2 + 3 (-.75 * .4375) = 1.015625;  dL/dV2 = 1.015625 + 3 * .75 (1 - O2) = 3.265625
    # dL/dO1 = 1 + 3.265625 (-.75 * .25) = .3876953125;  dL/dV1 = .3876953125 + 3.265625 * .75 = 2.8369140625
    # dL/dI3 = 3;  dL/dI2 = 3.265625 + 1.5 = 4.765625;  dL/dI1 = 2.8369140625 + .5 * 4.765625 = 5.2197265625
    spikes, grad = _recurrence_grad([0.25, 0.125, 0.5], "hard")
    assert spikes == [0.0, 0.0, 1.0]
    assert grad == pytest.approx([5.2197265625, 4.765625, 3.0], abs=1e-12)


def test_recurrence_backward_by_hand_soft():
    # Same input, soft reset: dV(t+1)/dV(t) = beta = .75, dV(t+1)/dO(t) = -beta Vth = -.375.
    # dL/dV3 = 3;  dL/dO2 = 2 - 3 * .375 = .875;  dL/dV2 = .875 + 3 * .75 = 3.125
    # dL/dO1 = 1 - 3.125 * .375 = -.171875;  dL/dV1 = -.171875 + 3.125 * .75 = 2.171875
    # dL/dI3 = 3;  dL/dI2 = 3.125 + 1.5 = 4.625;  dL/dI1 = 2.171875 + .5 * 4.625 = 4.484375
    spikes, grad = _recurrence_grad([0.25, 0.125, 0.5], "soft")
    assert spikes == [0.0, 0.0, 1.0]
    assert grad == pytest.approx([4.484375, 4.625, 3.0], abs=1e-12)


def test_recurrence_lateral_gradient_by_hand():
    """Two neurons, T = 2, hard reset, lateral W_N = [[0, -.5], [-.125, 0]]; L = O_1(2).

    F = [[.75, .25], [0, .25]] (rows t = 1, 2; columns neurons 0, 1).
    t1: V = (.75, .25), O = (1, 0).
    t2: I = (.375, .375); V0 = 0 (reset) + .375 + (-.5) O1(1) = .375;
        V1 = .75 * .25 + .375 + (-.125) O0(1) = .4375: no spikes, surrogate of V1(2) is 1.
    dL/dV1(2) = 1, dL/dV0(2) = 0.
    dL/dW_N[i, j] = dL/dV_i(2) O_j(1): only [1, 0] = 1.
    dL/dO1(1) = dL/dV1(2) (-beta V1(1)) = -.1875; dL/dV1(1) = -.1875 * 1 + beta (1 - O1(1)) * 1 = .5625;
        dL/dF1(1) = dL/dI1(1) = .5625 + a * 1 = 1.0625, dL/dF1(2) = 1.
    dL/dO0(1) = dL/dV1(2) W_N[1, 0] = -.125; surrogate of V0(1) = .75 is 1 -> dL/dF0(1) = -.125; dL/dF0(2) = 0.
    """
    ff = torch.tensor([[[0.75, 0.25]], [[0.0, 0.25]]], dtype=torch.float64, requires_grad=True)
    lat = torch.tensor([[0.0, -0.5], [-0.125, 0.0]], dtype=torch.float64, requires_grad=True)
    spikes = SpikingRecurrence.apply(ff, lat, NeuronParams(A, BETA, VTH, WIN, "hard"))
    assert spikes.view(2, 2).tolist() == [[1.0, 0.0], [0.0, 0.0]]
    spikes[1, 0, 1].backward()
    assert lat.grad.tolist() == [[0.0, 0.0], [1.0, 0.0]]
    assert ff.grad.view(4).tolist() == pytest.approx([-0.125, 1.0625, 0.0, 1.0], abs=1e-12)


# -- fast path == plain reference ----------------------------------------------------------------------

SPIKING_PRESETS = ["popsan", "popsan-sr", "popsan-li", "lisan", "popsan-ref"]


def _actor(preset: str, coding: str, **overrides) -> SpikingActor:
    torch.manual_seed(1234)
    cfg = preset_config(preset, coding=coding, hidden=(24, 18), obs_dim=3, act_dim=2, act_limit=2.0,
                        lateral_init_std=0.3, **overrides)
    actor = build_actor(cfg).double()
    with torch.no_grad():  # stronger inputs than the default init, so that every layer is neither silent nor saturated
        for layer in actor.layers:
            layer.ff.weight.mul_(2.0)
    return actor


def _fast_spikes(actor, obs):
    x = actor.encoder(obs)
    out = []
    for layer in actor.layers:
        x = layer(x)
        out.append(x)
    return out


CASES = [(p, c, {}) for p, c in itertools.product(SPIKING_PRESETS, ["pop", "pop-det"])]
CASES += [("lisan", c, {"lateral": "band", "lateral_k": 4}) for c in ["pop", "pop-det"]]
CASES += [("popsan-li", "pop-det", {"lateral": "band", "lateral_k": 6})]
CASES += [(p, "pop-det", {"surrogate": "fast-sigmoid"}) for p in ("popsan", "lisan")]
CASES += [(p, c, {"neuron_model": "xylo"})
          for p, c in (("lisan", "pop-det"), ("lisan", "pop"), ("popsan-li", "pop-det"), ("popsan-sr", "pop-det"))]


@pytest.fixture(params=["native", "python"])
def implementation(request, monkeypatch):
    """Run a test with the native kernel and again with the Python loops (the fallback)."""
    if request.param == "python":
        monkeypatch.setattr("lisan_deploy.training.neurons.native_recurrence", lambda: None)
    elif native_recurrence() is None:
        pytest.skip("native kernel unavailable (no C++ compiler)")
    return request.param


@pytest.mark.parametrize("preset,coding,extra", CASES,
                         ids=[f"{p}-{c}{''.join('-' + str(v) for v in e.values())}" for p, c, e in CASES])
def test_fast_equals_reference(preset, coding, extra, implementation):
    actor = _actor(preset, coding, **extra)
    gen = torch.Generator().manual_seed(7)
    obs = torch.randn(16, 3, generator=gen, dtype=torch.float64) * 1.5
    upstream = torch.randn(16, 2, generator=gen, dtype=torch.float64)

    # Spikes of every layer, the actions, and the gradients of every parameter and of the input.
    obs_fast = obs.clone().requires_grad_()
    spikes_fast = _fast_spikes(actor, obs_fast)
    act_fast = actor.policy(obs_fast)
    (act_fast * upstream).sum().backward()
    grads_fast = {n: p.grad.clone() for n, p in actor.named_parameters()}
    actor.zero_grad(set_to_none=True)

    obs_ref = obs.clone().requires_grad_()
    act_ref, spikes_ref = reference_policy(actor, obs_ref, record=True)
    (act_ref * upstream).sum().backward()
    grads_ref = {n: p.grad.clone() for n, p in actor.named_parameters()}

    for i, (sf, sr) in enumerate(zip(spikes_fast, spikes_ref)):
        rate = sf.mean().item()
        assert 0.02 < rate < 0.98, f"layer {i} spike rate {rate:.3f}: the comparison would be vacuous"
        assert torch.equal(sf, sr), f"layer {i} spikes differ"
    torch.testing.assert_close(act_fast, act_ref, rtol=1e-10, atol=1e-12)
    assert grads_fast.keys() == grads_ref.keys()
    for name in grads_fast:
        assert grads_fast[name].abs().sum() > 0, f"{name}: zero gradient, the comparison would be vacuous"
        torch.testing.assert_close(grads_fast[name], grads_ref[name], rtol=1e-10, atol=1e-12, msg=name)
    torch.testing.assert_close(obs_fast.grad, obs_ref.grad, rtol=1e-10, atol=1e-12)
    if actor.config.lateral != "none":
        assert "layers.0.lateral_weight" in grads_fast


def test_fast_reference_float32_actions_agree():
    """The default dtype too (what training uses); spikes may differ at float32 rounding only rarely."""
    torch.manual_seed(0)
    cfg = preset_config("lisan", hidden=(32, 32), obs_dim=5, act_dim=2)
    actor = build_actor(cfg)
    obs = torch.randn(64, 5)
    torch.testing.assert_close(actor.policy(obs), reference_policy(actor, obs), rtol=1e-5, atol=1e-5)


# --- the native kernel (csrc/spiking_recurrence.cpp) against the Python loops -----------------------------


@pytest.mark.parametrize("model", list(NeuronModel))
@pytest.mark.parametrize("shape", list(Surrogate))
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("reset,lateral,bursts", [("hard", False, 1), ("soft", False, 1), ("hard", True, 1),
                                                  ("soft", True, 1), ("soft", False, 31), ("soft", True, 31)])
def test_native_recurrence_equals_python(reset, lateral, bursts, dtype, shape, model):
    """Both implementations run the same equations in the same order: the same spikes, voltages and
    gradients, compared element by element (float64: to 1e-12 where BLAS may sum in another order);
    with bursts (up to 31 spikes a step) too, and in both neuron models (the lateral term in the voltage
    or in the current)."""
    if model is NeuronModel.XYLO and not lateral:
        pytest.skip("without lateral weights the recurrence is the same in both models (the bias is in F)")
    native = native_recurrence()
    if native is None:
        pytest.skip("native kernel unavailable (no C++ compiler)")
    g = torch.Generator().manual_seed(7)
    T, Bn, N = 5, 37, 50  # B*N not a multiple of the vector width or of the parallel grain
    ff = (torch.randn(T, Bn, N, generator=g) * 0.6 + 0.3).to(dtype)
    lat = (torch.randn(N, N, generator=g) * 0.3).to(dtype) * lateral_mask(N, "full").to(dtype) if lateral else None
    if bursts > 1:
        ff = ff * 3
    p = NeuronParams(A, BETA, VTH, WIN, reset, shape, bursts, model)
    s_py, v_py = run_dynamics_python(ff, lat, p)
    s_nat, v_nat = native.forward(ff, lat, A, BETA, VTH, reset == "hard", bursts, model.lateral_in_current)
    assert 0.05 < (s_py > 0).float().mean() < 0.95  # the comparison sees both spikes and silence
    assert (s_py.max() > 1) == (bursts > 1)
    if lateral:  # the lateral product is BLAS in both, summed in the same place
        torch.testing.assert_close(v_nat, v_py, rtol=0, atol=1e-12 if dtype == torch.float64 else 1e-5)
        assert (s_nat != s_py).float().mean() < 1e-3
        s_nat, v_nat = s_py, v_py  # compare the backward on the same forward state
    else:
        assert torch.equal(s_nat, s_py) and torch.equal(v_nat, v_py)
    gs = torch.randn(T, Bn, N, generator=g).to(dtype)
    gf_py, gl_py = recurrence_backward_python(gs, s_py, v_py, lat, p)
    gf_nat, gl_nat = native.backward(gs, s_nat, v_nat, lat, A, BETA, VTH, WIN, reset == "hard", shape.code, bursts,
                                     model.lateral_in_current)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    # Bursts' gradients reach tens: an ulp of float32 (the backward rounds as the Python one to a fused
    # multiply-add, see the kernel's header) is then above 1e-5.
    torch.testing.assert_close(gf_nat, gf_py, rtol=0 if bursts == 1 else 1e-6, atol=tol)
    assert (gf_py != 0).float().mean() > 0.3
    if lateral:
        scale = 1.0 if bursts == 1 else float(gl_py.abs().max())  # sums of burst counts: rounding of its size
        torch.testing.assert_close(gl_nat, gl_py, rtol=1e-10 if dtype == torch.float64 else 1e-5, atol=tol * scale)
    else:
        assert gl_py is None and gl_nat is None


def test_native_recurrence_refuses_bad_shapes():
    native = native_recurrence()
    if native is None:
        pytest.skip("native kernel unavailable (no C++ compiler)")
    with pytest.raises(RuntimeError, match="T >= 1"):
        native.forward(torch.zeros(0, 4, 8), None, A, BETA, VTH, True)
    v = torch.zeros(2, 4, 8)
    with pytest.raises(RuntimeError, match="one shape"):
        native.backward(torch.zeros(2, 4, 7), v, v, None, A, BETA, VTH, WIN, True, 0)


def test_half_precision_runs_the_python_loops():
    """The native kernel takes float32/float64; other dtypes go to the Python implementation."""
    ff = (torch.randn(5, 3, 8, generator=torch.Generator().manual_seed(1)) + 0.3).to(torch.bfloat16)
    spikes = SpikingRecurrence.apply(ff, None, NeuronParams(A, BETA, VTH, WIN, "soft"))
    want, _ = run_dynamics_python(ff, None, NeuronParams(A, BETA, VTH, WIN, "soft"))
    assert spikes.dtype == torch.bfloat16 and torch.equal(spikes, want)
