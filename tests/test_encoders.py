"""Population encoder: the stimulation formula and the four codings, against hand-computed values.

From training/encoders.py: A_ik = exp(-(x_i - mu_ik)^2 / (2 sigma_ik^2)); pop-det integrates A with a
threshold theta (0.999) and subtractive reset; spikes pass gradients straight through.
"""

import math

import pytest
import torch

from lisan_deploy.training.encoders import PopulationEncoder

THETA = 0.999


def encoder_with_stimulation(a: torch.Tensor, coding: str, T: int = 5) -> PopulationEncoder:
    """An encoder whose stimulation is replaced by the given A (batch, neurons)."""
    enc = PopulationEncoder(1, a.shape[1], coding, T, threshold=THETA)
    enc.stimulation = lambda obs: a
    enc.obs_dim, enc.pop = 1, a.shape[1]
    return enc


def test_initial_receptive_fields():
    enc = PopulationEncoder(2, 5, "pop", 5, mean_range=(-3.0, 3.0), std_init=math.sqrt(0.15))
    assert enc.mean.shape == enc.std.shape == (1, 2, 5)
    assert enc.mean[0, 0].tolist() == pytest.approx([-3.0, -1.5, 0.0, 1.5, 3.0])
    assert enc.mean[0, 1].tolist() == pytest.approx([-3.0, -1.5, 0.0, 1.5, 3.0])
    assert enc.std.flatten().tolist() == pytest.approx([math.sqrt(0.15)] * 10)
    single = PopulationEncoder(3, 1, "pop", 5)
    assert single.mean.flatten().tolist() == [0.0, 0.0, 0.0]


def test_stimulation_by_hand():
    enc = PopulationEncoder(2, 3, "pop", 5, mean_range=(-1.0, 1.0), std_init=0.5).double()
    with torch.no_grad():
        enc.std[0, 1, 2] = 2.0  # one receptive field with its own width
    obs = torch.tensor([[0.5, -1.0], [0.0, 2.0]], dtype=torch.float64)
    # sigma = .5 -> A = exp(-2 (x - mu)^2); means -1, 0, 1; layout index = i * pop + k.
    # row 0: x0 = .5: (1.5)^2 = 2.25 -> e^-4.5; .25 -> e^-.5; .25 -> e^-.5
    #        x1 = -1: 0 -> 1; 1 -> e^-2; sigma 2: (x - 1)^2 = 4 -> exp(-4 / 8) = e^-.5
    # row 1: x0 = 0: e^-2, 1, e^-2;  x1 = 2: 9 -> e^-18; 4 -> e^-8; sigma 2: 1 -> exp(-1/8)
    expected = torch.tensor([
        [math.exp(-4.5), math.exp(-0.5), math.exp(-0.5), 1.0, math.exp(-2.0), math.exp(-0.5)],
        [math.exp(-2.0), 1.0, math.exp(-2.0), math.exp(-18.0), math.exp(-8.0), math.exp(-0.125)],
    ], dtype=torch.float64)
    torch.testing.assert_close(enc.stimulation(obs), expected, rtol=1e-14, atol=0)


def test_stimulation_gradients_by_hand():
    # dA/dmu = A (x - mu) / sigma^2, dA/dsigma = A (x - mu)^2 / sigma^3
    enc = PopulationEncoder(1, 1, "pop", 5, std_init=0.5).double()
    obs = torch.tensor([[0.25]], dtype=torch.float64)
    a = enc.stimulation(obs)
    a.sum().backward()
    a0 = math.exp(-0.25 ** 2 / (2 * 0.25))
    assert enc.mean.grad.item() == pytest.approx(a0 * 0.25 / 0.25, rel=1e-12)
    assert enc.std.grad.item() == pytest.approx(a0 * 0.0625 / 0.125, rel=1e-12)


def test_graded_pop_equals_stimulation_every_step():
    enc = PopulationEncoder(2, 4, "pop", 5)
    obs = torch.randn(3, 2)
    out = enc(obs)
    assert out.shape == (5, 3, 8)  # time-major
    a = enc.stimulation(obs)
    for t in range(5):
        torch.testing.assert_close(out[t], a, rtol=0, atol=0)


# A -> spike train of pop-det over T = 5 (threshold .999, subtractive reset, u(0) = 0):
POP_DET_TRAINS = {
    1.0: [1, 1, 1, 1, 1],    # u = 1 > .999 -> .001; 1.001 -> .002; ... a spike every step
    0.5: [0, 1, 0, 1, 0],    # .5; 1.0 -> .001; .501; 1.001 -> .002; .502
    0.3: [0, 0, 0, 1, 0],    # .3, .6, .9, 1.2 -> .201, .501
    0.7: [0, 1, 1, 0, 1],    # .7; 1.4 -> .401; 1.101 -> .102; .802; 1.502 -> .503
    0.2: [0, 0, 0, 0, 1],    # .2, .4, .6, .8, 1.0 > .999
    0.1: [0, 0, 0, 0, 0],    # reaches .5 only
    0.9: [0, 1, 1, 1, 1],    # .9; 1.8 -> .801; 1.701 -> .702; 1.602 -> .603; 1.503
}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pop_det_trains_by_hand(dtype):
    values = list(POP_DET_TRAINS)
    a = torch.tensor([values], dtype=dtype)
    out = encoder_with_stimulation(a, "pop-det")(torch.zeros(1, 1))
    assert out.shape == (5, 1, len(values))
    for j, v in enumerate(values):
        assert out[:, 0, j].tolist() == POP_DET_TRAINS[v], f"A = {v}"
        # the count is floor(T A / theta), as the encoders docstring says
        assert sum(POP_DET_TRAINS[v]) == math.floor(5 * v / THETA)


def test_pop_det_straight_through_gradient_by_hand():
    """L = sum_t c_t E(t) for one neuron.

    With u'(t) = u(t-1) + A (before reset), E(t) = [u'(t) > theta] with dE/du' = 1 and
    u(t) = u'(t) - theta E(t), the total derivative g(t) = du'(t)/dA obeys
    g(1) = 1, g(t) = 1 + (1 - theta) g(t-1) (the reset passes 1 - theta of it on), so
    g = 1, 1.001, 1.001001, 1.001001001, 1.001001001001 and with c = 1..5
    dL/dA = 1 + 2.002 + 3.003003 + 4.004004004 + 5.005005005005 = 15.014012009005.
    """
    for a_value in (0.3, 0.5, 1.0):  # independent of where the spikes fall
        a = torch.tensor([[a_value]], dtype=torch.float64, requires_grad=True)
        out = encoder_with_stimulation(a, "pop-det")(torch.zeros(1, 1))
        c = torch.arange(1.0, 6.0, dtype=torch.float64)
        (out[:, 0, 0] * c).sum().backward()
        assert a.grad.item() == pytest.approx(15.014012009005, abs=1e-12)


def test_pop_det_gradient_reaches_receptive_field():
    # Chain rule through A: dL/dmu = dL/dA * A (x - mu) / sigma^2 with mu = 0, sigma = 1, x = .5.
    enc = PopulationEncoder(1, 1, "pop-det", 5, threshold=THETA, std_init=1.0).double()
    out = enc(torch.tensor([[0.5]], dtype=torch.float64))
    (out[:, 0, 0] * torch.arange(1.0, 6.0, dtype=torch.float64)).sum().backward()
    a = math.exp(-0.125)
    assert out[:, 0, 0].tolist() == [0, 1, 1, 1, 1]  # A = .8825: .88; 1.76 -> .77; 1.65 -> .65; 1.53; 1.41
    assert enc.mean.grad.item() == pytest.approx(15.014012009005 * a * 0.5, rel=1e-12)
    assert enc.std.grad.item() == pytest.approx(15.014012009005 * a * 0.25, rel=1e-12)


def test_pop_poisson_statistics():
    torch.manual_seed(0)
    levels = torch.tensor([0.05, 0.3, 0.5, 0.9])
    n = 20_000
    a = levels.repeat(n, 1)  # (n, 4)
    out = encoder_with_stimulation(a, "pop-poisson", T=5)(torch.zeros(n, 1))
    assert out.shape == (5, n, 4)
    assert set(out.unique().tolist()) <= {0.0, 1.0}
    rate = out.mean(dim=(0, 1))
    se = torch.sqrt(levels * (1 - levels) / (5 * n))
    assert torch.all((rate - levels).abs() < 5 * se), (rate, levels)
    # independent timesteps: P(E(1) = E(2) = 1) = A^2
    both = (out[0] * out[1]).mean(0)
    assert torch.all((both - levels ** 2).abs() < 0.01), (both, levels ** 2)
    # a different seed gives different draws; the same seed the same ones
    torch.manual_seed(0)
    again = encoder_with_stimulation(a, "pop-poisson", T=5)(torch.zeros(n, 1))
    assert torch.equal(out, again)


def test_pop_poisson_straight_through_gradient():
    a = torch.full((1, 3), 0.5, requires_grad=True)
    out = encoder_with_stimulation(a, "pop-poisson", T=4)(torch.zeros(1, 1))
    (out * torch.tensor([1.0, 2.0, 3.0])).sum().backward()
    # dE(t)/dA = 1 at every step: dL/dA_j = T * c_j
    assert a.grad.flatten().tolist() == [4.0, 8.0, 12.0]


def test_pop_uniform_expected_count():
    torch.manual_seed(1)
    levels = torch.tensor([0.3, 0.5, 0.75, 0.95])
    n, T = 50_000, 5
    out = encoder_with_stimulation(levels.repeat(n, 1), "pop-uniform", T=T)(torch.zeros(n, 1))
    counts = out.sum(0)  # (n, 4)
    expected = T * levels / THETA  # 1.5015, 2.5025, 3.7538, 4.7548
    mean = counts.mean(0)
    assert torch.all((mean - expected).abs() < 0.015), (mean, expected)
    # each count is floor or ceil of T A / theta (a random phase moves at most one spike)
    lo = torch.floor(expected)
    assert torch.all((counts == lo) | (counts == lo + 1))
    # and unlike pop-det (count floor(T A / theta), biased low) it is not deterministic
    assert torch.all(counts.std(0) > 0.1)


def test_pop_uniform_is_pop_det_with_a_random_phase():
    """With u(0) drawn by the encoder, the train equals pop-det's recurrence started from that u(0)."""
    torch.manual_seed(3)
    a = torch.rand(200, 6) * 0.99
    enc = encoder_with_stimulation(a, "pop-uniform", T=5)
    state = torch.get_rng_state()
    out = enc(torch.zeros(200, 1))
    torch.set_rng_state(state)
    u = torch.rand_like(a) * THETA  # the same draw
    spikes = []
    for _ in range(5):
        u = u + a
        s = (u > THETA).float()
        u = u - THETA * s
        spikes.append(s)
    assert torch.equal(out, torch.stack(spikes))
