"""Quantizers (lisan_deploy/fixedpoint/quantize.py) and the static bound analysis
(lisan_deploy/fixedpoint/bounds.py)."""

import math
from fractions import Fraction

import numpy as np
import pytest
import torch

from lisan_deploy.config import preset_config
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint import STATE_MAX, IntegerLIF
from lisan_deploy.fixedpoint.bounds import analyze, layer_bounds
from lisan_deploy.fixedpoint.lif import lateral_mask
from lisan_deploy.fixedpoint.quantize import quantize_actor, quantize_encoder, quantize_layer
from lisan_deploy.float_spec import FloatLayer
from lisan_deploy.netlist import build_netlist
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.actor_spec import spec_from_actor


def float_layer(n=12, m=20, seed=0, lateral=False, bias_scale=0.05):
    rng = np.random.default_rng(seed)
    lat = rng.normal(0, 0.1, (n, n)) if lateral else None
    return FloatLayer(rng.normal(0, 0.3, (n, m)), rng.normal(0, bias_scale, n), lat)


def cfg_for(preset="lisan", **kw):
    return preset_config(preset, obs_dim=3, act_dim=2, hidden=(16, 16), **kw)


# -- layer quantizer ------------------------------------------------------------------------------
@pytest.mark.parametrize("bits", [8, 6, 4])
@pytest.mark.parametrize("k", [0, 3])
def test_weight_round_trip_within_half_a_step(bits, k):
    fl = float_layer()
    layer = quantize_layer("h", fl, cfg_for(), bits, weight_shift=k)
    limit = 2 ** (bits - 1) - 1
    assert layer.weights.dtype == np.int8 and layer.weight_shift == k
    # per-neuron scale from the row max: s_i = limit / max_j |W_ij| (the bias is smaller than the row max here)
    row_max = np.abs(fl.weight).max(1)
    assert np.all(np.abs(fl.bias) < row_max)
    s = limit / row_max
    np.testing.assert_allclose(layer.scale, s * 2 ** k, rtol=1e-6)  # state units per float unit
    np.testing.assert_array_equal(np.abs(layer.weights).max(1), limit)  # every row reaches the full range
    deq = layer.weights / s[:, None]
    assert np.all(np.abs(deq - fl.weight) <= 0.5 / s[:, None] + 1e-12)
    # threshold = round(Vth * scale), bias = round(b * scale) in state units (2^K finer than a weight step)
    np.testing.assert_array_equal(layer.threshold, np.rint(0.5 * s * 2 ** k))
    np.testing.assert_array_equal(layer.bias, np.rint(fl.bias * s * 2 ** k))
    # soft reset (lisan): R = round(Vth * scale * beta)
    np.testing.assert_array_equal(layer.reset_decrement, np.rint(0.5 * s * 2 ** k * 0.5))


def test_bias_larger_than_weights_sets_the_scale():
    fl = float_layer()
    fl = FloatLayer(fl.weight, np.where(np.arange(12) == 3, 5.0, fl.bias), None)
    layer = quantize_layer("h", fl, cfg_for("popsan"), 8, weight_shift=0)
    assert layer.bias[3] == 127 and layer.scale[3] == pytest.approx(127 / 5.0)
    assert layer.reset == "hard" and layer.reset_decrement is None


def test_decays():
    fl = float_layer()
    ref = quantize_layer("h", fl, cfg_for("popsan-ref"), 8, weight_shift=0)
    assert (ref.current_decay, ref.voltage_decay) == (2048, 3072)
    lisan = quantize_layer("h", fl, cfg_for("lisan"), 8, weight_shift=0)
    assert (lisan.current_decay, lisan.voltage_decay) == (2048, 2048)


@pytest.mark.parametrize("topology,k", [("full", 8), ("band", 4), ("band", 2)])
def test_lateral_weights_zero_outside_the_topology(topology, k):
    fl = float_layer(lateral=True)  # dense lateral matrix, diagonal included
    assert np.all(fl.lateral != 0)
    cfg = cfg_for("lisan", lateral=topology, lateral_k=k)
    layer = quantize_layer("h", fl, cfg, 8, weight_shift=0)
    mask = lateral_mask(12, topology, k)
    assert layer.lateral_topology == topology
    assert not np.any(layer.lateral_weights[~mask])
    assert np.all(np.diag(layer.lateral_weights) == 0)
    # inside the topology: the same per-row scale as the feedforward weights
    s = 127 / np.maximum(np.abs(fl.weight).max(1), np.abs(fl.lateral).max(1))
    want = np.clip(np.rint(fl.lateral * s[:, None]), -127, 127)
    np.testing.assert_array_equal(layer.lateral_weights[mask], want[mask])
    if topology == "band":
        assert np.all((layer.lateral_weights != 0).sum(1) <= k)


def test_automatic_weight_shift_is_the_largest_without_saturation():
    fl = float_layer(n=30, m=60)
    cfg = cfg_for("popsan")
    layer = quantize_layer("h", fl, cfg, 8)
    k = layer.weight_shift
    b = layer_bounds(layer, 1, cfg.timesteps)
    assert not (b["current_saturates"] or b["voltage_saturates"])
    assert 0 < k < 8  # this layer (60 inputs) has room for a few bits, not all 8
    bigger = quantize_layer("h", fl, cfg, 8, weight_shift=k + 1)
    b2 = layer_bounds(bigger, 1, cfg.timesteps)
    assert b2["current_saturates"] or b2["voltage_saturates"]


def test_unsupported_codings_and_bits():
    torch.manual_seed(0)
    for coding in ("pop-poisson", "pop-uniform"):
        actor = build_actor(cfg_for("popsan", coding=coding))
        with pytest.raises(LisanError, match=coding):
            build_netlist(spec_from_actor(actor), 8, {"preset": "popsan", "env_id": "x"})
    with pytest.raises(LisanError, match="pop-poisson"):
        quantize_encoder(np.zeros((2, 3)), np.ones((2, 3)), "pop-poisson", 5, 0.999, 10, 3072)
    spec = spec_from_actor(build_actor(cfg_for("lisan")))
    for bits in (0, 1, 9, 16):
        with pytest.raises(LisanError, match="2..8"):
            quantize_actor(spec, bits)
    for bits in (3, 8):
        obs, enc, layers, dec = quantize_actor(spec, bits)
        limit = 2 ** (bits - 1) - 1
        assert max(int(np.abs(layer.weights).max()) for layer in layers) == limit
        assert np.abs(dec.weights).max() == limit


def test_dan_actor_does_not_export():
    actor = build_actor(cfg_for("dan"))
    with pytest.raises(LisanError, match="not a spiking actor"):
        spec_from_actor(actor)


def test_pop_coding_first_layer_uses_float64_when_needed():
    torch.manual_seed(0)
    cfg = preset_config("lisan", obs_dim=11, act_dim=3, hidden=(32, 32), coding="pop")
    _, enc, layers, _ = quantize_actor(spec_from_actor(build_actor(cfg)), 8)
    assert layers[0].input_shift == 12 and layers[1].input_shift == 0
    # row sums of 127 * 110 inputs * 4096 exceed 2^24: float32 cannot hold them exactly
    row = int(np.abs(layers[0].weights.astype(np.int64)).sum(1).max()) * 4096
    assert (row >= 2 ** 24) == (layers[0].exact_dtype == "float64")
    assert layers[1].exact_dtype == "float32"


# -- bound analysis -------------------------------------------------------------------------------
def lif(weights, bias, threshold, da=2048, db=2048, **kw):
    w = np.asarray(weights, np.int8)
    return IntegerLIF("t", w, np.asarray(bias, np.int32), np.asarray(threshold, np.int32), da, db, "hard",
                      np.ones(w.shape[0], np.float32), **kw)


def worst_case_layer():
    return lif(np.full((2, 1000), 127), bias=[50, -70], threshold=[1000, 1000], da=2048, db=3072, weight_shift=3,
               lateral_topology="full", lateral_weights=np.array([[0, 127], [127, 0]], np.int8))


def test_worst_case_bounds_by_hand():
    b = layer_bounds(worst_case_layer(), x_max=1, timesteps=5)
    acc = 127 * 1000                       # all inputs spiking into all-127 weights
    ff = (acc << 3) + 70                   # weight exponent 3, then the largest |bias|
    c = math.ceil(Fraction(ff) * Fraction(31, 16))             # 1 + 1/2 + 1/4 + 1/8 + 1/16
    lat = 127 << 3
    v = math.ceil(Fraction(STATE_MAX + lat) * Fraction(781, 256))  # 1 + 3/4 + 9/16 + 27/64 + 81/256
    assert (acc, ff, c, lat, v) == (127000, 1016070, 1968636, 1016, 1602585)
    assert b["accumulator_max"] == acc
    assert b["feedforward_max"] == ff
    assert b["current_max"] == c
    assert b["lateral_max"] == lat
    assert b["voltage_max"] == v
    assert b["decay_product_max"] == STATE_MAX * 4096
    assert b["current_saturates"] and b["voltage_saturates"]
    assert b["ok"]  # saturation is by design; nothing leaves int32


def test_bounds_for_any_number_of_timesteps():
    b = layer_bounds(worst_case_layer(), x_max=1, timesteps=None)
    assert b["current_max"] == 2 * 1016070            # ff / (1 - 1/2)
    assert b["voltage_max"] == 4 * (STATE_MAX + 1016)  # / (1 - 3/4)
    never = lif([[1]], [0], [5], da=4096, db=4096)
    b = layer_bounds(never, 1, None)
    assert b["current_max"] is None and b["voltage_max"] is None  # no decay: unbounded, saturation reachable
    assert b["current_saturates"] and b["voltage_saturates"]


def test_small_layer_does_not_saturate():
    layer = lif([[1, 2, 3], [-1, 0, 1]], [0, 0], [5, 5], db=3072)
    b = layer_bounds(layer, 1, 5)
    assert b["accumulator_max"] == 6 and b["feedforward_max"] == 6
    assert b["current_max"] == math.ceil(6 * 31 / 16) == 12
    assert b["voltage_max"] == math.ceil(Fraction(6 * 31, 16) * Fraction(781, 256)) == 36
    assert not b["current_saturates"] and not b["voltage_saturates"] and b["ok"]
    assert layer.saturation_reachable(5) == (False, False)


def test_float32_matmul_accumulator_limit():
    kw = dict(bias=[0], threshold=[100], input_shift=12)
    w = np.full((1, 40), 127)
    # graded input up to 4096: 127 * 40 * 4096 = 20807680 >= 2^24, not exact in float32
    b32 = layer_bounds(lif(w, exact_dtype="float32", **kw), x_max=4096, timesteps=5)
    b64 = layer_bounds(lif(w, exact_dtype="float64", **kw), x_max=4096, timesteps=5)
    assert b32["accumulator_max"] == b64["accumulator_max"] == 20807680 > 2 ** 24
    assert b32["feedforward_max"] == 20807680 >> 12 == 5080
    assert not b32["ok"] and b64["ok"]
    # one input fewer than the float32 limit: 127 * 32 * 4096 = 16646144 < 2^24
    assert layer_bounds(lif(np.full((1, 32), 127), exact_dtype="float32", **kw), 4096, 5)["ok"]


def test_netlist_bounds_hold_on_extreme_inputs():
    torch.manual_seed(1)
    cfg = preset_config("lisan", obs_dim=5, act_dim=2, hidden=(24, 24))
    actor = build_actor(cfg)
    for layer in actor.layers:  # strong weights: many spikes, large states
        layer.ff.weight.data *= 4
    actor.obs_norm.update(np.random.default_rng(0).normal(0, 2, (100, 5)))
    net = build_netlist(spec_from_actor(actor), 8, {"preset": "lisan", "env_id": "x"})
    report = analyze(net.observation, net.encoder, net.layers, net.decoder)
    assert report["ok"] and report == net.bounds
    obs = np.random.default_rng(2).normal(0, 30, (3000, 5)).astype(np.float32)
    res = Engine(net).run(obs, record=True)
    for stage, v, c in zip(report["stages"][1:-1], res.volts, res.currents):
        assert np.abs(c).max() <= stage["current_max"]
        assert np.abs(v).max() <= stage["voltage_max"]
    dec = report["stages"][-1]
    assert np.abs(res.pre_activation).max() <= dec["pre_activation_max"]
    assert res.counts.max() <= dec["count_max"] == cfg.timesteps
    enc = report["stages"][0]
    assert enc["integrator_max"] == cfg.timesteps * 4096 and enc["stimulation_max"] == 4096
