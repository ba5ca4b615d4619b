"""The bit-true torch forward computes exactly the numpy engine's integers.

For every export configuration that the integer ONNX tests cover (presets, codings, T, 8 and 4 bits,
and layers whose states saturate), on thousands of observations (random, extreme, the quantizer's
clip and round-half-even points, a Hopper rollout): the quantized parameters equal the numpy
quantizer's, and every observation integer, encoder output, spike, voltage, current, count,
pre-activation, `action_int` and action bit equals `Engine.run(obs, record=True)`'s. The same holds
with gradients enabled (the straight-through path changes no value). Then the gradients: finite,
reaching every parameter, and pointing where the float actor's do.
"""

import dataclasses

import numpy as np
import pytest
import torch

from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.netlist import build_netlist
from lisan_deploy.config import FixedPointConfig
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint import STATE_MAX
from lisan_deploy.runtime.engine import Engine
from _actors import CASES, make_actor, observations
from lisan_deploy.training.bit_true import BitTrueActor, bit_true_forward, fixed_point_config

pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered in multiply:RuntimeWarning")


def assert_equal(name, got, want):
    got = got.detach().numpy() if isinstance(got, torch.Tensor) else np.asarray(got)
    assert got.shape == want.shape, (name, got.shape, want.shape)
    if not np.array_equal(got.astype(np.float64), want.astype(np.float64)):
        bad = np.argwhere(got.astype(np.float64) != want.astype(np.float64))
        pytest.fail(f"{name} differs at {len(bad)} places, first {bad[0].tolist()}: "
                    f"bit-true {got[tuple(bad[0])]} engine {want[tuple(bad[0])]}")


def assert_same_integers(actor, fp: FixedPointConfig, obs: np.ndarray):
    net = build_netlist(spec_from_actor(actor), fp.bits, {"preset": actor.config.preset, "env_id": "Hopper-v5"},
                        weight_shifts=fp.weight_shifts)
    want = Engine(net).run(obs, record=True)
    tr = BitTrueActor(actor, fp).trace(torch.as_tensor(obs))
    ia = tr["integers"]
    # the parameters: the torch quantizer's integers are the numpy quantizer's
    assert_equal("gain", ia.gain, net.observation.gain)
    assert_equal("offset", ia.offset, net.observation.offset)
    assert ia.q_max == net.observation.q_max and ia.index_shift == net.encoder.index_shift
    assert_equal("centers", ia.centers, net.encoder.centers)
    assert_equal("inv_width", ia.inv_width, net.encoder.inv_width)
    for mine, theirs in zip(ia.layers, net.layers):
        assert mine.weight_shift == theirs.weight_shift and mine.input_shift == theirs.input_shift
        assert str(mine.weights.dtype).endswith(theirs.exact_dtype)
        for field in ("weights", "bias", "threshold"):
            assert_equal(f"{theirs.name}.{field}", getattr(mine, field), getattr(theirs, field))
        if theirs.lateral_weights is not None:
            assert_equal(f"{theirs.name}.lateral", mine.lateral, theirs.lateral_weights)
        if theirs.reset_decrement is not None:
            assert_equal(f"{theirs.name}.decrement", mine.reset_decrement, theirs.reset_decrement)
    assert_equal("decoder.weights", ia.dec_weights, net.decoder.weights)
    assert_equal("decoder.bias", ia.dec_bias, net.decoder.bias)
    assert_equal("decoder.index_mult", ia.index_mult, net.decoder.index_mult)
    assert ia.dec_shift == net.decoder.index_shift
    # the forward: every integer
    assert_equal("obs_int", tr["obs_int"], want.obs_int)
    assert_equal("encoder", tr["encoder"], want.encoder)
    for i, name in enumerate(layer.name for layer in net.layers):
        assert_equal(f"{name} spikes", tr["spikes"][i], want.spikes[i])
        assert_equal(f"{name} volts", tr["volts"][i], want.volts[i])
        assert_equal(f"{name} currents", tr["currents"][i], want.currents[i])
    assert_equal("counts", tr["counts"], want.counts)
    assert_equal("pre_activation", tr["pre_activation"], want.pre_activation)
    assert_equal("action_int", tr["action_int"], want.action_int)
    assert tr["action"].dtype == torch.float32
    assert_equal("action", tr["action"], want.action)
    # with gradients enabled the values are the same (straight-through replaces values exactly)
    with torch.enable_grad():
        action = bit_true_forward(actor, torch.as_tensor(obs[:300]), fp)
    assert action.requires_grad
    assert_equal("action (autograd)", action, want.action[:300])
    return want


@pytest.mark.parametrize("bits", [8, 4])
@pytest.mark.parametrize("preset,kw", CASES, ids=[f"{p}-{'-'.join(f'{k}={v}' for k, v in kw.items())}"
                                                  for p, kw in CASES])
def test_bit_true_forward_equals_engine(hopper_obs, preset, kw, bits):
    actor = make_actor(preset, **kw)
    fp = fixed_point_config(actor, bits)
    obs = observations(build_netlist(spec_from_actor(actor), bits, {}), hopper_obs, seed=bits)
    assert obs.shape[0] > 2500
    want = assert_same_integers(actor, fp, obs)
    assert 0 < want.spikes[0].mean() < 1 and want.spikes[-1].any() and len(np.unique(want.action_int)) > 20


@pytest.mark.parametrize("preset,kw", [("popsan-sr", {}), ("lisan", {}), ("popsan", {"voltage_decay": 0.0})])
def test_bit_true_forward_equals_engine_when_states_saturate(hopper_obs, preset, kw):
    """Strong first-layer weights at the largest exponent K whose thresholds still fit: current and
    voltage reach +-(2^19 - 1), and saturation is bit-exact too."""
    actor = make_actor(preset, **kw)
    with torch.no_grad():
        actor.layers[0].ff.weight *= 4
    fp = fixed_point_config(actor, 8)
    for k in range(12, fp.weight_shifts[0], -1):
        try:
            build_netlist(spec_from_actor(actor), 8, {}, weight_shifts=(k, *fp.weight_shifts[1:]))
        except LisanError:  # thresholds beyond the state width at this K
            continue
        fp = dataclasses.replace(fp, weight_shifts=(k, *fp.weight_shifts[1:]))
        break
    want = assert_same_integers(actor, fp, observations(build_netlist(spec_from_actor(actor), 8, {}), hopper_obs,
                                                        n_random=1000))
    assert (np.abs(want.currents[0]) == STATE_MAX).any()
    assert (want.volts[0] == STATE_MAX).any() and (want.volts[0] == -STATE_MAX).any()


@pytest.mark.parametrize("preset,kw", [("lisan", {}), ("popsan", {}), ("lisan", {"coding": "pop"})])
def test_gradients_reach_every_parameter_and_follow_the_float_actor(hopper_obs, preset, kw):
    """Straight-through gradients: finite, non-zero for every trained tensor, and, for the loss
    sum(action * u), pointing where the float actor's own gradient points (cosine > 0.5 per layer)."""
    actor = make_actor(preset, **kw).train()
    fp = fixed_point_config(actor, 8)
    obs = torch.as_tensor(hopper_obs[:200])
    u = torch.randn(200, 3, generator=torch.Generator().manual_seed(0))

    def grads(forward):
        actor.zero_grad()
        (forward() * u).sum().backward()
        return {n: p.grad.clone() for n, p in actor.named_parameters()}

    g_int = grads(lambda: bit_true_forward(actor, obs, fp))
    g_float = grads(lambda: actor(obs))
    for name, g in g_int.items():
        assert torch.isfinite(g).all() and g.abs().sum() > 0, name
        cos = torch.nn.functional.cosine_similarity(g.flatten(), g_float[name].flatten(), dim=0)
        assert cos > 0.5, (name, float(cos))


def test_bit_true_refuses_what_it_cannot_run(hopper_obs):
    with pytest.raises(LisanError, match="spiking actor"):
        BitTrueActor(make_actor("dan"), FixedPointConfig(8, (3, 3, 3)))
    with pytest.raises(LisanError, match="weight exponents"):
        BitTrueActor(make_actor("lisan"), FixedPointConfig(8, (3, 3))).trace(torch.as_tensor(hopper_obs[:2]))
    with pytest.raises(LisanError, match="bits must lie in 2..8"):
        FixedPointConfig(9, (3, 3, 3))

