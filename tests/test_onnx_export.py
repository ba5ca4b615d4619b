"""The integer ONNX model is bit-exact with the numpy engine; the float ONNX model follows the torch actor.

Every output of the integer model (action, action_int and all debug intermediates) is compared with
np.array_equal against runtime.engine.Engine(...).run(obs, record=True), under ONNX Runtime with graph
optimisations off and fully on, over thousands of observations: random, extreme (+-1e6, +-inf, float32
max, zeros, subnormals), at the observation quantizer's clip boundary and its round-half-even points,
and visited by a Hopper-v5 rollout.
"""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from _actors import CASES, OBS_DIM, make_actor, observations, saturating
from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.exporters.onnx_float import build_float_onnx
from lisan_deploy.exporters.onnx_int import build_integer_onnx
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint import STATE_MAX
from lisan_deploy.netlist import Netlist, build_netlist
from lisan_deploy.runtime.engine import Engine

# float32 max times a gain overflows to inf on purpose (then clips): not a problem, not worth a warning
pytestmark = pytest.mark.filterwarnings("ignore:overflow encountered in multiply:RuntimeWarning")
LEVELS = {"off": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}


def session(model: onnx.ModelProto, level: str = "all") -> ort.InferenceSession:
    so = ort.SessionOptions()
    so.graph_optimization_level = LEVELS[level]
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    so.log_severity_level = 3  # no warnings about initializers a T=1 graph leaves unused
    return ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])


def expected_outputs(netlist: Netlist, res) -> dict:
    out = {"action": res.action, "action_int": res.action_int, "obs_int": res.obs_int, "encoder": res.encoder,
           "counts": res.counts, "pre_activation": res.pre_activation}
    for i in range(len(netlist.layers)):
        out[f"spikes_{i}"], out[f"volts_{i}"], out[f"currents_{i}"] = res.spikes[i], res.volts[i], res.currents[i]
    return out


def assert_bit_exact(netlist: Netlist, obs: np.ndarray, model: onnx.ModelProto | None = None) -> dict:
    model = model or build_integer_onnx(netlist)
    onnx.checker.check_model(model, full_check=True)
    res = Engine(netlist).run(obs, record=True)
    want = expected_outputs(netlist, res)
    for level in LEVELS:
        sess = session(model, level)
        names = [o.name for o in sess.get_outputs()]
        assert sorted(names) == sorted(want), "the model's outputs are exactly the engine's intermediates"
        got = dict(zip(names, sess.run(None, {"obs": obs})))
        for name in names:
            assert got[name].shape == want[name].shape, (level, name)
            if not np.array_equal(got[name], want[name]):
                bad = np.argwhere(got[name] != want[name])
                pytest.fail(f"{level}: output {name} differs at {len(bad)} places, first {bad[0].tolist()}: "
                            f"onnx {got[name][tuple(bad[0])]} engine {want[name][tuple(bad[0])]}")
        assert got["action"].dtype == np.float32 and got["action_int"].dtype == np.int32
    # Without `record` the engine runs its layers as one wavefront (runtime/wavefront.py): the same integers.
    engine = Engine(netlist)
    assert engine.wavefront is not None
    fast = engine.run(obs)
    for i, spikes in enumerate(fast.spikes):
        assert spikes.dtype == np.float32 and np.array_equal(spikes, want[f"spikes_{i}"]), f"wavefront layer {i}"
    for name in ("action", "action_int", "counts", "pre_activation"):
        assert np.array_equal(getattr(fast, name), want[name]), f"wavefront {name}"
    for row in range(0, obs.shape[0], max(1, obs.shape[0] // 40)):  # batch of one, as in the closed loop
        one = engine.run(obs[row])
        assert np.array_equal(one.action_int[0], want["action_int"][row])
        assert all(np.array_equal(s[:, 0], want[f"spikes_{i}"][:, row]) for i, s in enumerate(one.spikes))
    return want


@pytest.mark.parametrize("bits", [8, 4])
@pytest.mark.parametrize("preset,kw", CASES, ids=[f"{p}-{'-'.join(f'{k}={v}' for k, v in kw.items())}"
                                                  for p, kw in CASES])
def test_integer_onnx_bit_exact(hopper_obs, preset, kw, bits):
    actor = make_actor(preset, **kw)
    net = build_netlist(spec_from_actor(actor), bits, {"preset": preset, "env_id": "Hopper-v5"})
    obs = observations(net, hopper_obs, seed=bits)
    assert obs.shape[0] > 2500
    model = build_integer_onnx(net)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["netlist_content_hash"] == net.to_dict()["content_hash"]
    want = assert_bit_exact(net, obs, model)
    # the observations exercise the quantizer's clip and the network: both saturated and free inputs, spikes
    assert (np.abs(want["obs_int"]) == net.observation.q_max).any() and (np.abs(want["obs_int"]) < 100).any()
    assert 0 < want["spikes_0"].mean() < 1 and want[f"spikes_{len(net.layers) - 1}"].any()
    assert len(np.unique(want["action_int"])) > 20


def test_batch_of_one_and_model_without_debug_outputs(hopper_obs):
    net = build_netlist(spec_from_actor(make_actor("lisan")), 8, {"preset": "lisan", "env_id": "Hopper-v5"})
    model = build_integer_onnx(net, debug_outputs=False)
    onnx.checker.check_model(model, full_check=True)
    sess = session(model)
    assert [o.name for o in sess.get_outputs()] == ["action", "action_int"]
    engine = Engine(net)
    for obs in hopper_obs[:20]:
        action, action_int = sess.run(None, {"obs": obs[None]})
        res = engine.run(obs)
        assert np.array_equal(action, res.action) and np.array_equal(action_int, res.action_int)
        assert np.array_equal(engine.act(obs), action[0])


@pytest.mark.parametrize("preset,changes,clips", [
    ("popsan-sr", {}, (True, True)),
    ("lisan", {}, (True, True)),
    # no voltage memory: v = c, so only the current needs its clip, and v must be the clipped c
    ("popsan", {"voltage_decay": 0}, (True, False)),
])
def test_integer_onnx_bit_exact_when_states_saturate(hopper_obs, preset, changes, clips):
    net = build_netlist(spec_from_actor(make_actor(preset)), 8, {"preset": preset, "env_id": "Hopper-v5"})
    sat = saturating(net, 7, **changes)
    assert sat.layers[0].saturation_reachable(sat.timesteps) == clips
    obs = observations(sat, hopper_obs, n_random=1000)
    want = assert_bit_exact(sat, obs)
    assert (np.abs(want["currents_0"]) == STATE_MAX).any()
    assert (want["volts_0"] == STATE_MAX).any() and (want["volts_0"] == -STATE_MAX).any()


# -- float ONNX -----------------------------------------------------------------------------------
@pytest.mark.parametrize("preset,kw", [("lisan", {}), ("popsan", {}), ("popsan-sr", {"coding": "pop"}),
                                       ("popsan-li", {"hot": True}), ("lisan", {"lateral": "band", "lateral_k": 4}),
                                       ("popsan-ref", {"obs_norm": False})])
def test_float_onnx_matches_torch(hopper_obs, preset, kw):
    actor = make_actor(preset, **kw)
    model = build_float_onnx(spec_from_actor(actor))
    onnx.checker.check_model(model, full_check=True)
    rng = np.random.default_rng(7)
    obs = np.concatenate([rng.normal(0.5, 4, (1500, OBS_DIM)), hopper_obs]).astype(np.float32)
    sess = session(model)
    names = [o.name for o in sess.get_outputs()]
    assert names == ["spikes_0", "spikes_1", "spikes_2", "action"]
    got = dict(zip(names, sess.run(None, {"obs": obs})))
    with torch.no_grad():
        action = actor(torch.as_tensor(obs)).numpy()
        trace = actor.trace(torch.as_tensor(obs))
    np.testing.assert_allclose(trace["action"].numpy(), action, rtol=0, atol=1e-6)
    # a spike flipped by float rounding changes an action by a visible step, so compare per observation
    err = np.abs(got["action"] - action).max(1)
    for i, s in enumerate(trace["spikes"]):
        agreement = (got[f"spikes_{i}"] == s.numpy()).mean()
        assert agreement >= 0.999, (i, agreement)
        assert 0 < s.numpy().mean() < 1
    same_spikes = np.all(got[f"spikes_{len(trace['spikes']) - 1}"] == trace["spikes"][-1].numpy(), axis=(0, 2))
    assert same_spikes.mean() >= 0.99
    assert err[same_spikes].max() < 1e-4
    assert (err < 1e-4).mean() >= 0.999


# -- engine input checks --------------------------------------------------------------------------
def test_engine_refuses_bad_observations():
    net = build_netlist(spec_from_actor(make_actor("popsan")), 8, {"preset": "popsan", "env_id": "Hopper-v5"})
    engine = Engine(net)
    with pytest.raises(LisanError, match=r"observation of shape \[2, 12\].*\(batch, 11\)"):
        engine.run(np.zeros((2, 12), np.float32))
    with pytest.raises(LisanError, match=r"shape \[1, 10\]"):
        engine.act(np.zeros(10))
    with pytest.raises(LisanError, match=r"shape \[2, 3, 11\]"):
        engine.run(np.zeros((2, 3, 11)))
    obs = np.zeros((4, 11), np.float32)
    obs[2, 5] = np.nan
    with pytest.raises(LisanError, match="NaN"):
        engine.run(obs)
    # one observation, a list, float64: accepted
    assert engine.run([0.0] * 11).action.shape == (1, 3)
    assert engine.act(np.zeros(11, np.float64)).shape == (3,)
