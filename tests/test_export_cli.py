"""`lisan-export` as a user runs it: a subprocess per invocation; outputs that load; one-line errors.

The interpreters start together (a module fixture) so that their torch imports overlap on a small machine.
"""

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from lisan_deploy.config import preset_config
from lisan_deploy.netlist import load_netlist
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic

ROOT = Path(__file__).resolve().parents[1]


def small_actor(preset="lisan"):
    torch.manual_seed(0)
    actor = build_actor(preset_config(preset, obs_dim=11, act_dim=3, hidden=(32, 24)))
    actor.obs_norm.update(np.random.default_rng(0).normal(0, 1, (100, 11)))
    return actor


def start(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "lisan_deploy.cli.export", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("export")
    ckpt = d / "hopper.pt"
    save_torch_atomic(actor_checkpoint(small_actor(), "Hopper-v5", step=500, seed=3), ckpt)
    save_torch_atomic(actor_checkpoint(small_actor("dan"), "Hopper-v5", step=1, seed=0), d / "dan.pt")
    (d / "corrupt.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    torch.save(small_actor().state_dict(), d / "plain.pt")
    for folder, name in (("tmpx", "hopper.int8.netlist.json"), ("tmpfx", "hopper.float.onnx"),
                         ("tmpforce", "hopper.int8.netlist.json")):
        (d / folder).mkdir()
        (d / folder / name).write_text("edited by hand")
    cases = {
        "int8": ("--int8", "--calibration-episodes", 1, "--max-steps", 50, "--out-dir", "tmp", ckpt),
        "float": ("--out-dir", "tmpf", ckpt),
        "exists int8": ("--int8", "--calibration-episodes", 1, "--max-steps", 50, "--out-dir", "tmpx", ckpt),
        "exists float": ("--out-dir", "tmpfx", ckpt),
        "exists forced": ("--int8", "--force", "--calibration-episodes", 1, "--max-steps", 50, "--out-dir", "tmpforce",
                          ckpt),
        "missing file": ("--int8", d / "nope.pt"),
        "corrupt checkpoint": ("--int8", d / "corrupt.pt"),
        "plain state dict": ("--int8", d / "plain.pt"),
        "dan preset": ("--int8", d / "dan.pt"),
        "dan nir": ("--nir", d / "dan.pt"),
        "dan float": ("--out-dir", "tmpdan", ROOT / "examples" / "hopper-dan" / "actor.pt"),
        "bits 9": ("--bits", 9, ckpt),
        "bits 1 missing checkpoint": ("--bits", 1, d / "nope.pt"),
        "int8 and bits 4": ("--int8", "--bits", 4, ckpt),
    }
    procs = {name: start(*args, cwd=d) for name, args in cases.items()}
    results, deadline = {}, time.monotonic() + 240
    for name, p in procs.items():
        out, err = p.communicate(timeout=max(1, deadline - time.monotonic()))
        results[name] = subprocess.CompletedProcess(p.args, p.returncode, out, err)
    return d, results


def test_int8_export_writes_a_netlist_and_onnx_that_load(runs):
    d, results = runs
    proc = results["int8"]
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    net_path, onnx_path = d / "tmp" / "hopper.int8.netlist.json", d / "tmp" / "hopper.int8.onnx"
    assert proc.stdout.splitlines()[-2:] == [str(Path("tmp") / "hopper.int8.netlist.json"),
                                             str(Path("tmp") / "hopper.int8.onnx")]
    assert sorted(os.listdir(d / "tmp")) == ["hopper.int8.netlist.json", "hopper.int8.onnx"]

    net = load_netlist(net_path)
    assert net.weight_bits == 8 and net.obs_dim == 11 and net.act_dim == 3
    assert net.provenance["env_id"] == "Hopper-v5" and net.provenance["preset"] == "lisan"
    assert net.provenance["train_step"] == 500 and len(net.provenance["checkpoint_sha256"]) == 64
    stats = net.stats
    assert 1 <= stats["calibration"]["inferences"] <= 50
    assert [r["stage"] for r in stats["stages"]] == ["encoder", "hidden1", "hidden1.lateral", "hidden2",
                                                     "hidden2.lateral", "output", "output.lateral", "decoder"]
    assert stats["fidelity_on_calibration"]["observations"] == stats["calibration"]["inferences"]

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(1).normal(0, 2, (500, 11)).astype(np.float32)
    names = [o.name for o in sess.get_outputs()]
    got = dict(zip(names, sess.run(None, {"obs": obs})))
    res = Engine(net).run(obs)
    assert np.array_equal(got["action"], res.action) and np.array_equal(got["action_int"], res.action_int)

    # the summary: a header, the stage table with a row per stage, totals, energy, fidelity, bounds
    out = proc.stdout
    header = next(line for line in out.splitlines() if line.startswith("stage"))
    for column in ("neurons", "synapses", "bits", "spikes/inf", "SynOps/inf", "MACs/inf"):
        assert column in header
    rows = {line.split()[0] for line in out.splitlines() if line.split()}
    assert {"encoder", "hidden1", "hidden1.lateral", "hidden2", "output", "decoder", "total"} <= rows
    assert "8-bit weights" in out and "T=5" in out and "Hopper-v5" in out
    assert "energy [horowitz45-int]" in out and "spike agreement with the float actor" in out
    assert "bound analysis: no intermediate can overflow int32" in out


def test_float_export(runs):
    d, results = runs
    proc = results["float"]
    assert proc.returncode == 0, proc.stderr
    path = d / "tmpf" / "hopper.float.onnx"
    assert proc.stdout.strip().endswith("hopper.float.onnx") and path.is_file()
    assert os.listdir(d / "tmpf") == ["hopper.float.onnx"]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(2).normal(0, 2, (200, 11)).astype(np.float32)
    action = dict(zip([o.name for o in sess.get_outputs()], sess.run(None, {"obs": obs})))["action"]
    with torch.no_grad():
        want = small_actor()(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(action, want, atol=1e-4, rtol=0)


def test_an_existing_output_is_replaced_only_with_force(runs):
    """As lisan-run, lisan-netlist rehash and lisan-report: refused before the work, naming the file and the flag."""
    d, results = runs
    for case, folder, name in (("exists int8", "tmpx", "hopper.int8.netlist.json"),
                               ("exists float", "tmpfx", "hopper.float.onnx")):
        proc = results[case]
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert proc.stderr.strip().splitlines() == [
            f"lisan-export: error: {Path(folder) / name} exists: give --force to overwrite it, or another path"]
        assert os.listdir(d / folder) == [name] and (d / folder / name).read_text() == "edited by hand"
    proc = results["exists forced"]
    assert proc.returncode == 0, proc.stderr
    assert sorted(os.listdir(d / "tmpforce")) == ["hopper.int8.netlist.json", "hopper.int8.onnx"]
    assert load_netlist(d / "tmpforce" / "hopper.int8.netlist.json").weight_bits == 8


def test_a_dan_actor_exports_to_float_onnx_that_acts_as_the_torch_actor(runs):
    """The shipped DAN actor, as README and --help promise: `lisan-export examples/hopper-dan/actor.pt`."""
    from lisan_deploy.training.checkpoint import load_actor

    d, results = runs
    proc = results["dan float"]
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    path = d / "tmpdan" / "actor.float.onnx"
    assert proc.stdout.strip() == str(Path("tmpdan") / "actor.float.onnx") and os.listdir(d / "tmpdan") == [path.name]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    assert [o.name for o in sess.get_outputs()] == ["action"]
    actor, _ = load_actor(ROOT / "examples" / "hopper-dan" / "actor.pt")
    mean, std = actor.obs_norm.mean.numpy(), actor.obs_norm.var.sqrt().numpy()
    obs = (mean + std * np.random.default_rng(3).normal(0, 2, (300, 11))).astype(np.float32)  # clipped at times
    (action,) = sess.run(None, {"obs": obs})
    with torch.no_grad():
        want = actor(torch.as_tensor(obs)).numpy()
    assert action.shape == (300, 3) and np.abs(want).max() > 0.5
    np.testing.assert_allclose(action, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("case,needle", [
    ("missing file", "not found"),
    ("corrupt checkpoint", "not a readable checkpoint"),
    ("plain state dict", "not a lisan-deploy actor checkpoint"),
    ("dan preset", "DAN actor (an MLP, no spiking neurons): it has no integer spiking netlist; it exports to "
                   "float ONNX (lisan-export without --int8/--bits/--nir writes its float ONNX model)"),
    ("dan nir", "DAN actor (an MLP, no spiking neurons): it has no NIR graph (NIR here carries spiking layers)"),
    ("int8 and bits 4", "--int8 means --bits 8"),
])
def test_bad_input_gives_one_line(runs, case, needle):
    d, results = runs
    proc = results[case]
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("lisan-export: error: ") and needle in lines[0], lines[0]
    assert proc.stdout == ""
    assert not any(p.suffix in (".json", ".onnx") for p in d.iterdir())


def test_bits_out_of_range_is_refused_by_argparse_before_loading(runs):
    """--bits is checked as it is parsed (one line naming the flag), not after the checkpoint loads:
    a missing checkpoint is not even looked at."""
    d, results = runs
    for case in ("bits 9", "bits 1 missing checkpoint"):
        proc = results[case]
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("lisan-export: error: argument --bits: must lie in 2..8, got ")
        assert "not found" not in proc.stderr and proc.stdout == ""
