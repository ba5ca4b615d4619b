"""The numpy engine's xylo-v2 profile against SynSense's xylosim 0.1.3 (a second implementation we did
not write): every synaptic current, voltage and spike count of every neuron at every step identical,
on 2,000 random input rasters per actor and on the observations of Hopper-v5 episodes through the
shipped actors, for lisan, popsan and a saturating actor. And the shift decay by hand."""

import dataclasses

import numpy as np
import pytest

from _xylo import random_rasters, small_spec, xylosim_trace
from lisan_deploy.fixedpoint.xylo import STATE_MAX, STATE_MIN, decayed, run_blocks, saturating_sum
from lisan_deploy.fixedpoint.xylo_map import XYLO_AUDIO2, XYLOSIM_ONLY
from lisan_deploy.netlist import Netlist, build_xylo_netlist
from lisan_deploy.runtime.engine import Engine, xylo_input

pytest.importorskip("xylosim", reason="the cross-check needs xylosim (the [xylo] extra)")
from lisan_deploy.runtime.xylo_backend import XylosimBackend  # noqa: E402

PROV = {"preset": "test", "env_id": "Hopper-v5"}
STATES = ("spikes", "i1", "i2", "v")


def assert_identical(engine_trace, xylosim: dict, blocks) -> None:
    for key in STATES:
        for block, ours, theirs in zip(blocks, getattr(engine_trace, key), xylosim[key]):
            assert ours.shape == theirs.shape, (key, block.name)
            bad = np.argwhere(ours != theirs)
            assert bad.size == 0, f"{key} of {block.name} differs first at (step, sample, neuron) {bad[0].tolist()}"


def test_shift_decay_by_hand():
    # x - max(x >> 1, sign x): positive values round up, negative toward zero, +-1 stay (the decay never stalls)
    x = np.array([5, 4, 3, 1, 0, -1, -2, -3, -5, STATE_MAX, STATE_MIN])
    assert decayed(x, 1).tolist() == [3, 2, 2, 0, 0, 0, -1, -1, -2, 16384, -16384]
    assert decayed(x, 2).tolist() == [4, 3, 2, 0, 0, 0, -1, -2, -3, 24576, -24576]
    assert decayed(np.array([100, -100, 7]), 0).tolist() == [0, 0, 0]  # d = 0 keeps nothing


def test_saturating_sum_equals_the_adds_in_order():
    # by hand: 30000 + 5000 saturates at 32767, - 40000 gives -7233; the plain sum would be -5000
    assert saturating_sum(np.array([30000]), np.array([[5000, -40000]])).tolist() == [-7233]
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 5, 64, 255, 256):  # odd lengths pad with the identity map
        start, terms = rng.integers(STATE_MIN, STATE_MAX + 1, 400), rng.integers(-40000, 40000, (400, m))
        acc = start.copy()
        for k in range(m):
            acc = np.clip(acc + terms[:, k], STATE_MIN, STATE_MAX)
        assert np.array_equal(saturating_sum(start, terms), acc), m


CASES = {"lisan": ("lisan", 1.0), "popsan": ("popsan", 1.0), "saturating lisan": ("lisan", 8.0)}


@pytest.fixture(scope="module", params=list(CASES))
def chip_sized(request):
    preset, gain = CASES[request.param]
    netlist = build_xylo_netlist(small_spec(preset, gain=gain), 8, PROV, XYLO_AUDIO2)  # fits Xylo Audio 2
    netlist = Netlist.from_dict(netlist.to_dict())  # the netlist as read from its file
    return request.param, netlist, XylosimBackend(netlist)


def test_engine_equals_xylosim_on_2000_random_rasters(chip_sized):
    name, netlist, backend = chip_sized
    counts = random_rasters(2000, netlist.timesteps + 2, 16, seed=len(name))
    ours = run_blocks(netlist.layers, counts, record=True)
    assert_identical(ours, xylosim_trace(backend, counts), netlist.layers)
    assert max(int(x.max()) for x in ours.spikes[:-1]) >= 2  # hidden neurons fired several times in a step
    if name.startswith("saturating"):  # currents saturated at both ends (recorded after a decay of d = 1), voltages
        i1 = np.concatenate([x.ravel() for x in ours.i1])
        assert i1.max() == (STATE_MAX + 1) // 2 and i1.min() == STATE_MIN // 2
        assert min(int(x.min()) for x in ours.v) == STATE_MIN


def test_engine_run_equals_the_xylosim_backend_on_hopper(chip_sized, hopper_obs):
    _, netlist, backend = chip_sized
    obs = hopper_obs[:, :netlist.obs_dim] * 3  # the first observations of the episodes, into the fields' range
    ours, theirs = Engine(netlist).run(obs, record=True), backend.run(obs, record=True)
    for key in ("spikes", "volts", "currents", "currents2"):
        for a, b in zip(getattr(ours, key), getattr(theirs, key)):
            assert np.array_equal(a, b), key
    for key in ("action", "action_int", "counts", "pre_activation", "obs_int"):
        assert np.array_equal(getattr(ours, key), getattr(theirs, key)), key


def shipped_spec(folder):
    """A shipped Hopper actor as far as Xylo carries it: the output population's lateral weights (LISAN)
    dropped, since readout neurons have no recurrent synapses; its 110 input channels, 512 hidden and 30
    readout neurons exceed Xylo Audio 2, so it maps with xylosim's own limits only."""
    from lisan_deploy.training.actor_spec import spec_from_actor
    from lisan_deploy.training.checkpoint import load_actor

    spec = spec_from_actor(load_actor(f"examples/{folder}/actor.pt")[0])
    return dataclasses.replace(spec, layers=(*spec.layers[:-1], dataclasses.replace(spec.layers[-1], lateral=None)))


@pytest.mark.parametrize("folder", ["hopper-lisan", "hopper-popsan"])
def test_shipped_actors_on_a_hopper_episode_equal_xylosim(folder, hopper_obs):
    netlist = build_xylo_netlist(shipped_spec(folder), 8, PROV, XYLOSIM_ONLY)
    backend = XylosimBackend(netlist)
    obs = hopper_obs[:120]
    e = netlist.encoder.run(netlist.observation.run(obs))
    counts = xylo_input(netlist, e)
    ours = run_blocks(netlist.layers, counts, record=True)
    assert_identical(ours, xylosim_trace(backend, counts), netlist.layers)
    assert all(s.any() for s in ours.spikes)  # every block fires


def test_the_shipped_chip_sized_actor_on_a_hopper_episode_equals_xylosim(hopper_obs):
    # the trained lisan-xylo actor within Xylo Audio 2's limits: bursts, both synapses
    from lisan_deploy.training.actor_spec import spec_from_actor
    from lisan_deploy.training.checkpoint import load_actor

    actor, _ = load_actor("examples/hopper-lisan-xylo/actor.pt")
    netlist = build_xylo_netlist(spec_from_actor(actor), 8, PROV, XYLO_AUDIO2)
    obs = hopper_obs[:60]
    counts = xylo_input(netlist, netlist.encoder.run(netlist.observation.run(obs)))
    ours = run_blocks(netlist.layers, counts, record=True)
    assert_identical(ours, xylosim_trace(XylosimBackend(netlist), counts), netlist.layers)
    assert max(int(x.max()) for x in ours.spikes[:-1]) >= 2  # hidden neurons burst
    assert all(s.any() for s in ours.spikes)  # every block fires
