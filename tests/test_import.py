"""lisan-import popsan: key mapping, statistics from JSON or a numpy-only pickle, malicious pickles refused."""

from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lisan_deploy.errors import LisanError
from lisan_deploy.training.checkpoint import load_actor
from lisan_deploy.cli.import_ import load_stats
from lisan_deploy.training.popsan_import import actor_from_popsan

POPSAN = Path(__file__).resolve().parents[2] / "shared" / "external" / "popsan-halfcheetah"


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_stats_from_pickle_and_json(tmp_path):
    mean, var = np.arange(4, dtype=np.float32), np.full(4, 2.0, np.float32)
    (tmp_path / "s.p").write_bytes(pickle.dumps([mean, var]))
    (tmp_path / "s.json").write_text(json.dumps({"mean": mean.tolist(), "var": var.tolist()}))
    for name in ("s.p", "s.json"):
        m, v = load_stats(tmp_path / name)
        assert np.array_equal(m, mean) and np.array_equal(v, var)


@pytest.mark.parametrize("payload", [[Evil(), 1], {"a": Evil()}, [np.zeros(2), Evil()]])
def test_malicious_pickle_is_refused(tmp_path, payload):
    path = tmp_path / "evil.p"
    path.write_bytes(pickle.dumps(payload))
    with pytest.raises(LisanError, match="refusing to unpickle"):
        load_stats(path)


def test_bad_stats_files(tmp_path):
    (tmp_path / "junk.p").write_bytes(b"\x80\x04junk")
    (tmp_path / "three.p").write_bytes(pickle.dumps([np.zeros(2)] * 3))
    (tmp_path / "bad.json").write_text("{\"mean\": 1}")
    for name, what in [("junk.p", "not a readable"), ("three.p", "list"), ("bad.json", "mean"),
                       ("missing.p", "not found")]:
        with pytest.raises(LisanError, match=what):
            load_stats(tmp_path / name)


def fake_popsan_state(obs=3, hidden=(8, 6), act=2, pop=10):
    torch.manual_seed(0)
    sd = {"encoder.mean": torch.randn(1, obs, pop), "encoder.std": torch.rand(1, obs, pop) + 0.2}
    sizes = (obs * pop, *hidden)
    for i, (m, n) in enumerate(zip(sizes[:-1], sizes[1:])):
        sd[f"snn.hidden_layers.{i}.weight"], sd[f"snn.hidden_layers.{i}.bias"] = torch.randn(n, m), torch.randn(n)
    sd["snn.out_pop_layer.weight"] = torch.randn(act * pop, hidden[-1])
    sd["snn.out_pop_layer.bias"] = torch.randn(act * pop)
    sd["decoder.decoder.weight"], sd["decoder.decoder.bias"] = torch.randn(act, 1, pop), torch.randn(act)
    return sd


def test_key_mapping_keeps_every_weight():
    sd = fake_popsan_state()
    actor = actor_from_popsan(sd, np.zeros(3), np.ones(3))
    assert actor.config.preset == "popsan-ref" and actor.config.voltage_decay == 0.75
    assert actor.config.hidden == (8, 6)
    assert torch.equal(actor.layers[0].ff.weight, sd["snn.hidden_layers.0.weight"])
    assert torch.equal(actor.layers[2].ff.bias, sd["snn.out_pop_layer.bias"])
    assert torch.equal(actor.decoder.weight, sd["decoder.decoder.weight"].reshape(2, 10))
    assert torch.equal(actor.encoder.std, sd["encoder.std"])
    with pytest.raises(LisanError, match="not a PopSAN"):
        actor_from_popsan({"foo": torch.zeros(1)}, np.zeros(3), np.ones(3))
    with pytest.raises(LisanError, match="statistics"):
        actor_from_popsan(sd, np.zeros(4), np.ones(4))


@pytest.mark.skipif(not POPSAN.is_dir(), reason="../shared/external/popsan-halfcheetah not present")
def test_cli_on_the_real_popsan_actor(tmp_path):
    out = tmp_path / "popsan.pt"
    r = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.import_", "popsan", str(POPSAN / "actor_state_dict.pt"),
                        "--stats", str(POPSAN / "obs_normalization.json"), "--env", "halfcheetah", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    actor, ckpt = load_actor(out)
    assert torch.load(out, weights_only=True)["format"] == "lisan-actor"
    assert ckpt["env_id"] == "HalfCheetah-v5" and actor.config.obs_dim == 17
    stats = json.loads((POPSAN / "obs_normalization.json").read_text())
    assert np.allclose(actor.obs_norm.mean.numpy(), np.float32(stats["mean"]))
    evil = tmp_path / "evil.p"
    evil.write_bytes(pickle.dumps([Evil(), 1]))
    r = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.import_", "popsan", str(POPSAN / "actor_state_dict.pt"),
                        "--stats", str(evil), "--env", "halfcheetah", "--out", str(tmp_path / "x.pt")],
                       capture_output=True, text=True)
    lines = [line for line in r.stderr.splitlines() if line.strip() and "WARNING" not in line]
    assert r.returncode == 2 and len(lines) == 1 and "refusing to unpickle" in lines[0]
    assert not (tmp_path / "x.pt").exists()


def test_cli_refuses_to_overwrite_out_unless_forced(tmp_path):
    """As lisan-run, lisan-netlist rehash and lisan-report: an existing file is replaced only with --force."""
    from _lisan_run_common import assert_one_line_error, run

    torch.save(fake_popsan_state(obs=3, act=1), tmp_path / "sd.pt")
    (tmp_path / "obs.json").write_text(json.dumps({"mean": [0.0] * 3, "var": [1.0] * 3}))
    out = tmp_path / "popsan.pt"
    out.write_text("a file of the user's")
    args = ("popsan", tmp_path / "sd.pt", "--stats", tmp_path / "obs.json", "--env", "Pendulum-v1", "--out", out)
    res = run("lisan-import", *args, cwd=tmp_path, timeout=120)
    assert_one_line_error(res, "lisan-import", f"{out} exists: give --force to overwrite it")
    assert res.returncode == 2 and out.read_text() == "a file of the user's"
    res = run("lisan-import", *args, "--force", cwd=tmp_path, timeout=120)
    assert res.returncode == 0, res.stderr
    actor, ckpt = load_actor(out)
    assert ckpt["env_id"] == "Pendulum-v1" and actor.config.preset == "popsan-ref"
