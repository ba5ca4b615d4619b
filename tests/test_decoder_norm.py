"""Population decoder and running observation normalisation against hand values and numpy."""

import math

import numpy as np
import pytest
import torch

from lisan_deploy.training.decoder import PopulationDecoder
from lisan_deploy.training.normalizer import EPS, RunningNorm


def test_decoder_by_hand():
    dec = PopulationDecoder(act_dim=2, pop=3, act_limit=2.0)
    with torch.no_grad():
        dec.weight.copy_(torch.tensor([[1.0, -0.5, 2.0], [0.25, 0.25, -1.0]]))
        dec.bias.copy_(torch.tensor([0.1, -0.2]))
    # T = 4, batch 1, output population laid out as [action 0: k0 k1 k2, action 1: k0 k1 k2]
    spikes = torch.tensor([
        [1, 0, 1, 0, 1, 1],
        [1, 1, 0, 0, 1, 0],
        [0, 0, 1, 1, 1, 0],
        [1, 0, 0, 0, 1, 0],
    ], dtype=torch.float32).unsqueeze(1)
    # rates: action 0: 3/4, 1/4, 2/4; action 1: 1/4, 4/4, 1/4
    rates = dec.rates(spikes)
    torch.testing.assert_close(rates, torch.tensor([[[0.75, 0.25, 0.5], [0.25, 1.0, 0.25]]]))
    # pre-activations: .75 - .125 + 1 + .1 = 1.725;  .0625 + .25 - .25 - .2 = -.1375
    expected = torch.tensor([[math.tanh(1.725) * 2.0, math.tanh(-0.1375) * 2.0]])
    torch.testing.assert_close(dec(spikes), expected, rtol=1e-6, atol=1e-6)


def test_decoder_limits_and_init():
    dec = PopulationDecoder(act_dim=3, pop=10, act_limit=0.4)
    assert dec.weight.abs().max() <= 1 / math.sqrt(10) and dec.bias.abs().max() <= 1 / math.sqrt(10)
    with torch.no_grad():
        dec.weight.fill_(100.0)
    out = dec(torch.ones(5, 2, 30))
    assert torch.all(out <= 0.4) and torch.allclose(out, torch.full((2, 3), 0.4))


def test_running_norm_matches_numpy():
    rng = np.random.default_rng(0)
    norm = RunningNorm(4)
    batches = [rng.normal(3.0, 2.0, size=(1, 4)),          # a single reset observation first
               rng.normal(-1.0, 0.5, size=(7, 4)),
               rng.normal(10.0, 5.0, size=(4,)),          # one observation, 1-D
               rng.normal(0.0, 1.0, size=(250, 4)),
               rng.normal(2.0, 3.0, size=(1, 4))]
    seen = []
    for b in batches:
        norm.update(b)
        seen.append(np.asarray(b).reshape(-1, 4))
        data = np.concatenate(seen)
        np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10, atol=1e-12)
        assert norm.count.item() == len(data)
    assert norm.mean.dtype == norm.var.dtype == torch.float64


def test_running_norm_torch_input_and_many_small_updates():
    norm = RunningNorm(2)
    data = np.random.default_rng(1).uniform(-5, 5, size=(500, 2))
    for row in data:
        norm.update(torch.as_tensor(row, dtype=torch.float32))
    data32 = data.astype(np.float32).astype(np.float64)
    np.testing.assert_allclose(norm.mean.numpy(), data32.mean(0), rtol=1e-10)
    np.testing.assert_allclose(norm.var.numpy(), data32.var(0), rtol=1e-9)


def test_running_norm_forward_and_clip():
    norm = RunningNorm(3, clip=3.0)
    norm.update(np.array([[0.0, 10.0, -4.0], [2.0, 10.0, 4.0]]))  # mean (1, 10, 0), var (1, 0, 16)
    x = torch.tensor([[1.5, 10.0, 8.0], [-5.0, 11.0, -20.0], [4.0, 9.0, 11.9]])
    out = norm(x)
    s0, s1, s2 = (math.sqrt(v + EPS) for v in (1.0, 0.0, 16.0))
    expected = torch.tensor([
        [0.5 / s0, 0.0, 8.0 / s2],          # 8 / 4 = 2: inside the clip
        [-3.0, 3.0, -3.0],                  # -6 / 1, 1 / sqrt(eps), -20 / 4 = -5: all clipped
        [3.0 / s0, -3.0, 11.9 / s2],        # exactly 3 stays 3; 11.9 / 4 = 2.975
    ])
    torch.testing.assert_close(out, expected, rtol=1e-6, atol=1e-6)
    assert out.dtype == torch.float32
    assert out.abs().max().item() <= 3.0


def test_running_norm_other_clip_and_disabled():
    norm = RunningNorm(1, clip=1.5)
    norm.update(np.array([[0.0], [2.0]]))  # mean 1, var 1
    assert norm(torch.tensor([[10.0], [-10.0], [1.5]])).flatten().tolist() == pytest.approx([1.5, -1.5, 0.5], rel=1e-6)
    off = RunningNorm(2, enabled=False)
    off.update(np.array([[100.0, -3.0], [50.0, 2.0]]))
    x = torch.tensor([[123.0, -456.0]])
    assert torch.equal(off(x), x)
