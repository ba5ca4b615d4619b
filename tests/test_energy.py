"""SynOps and energy: brute-force counts from spike rasters, ANN arithmetic, user energy models, lisan-energy."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.netlist import build_netlist
from lisan_deploy.config import preset_config
from lisan_deploy.energy import ENERGY_MODELS, load_energy_model, stage_energy_pj
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.lif import lateral_mask
from lisan_deploy.synops import ann_macs, count_per_sample
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor


def netlist_for(**overrides):
    torch.manual_seed(1)
    cfg = preset_config(overrides.pop("preset", "lisan"), obs_dim=5, act_dim=2, hidden=(24, 16), **overrides)
    return build_netlist(spec_from_actor(build_actor(cfg)), 8, {"preset": cfg.preset, "env_id": "Hopper-v5"})


def brute_force(netlist, encoder, spikes, b):
    """Walk every synapse: a spike of source j adds one SynOp per existing synapse j -> i."""
    T = netlist.timesteps
    synops, macs = 0, 0
    inputs = encoder[:, b]
    for layer, s in zip(netlist.layers, spikes):
        if layer.input_shift:  # graded input: every synapse once per inference, as a MAC
            macs += layer.size * layer.fan_in
        else:
            for t in range(T):
                for j in range(layer.fan_in):
                    if inputs[t, j]:
                        synops += sum(1 for i in range(layer.size))  # dense feedforward
        if layer.lateral_topology != "none":
            mask = lateral_mask(layer.size, layer.lateral_topology, layer.lateral_k)
            for t in range(T - 1):  # a spike at t acts at t + 1 inside the inference
                for j in range(layer.size):
                    if s[t, b, j]:
                        synops += int(mask[:, j].sum())
        inputs = s[:, b]
    synops += int(spikes[-1][:, b].sum())  # decoder counters
    macs += netlist.decoder.act_dim * netlist.decoder.pop
    return synops, macs


@pytest.mark.parametrize("overrides", [{}, {"lateral": "band", "lateral_k": 4}, {"coding": "pop"},
                                       {"preset": "popsan"}])
def test_synops_equal_brute_force(overrides):
    netlist = netlist_for(**overrides)
    obs = np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32)
    res = Engine(netlist).run(obs)
    counts = count_per_sample(netlist, res.encoder, res.spikes)
    for b in range(obs.shape[0]):
        synops, macs = brute_force(netlist, res.encoder, res.spikes, b)
        assert sum(int(c["synops"][b]) for c in counts.values()) == synops
        assert sum(int(c["macs"][b]) for c in counts.values()) == macs
    assert synops > 0


def test_neuron_updates_every_timestep():
    netlist = netlist_for()
    res = Engine(netlist).run(np.zeros((1, 5), np.float32))
    counts = count_per_sample(netlist, res.encoder, res.spikes)
    assert counts["hidden1"]["neuron_updates"][0] == 24 * 5
    assert counts["encoder"]["neuron_updates"][0] == 5 * 10 * 5


def test_ann_macs_are_layer_arithmetic():
    rows = ann_macs(11, (256, 256), 3)
    assert [r["macs"] for r in rows] == [11 * 256, 256 * 256, 256 * 3]
    assert sum(r["macs"] for r in rows) == 69120


def test_energy_is_counts_times_constants():
    m = ENERGY_MODELS["horowitz45-int"]
    c = {"synops": 1000.0, "macs": 30.0, "neuron_updates": 50.0}
    assert stage_energy_pj(c, m, "hidden1") == pytest.approx(1000 * 0.1 + 30 * 3.2 + 50 * 6.6)
    assert stage_energy_pj(c, m, "encoder") == pytest.approx(1000 * 0.1 + 30 * 3.2 + 50 * 0.2)
    lit = ENERGY_MODELS["literature-fp32"]
    assert stage_energy_pj(c, lit, "hidden1") == pytest.approx(1000 * 0.9 + 30 * 4.6)
    assert m["ann_fp32_mac_pj"] == pytest.approx(4.6) and m["ann_int8_mac_pj"] == pytest.approx(0.23)


def test_user_energy_model(tmp_path):
    good = {"synop_pj": 1.0, "neuron_update_pj": 2.0, "mac_pj": 3.0, "ann_fp32_mac_pj": 4.0,
            "ann_int8_mac_pj": 0.5, "citation": "a made-up chip"}
    path = tmp_path / "chip.json"
    path.write_text(json.dumps(good))
    assert load_energy_model(str(path))["synop_pj"] == 1.0
    for bad, what in [(dict(good, synop_pj=-1), "synop_pj"), (dict(good, mac_pj="3"), "mac_pj"),
                      ({k: v for k, v in good.items() if k != "citation"}, "citation"), ([1, 2], "object")]:
        path.write_text(json.dumps(bad))
        with pytest.raises(LisanError, match=what):
            load_energy_model(str(path))
    path.write_text("{not json")
    with pytest.raises(LisanError, match="not JSON"):
        load_energy_model(str(path))
    with pytest.raises(LisanError, match="unknown energy model"):
        load_energy_model("no-such-model")


def test_lisan_energy_cli(tmp_path):
    from lisan_deploy.netlist import save_netlist

    netlist = netlist_for()
    res = Engine(netlist).run(np.random.default_rng(2).normal(size=(20, 5)).astype(np.float32))
    from lisan_deploy.exporters.calibrate import spike_statistics

    path = tmp_path / "n.netlist.json"
    save_netlist(netlist.with_meta(stats=spike_statistics(netlist, res, (24, 16), "test")), path)
    out = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.energy", str(path), "--json",
                          "--control-rate", "125"],
                         capture_output=True, text=True, check=True)
    r = json.loads(out.stdout)
    counts = count_per_sample(netlist, res.encoder, res.spikes)
    assert r["totals"]["synops_per_inference"] == pytest.approx(sum(c["synops"].mean() for c in counts.values()),
                                                                rel=1e-3)
    assert r["ann"]["macs_per_inference"] == 5 * 24 + 24 * 16 + 16 * 2
    total = r["totals"]["energy_pj_per_inference"]
    assert r["totals"]["power_uw"] == pytest.approx(total * 125 / 1e6)
    assert r["sensitivity"]["energy_pj_at_2x_rate"] == pytest.approx(total + r["totals"]["synops_per_inference"] * 0.1)
    bad = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.energy", str(path), "--model",
                          str(tmp_path / "none.json"),
                          "--control-rate", "1"], capture_output=True, text=True)
    assert bad.returncode != 0 and "Traceback" not in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
