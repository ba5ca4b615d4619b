"""The xylo target: what does not fit Xylo Audio 2 is refused in one line naming the limit, a xylo-v2
netlist reads back as itself, lisan-export --target xylo writes the netlist and xylosim's configuration
(its matrices checked against the netlist's blocks), lisan-run --backend xylosim runs it in closed loop
with an MCAP log, and the wrong profile or a missing xylosim is one line with nothing written."""

import builtins
import dataclasses
import json

import numpy as np
import pytest

from _xylo import small_spec
from lisan_deploy.cli import run_main
from lisan_deploy.cli.export import main as export_main
from lisan_deploy.cli.run import main as run_cli
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.xylo_map import map_actor
from lisan_deploy.netlist import Netlist, build_netlist, build_xylo_netlist, document_problems, save_netlist
from lisan_deploy.runtime.backends import make_backend
from lisan_deploy.runtime.engine import Engine

PROV = {"preset": "popsan", "env_id": "Hopper-v5"}


@pytest.mark.parametrize("changes, spec_kw, needle", [
    ({}, {"obs": 5}, "20 input channels (observation 5 x encoder population 4): Xylo Audio 2 has 16 input channels"),
    ({}, {"hidden": (600, 500)}, "1100 hidden neurons (600 + 500): Xylo Audio 2 has 1000 hidden neurons"),
    ({}, {"act": 3}, "12 readout neurons (actions 3 x decoder population 4): Xylo Audio 2 has 8 readout neurons"),
    ({"current_decay": 0.6}, {}, "current decay 0.6 is not a shift decay: Xylo keeps 1 - 2^-d"),
    ({"voltage_decay": 0.9}, {}, "voltage decay 0.9 is not a shift decay"),
    ({"coding": "pop"}, {}, "coding pop does not map onto Xylo: its inputs are event counts per channel"),
    ({"threshold": 1e5}, {}, "outside Xylo's weight range (int8 weights, int16 thresholds and biases)"),
])
def test_an_actor_that_does_not_fit_is_refused_in_one_line(changes, spec_kw, needle):
    spec = small_spec("popsan", **spec_kw)
    spec = dataclasses.replace(spec, config=spec.config.replace(**changes))
    with pytest.raises(LisanError) as exc:
        map_actor(spec)
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_lateral_weights_on_the_output_population_are_refused():
    spec = small_spec("lisan")
    out = spec.layers[-1]
    spec = dataclasses.replace(spec, layers=(*spec.layers[:-1], dataclasses.replace(out, lateral=np.zeros((8, 8)))))
    with pytest.raises(LisanError, match="readout neurons have no recurrent synapses"):
        map_actor(spec)


def test_a_xylo_netlist_reads_back_and_checks_clean(tmp_path):
    netlist = build_xylo_netlist(small_spec("lisan"), 8, PROV)
    doc = save_netlist(netlist, tmp_path / "a.xylo.netlist.json")
    assert doc["fixed_point"]["profile"] == "xylo-v2" and document_problems(doc) == []
    back = Netlist.from_dict(json.loads((tmp_path / "a.xylo.netlist.json").read_text()))
    assert back.is_xylo and back.to_dict() == doc
    obs = np.random.default_rng(0).normal(0, 1.5, (50, 4)).astype(np.float32)
    assert np.array_equal(Engine(back).run(obs).action_int, Engine(netlist).run(obs).action_int)
    bad = json.loads(json.dumps(doc))
    bad["layers"][1]["weight_shift"] = (bad["layers"][1]["weight_shift"] + 1) % 9  # not the recurrent stage's
    assert any("one recurrent weight shift" in p for p in document_problems(bad))
    bad["fixed_point"]["profile"] = "loihi"
    assert document_problems(bad) == ["netlist arithmetic profile must be one of lisan-int32, xylo-v2, not 'loihi'"]


def test_a_lisan_int32_netlist_names_no_profile():
    doc = build_netlist(small_spec("lisan"), 8, PROV).to_dict()
    assert "profile" not in doc["fixed_point"]  # its documents, and so their hashes, are those of before


def test_each_backend_refuses_the_other_profile(tmp_path, monkeypatch):
    xylo = build_xylo_netlist(small_spec("popsan"), 8, PROV)
    int32 = build_netlist(small_spec("popsan"), 8, PROV)
    for backend in ("onnx", "c"):
        with pytest.raises(LisanError, match=f"the {backend} backend runs netlists of profile lisan-int32; this one "
                                             "is of profile xylo-v2"):
            make_backend(backend, xylo, "sha256:x", tmp_path / "a.netlist.json")
    with pytest.raises(LisanError, match="runs netlists of profile xylo-v2 .*this one is of profile lisan-int32"):
        make_backend("xylosim", int32, "sha256:x", tmp_path / "a.netlist.json")
    real_import = builtins.__import__

    def no_xylosim(name, *args, **kw):
        if name.startswith("xylosim"):
            raise ImportError(name)
        return real_import(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", no_xylosim)
    with pytest.raises(LisanError, match=r"the xylosim backend needs xylosim 0.1.3 \(pip install xylosim==0.1.3"):
        make_backend("xylosim", xylo, "sha256:x", tmp_path / "a.netlist.json")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A chip-sized popsan checkpoint (11 observations x 1 field, 32 + 24 hidden, 3 actions x 2) exported
    for the xylo target, and a lisan one whose output population has lateral weights."""
    torch = pytest.importorskip("torch")
    from lisan_deploy.config import preset_config
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic

    d = tmp_path_factory.mktemp("xylo")
    for preset in ("popsan", "lisan"):
        torch.manual_seed(0)
        actor = build_actor(preset_config(preset, obs_dim=11, act_dim=3, hidden=(32, 24), encoder_pop=1,
                                          decoder_pop=2))
        actor.obs_norm.update(np.random.default_rng(0).normal(0, 1, (100, 11)))
        save_torch_atomic(actor_checkpoint(actor, "Hopper-v5", step=1, seed=0), d / f"{preset}.pt")
    np.save(d / "obs.npy", np.random.default_rng(1).normal(0, 1, (64, 11)).astype(np.float32))
    code = run_main("lisan-export", export_main, [str(d / "popsan.pt"), "--target", "xylo", "--calibration-obs",
                                                  str(d / "obs.npy"), "--quiet"])
    assert code == 0
    return d


def test_export_writes_the_netlist_and_the_xylosim_configuration(exported):
    from lisan_deploy.netlist import load_netlist
    from lisan_deploy.runtime.xylo_backend import xylo_specification

    netlist = load_netlist(exported / "popsan.xylo.netlist.json")
    config = json.loads((exported / "popsan.xylo.json").read_text())
    h1, h2, out = netlist.layers
    w_in, w_rec, w_out = (np.array(config[k]) for k in ("weights_in", "weights_rec", "weights_out"))
    assert w_in.shape == (11, 56, 2) and w_rec.shape == (56, 56, 2) and w_out.shape == (56, 6)
    assert np.array_equal(w_in[:, :32, 0], h1.weights.T) and not w_in[:, 32:].any() and not w_in[:, :, 1].any()
    assert np.array_equal(w_rec[:32, 32:, 0], h2.weights.T) and not w_rec[:, :32].any()
    assert np.array_equal(w_out[32:], out.weights.T) and not w_out[:32].any()
    assert config["threshold"] == [*h1.threshold.tolist(), *h2.threshold.tolist()]
    assert config["readout_window"] == [2, 7] and config["steps"] == 7
    assert config["netlist_content_hash"] == json.loads((exported / "popsan.xylo.netlist.json").read_text())[
        "content_hash"]
    spec = xylo_specification(netlist)
    assert all(config[k] == (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in spec.items())


def test_export_refuses_in_one_line_and_writes_nothing(exported, capsys):
    for ckpt, needle in ((exported / "lisan.pt", "the output population has lateral weights"),
                         ("examples/hopper-lisan/actor.pt", "110 input channels (observation 11 x encoder population "
                                                            "10): Xylo Audio 2 has 16 input channels")):
        code = run_main("lisan-export", export_main, [str(ckpt), "--target", "xylo", "--out", str(exported / "no")])
        err = capsys.readouterr().err
        assert code == 2 and needle in err and err.count("\n") == 1
    assert not (exported / "no").exists() and not (exported / "lisan.xylo.json").exists()
    code = run_main("lisan-export", export_main, [str(exported / "popsan.pt"), "--target", "xylo", "--quiet"])
    assert code == 2 and "exists" in capsys.readouterr().err  # an earlier export is kept without --force


def test_closed_loop_on_xylosim_logs_like_any_backend(exported, capsys):
    pytest.importorskip("xylosim")
    from lisan_deploy.runtime.mcap_read import read_run_log

    def steps(path):
        return [m for _, m in read_run_log(path).messages["/step"]]

    log = exported / "run.mcap"
    code = run_main("lisan-run", run_cli, [str(exported / "popsan.xylo.netlist.json"), "--backend", "xylosim",
                                           "--max-steps", "15", "--log", str(log), "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["backend"] == "xylosim" and report["episodes"][0]["length"] >= 1
    run = read_run_log(log)
    assert run.run_metadata["backend"] == "xylosim" and len(steps(log)) == report["episodes"][0]["length"]
    layers = run.messages["/spikes"][0][1]["layers"]
    assert [(x["name"], x["timesteps"]) for x in layers] == [("encoder", 5), ("hidden1", 7), ("hidden2", 7),
                                                             ("output", 7)]
    numpy_log = exported / "run-numpy.mcap"
    assert run_main("lisan-run", run_cli, [str(exported / "popsan.xylo.netlist.json"), "--max-steps", "15",
                                           "--log", str(numpy_log), "--quiet"]) == 0
    assert [s["action_int"] for s in steps(numpy_log)] == [s["action_int"] for s in steps(log)]


def test_verify_aligns_each_block_by_its_delay_against_the_float_actor(exported):
    """lisan-verify on a xylo-v2 log: block k's logged steps k .. k + T against the float layer's T, the
    same agreement (exactly) as the export's own alignment (xylo_fidelity) on the logged observations."""
    from lisan_deploy.exporters.verify import verify_run
    from lisan_deploy.exporters.xylo import xylo_fidelity
    from lisan_deploy.netlist import load_netlist
    from lisan_deploy.runtime.mcap_read import read_run_log
    from lisan_deploy.training.checkpoint import load_actor

    log = exported / "verify.mcap"
    netlist_path = exported / "popsan.xylo.netlist.json"
    assert run_main("lisan-run", run_cli, [str(netlist_path), "--max-steps", "12", "--log", str(log),
                                           "--quiet"]) == 0
    out, replay, _ = verify_run(read_run_log(log), exported / "popsan.pt")
    actor, _ = load_actor(exported / "popsan.pt")
    expected = xylo_fidelity(actor.eval(), Engine(load_netlist(netlist_path)), replay["obs"])
    # the same count of agreeing (step, neuron) cells: one cell is 1 / (12 x 5 x N) >> 1e-12 of agreement
    assert [r["agreement"] for r in out["layers"]] == pytest.approx([r["agreement"] for r in expected["layers"]],
                                                                    rel=0, abs=1e-12)
    assert min(r["agreement"] for r in out["layers"]) < 1  # the float actor is not the chip's arithmetic
    assert [len(r["agreement_per_timestep"]) for r in out["layers"]] == [5, 5, 5]
    assert out["action_error_max"] == pytest.approx(expected["action_error_max"], abs=1e-6)


def test_the_fidelity_benchmark_on_xylosim_is_the_engines_episode_for_episode(exported):
    """benchmarks/fidelity.py --xylo: the same returns, episode for episode, whether xylosim or the numpy
    engine runs the xylo-v2 actor (they are bit-exact), and the same aligned open-loop agreement."""
    pytest.importorskip("xylosim")
    import subprocess
    import sys

    out = {}
    for backend in ("numpy", "xylosim"):
        path = exported / f"fidelity-{backend}.json"
        res = subprocess.run([sys.executable, "benchmarks/fidelity.py", "--checkpoint", str(exported / "popsan.pt"),
                              "--bits", "--xylo", "--episodes", "3", "--max-steps", "40", "--backend", backend,
                              "--json", str(path)], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        out[backend] = json.loads(path.read_text())["rows"]
    (numpy_row,), (xylosim_row,) = out["numpy"], out["xylosim"]
    assert xylosim_row["label"] == numpy_row["label"] + " (xylosim)"
    assert xylosim_row["returns"] == numpy_row["returns"] and len(numpy_row["returns"]) == 3
    assert xylosim_row["layers"] == numpy_row["layers"]


def test_run_refuses_the_other_profile_and_writes_nothing(exported, capsys, tmp_path):
    netlist = build_netlist(small_spec("popsan", obs=11, pop=2, act=3), 8, PROV)
    path = tmp_path / "a.int8.netlist.json"
    save_netlist(netlist, path)
    code = run_main("lisan-run", run_cli, [str(path), "--backend", "xylosim", "--log", str(tmp_path / "r.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and "profile xylo-v2" in err and err.count("\n") == 1 and not (tmp_path / "r.mcap").exists()
    code = run_main("lisan-run", run_cli, [str(exported / "popsan.xylo.netlist.json"), "--backend", "c",
                                           "--log", str(tmp_path / "c.mcap")])
    err = capsys.readouterr().err
    assert code == 2 and "the c backend runs netlists of profile lisan-int32" in err
    assert not (tmp_path / "c.mcap").exists()
