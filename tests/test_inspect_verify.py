"""`lisan-verify` against a model that matches the netlist exactly (the integer ONNX of lisan-export), against
deliberately perturbed models, against the float checkpoint; and the one-line errors of `lisan-inspect` and
`lisan-verify` on files that are not a usable lisan-run log.

Expected agreements come from an independent computation: the numpy engine of the perturbed netlist, or
exporters.fidelity.open_loop_fidelity of the float actor, on the logged observations.
"""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from _lisan_run_common import assert_one_line_error, copy_log, logged_runs, perturbed_onnx, run_all
from lisan_deploy.exporters.fidelity import open_loop_fidelity
from lisan_deploy.cli import run_main
from lisan_deploy.netlist import load_netlist
from mcap.writer import Writer
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.runtime.mcap_read import read_run_log
from lisan_deploy.training.checkpoint import load_actor, save_torch_atomic


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


def logged(log_path):
    log = read_run_log(log_path)
    obs = np.asarray([m["obs"] for m in log.topic("/step")], np.float32)
    return log, obs


@pytest.fixture(scope="module")
def verified(runs, tmp_path_factory):
    """Every lisan-verify run of this file at once."""
    ex = runs.ex
    perturbed, bad_onnx = perturbed_onnx(tmp_path_factory)
    ckpt = torch.load(ex.ckpt, weights_only=True)
    ckpt["state_dict"]["layers.0.ff.weight"] = -ckpt["state_dict"]["layers.0.ff.weight"]
    bad_ckpt = ex.dir / "perturbed.pt"
    save_torch_atomic(ckpt, bad_ckpt)
    log = runs.numpy
    cases = {
        "exact": ("lisan-verify", log, "--against", ex.onnx, "--json", "--min-spike-agreement", 1.0,
                  "--max-action-error", 0.0),
        "perturbed onnx": ("lisan-verify", log, "--against", bad_onnx, "--json", "--min-spike-agreement", 0.999),
        "perturbed ckpt any": ("lisan-verify", log, "--against", bad_ckpt, "--any-checkpoint", "--json"),
        "checkpoint": ("lisan-verify", log, "--against", ex.ckpt, "--closed-loop", "--plot", ex.dir / "verify.png",
                       "--json"),
    }
    res = run_all(cases, cwd=ex.dir)
    return dict(res=res, perturbed=perturbed, bad_ckpt=bad_ckpt, bad_onnx=bad_onnx, plot=ex.dir / "verify.png")


def well_formed(report, steps, netlist):
    names = [layer.name for layer in netlist.layers]
    assert report["steps"] == steps and report["complete_log"] is True
    assert [r["layer"] for r in report["layers"]] == names
    for r in report["layers"]:
        assert 0.0 <= r["agreement"] <= 1.0 and len(r["agreement_per_timestep"]) == netlist.timesteps
        assert r["agreement"] == pytest.approx(np.mean(r["agreement_per_timestep"]), abs=1e-6)
        assert 0.0 <= r["rate_int"] <= 1.0 and 0.0 <= r["rate_float"] <= 1.0
    assert 0.0 <= report["action_error_mean"] <= report["action_error_max"]


def test_exact_model_agrees_fully(runs, verified):
    res = verified["res"]["exact"]
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    netlist = load_netlist(runs.ex.netlist)
    steps = sum(e["length"] for e in runs.report["episodes"])
    well_formed(report, steps, netlist)
    assert report["netlist_content_hash"] == runs.report["netlist_content_hash"]
    for r in report["layers"]:
        assert r["agreement"] == 1.0 and r["agreement_per_timestep"] == [1.0] * netlist.timesteps
        assert r["rate_int"] == r["rate_float"]
    assert report["action_error_mean"] == 0.0 and report["action_error_max"] == 0.0
    assert report["failures"] == []


def test_perturbed_onnx_is_detected(runs, verified, capsys):
    res = verified["res"]["perturbed onnx"]
    assert res.returncode == 1, res.stderr
    report = json.loads(res.stdout)
    log, obs = logged(runs.numpy)
    well_formed(report, len(obs), verified["perturbed"])
    # Independent: the perturbed netlist's engine against the logged rasters, layer by layer.
    from lisan_deploy.runtime.raster import unpack_layer

    mine = Engine(verified["perturbed"]).run(obs)
    for r, layer, spikes in zip(report["layers"], verified["perturbed"].layers, mine.spikes):
        logged_raster = np.stack([unpack_layer({e["name"]: e for e in m["layers"]}[layer.name])
                                  for m in log.topic("/spikes")], axis=1)
        assert r["agreement"] == pytest.approx(float((spikes == logged_raster).mean()), abs=1e-9)
    assert report["layers"][0]["agreement"] < 1.0
    assert report["action_error_max"] > 0
    assert len(report["failures"]) == 1 and "0.999" in report["failures"][0]
    text = call(capsys, "lisan-verify", [runs.numpy, "--against", verified["bad_onnx"], "--min-spike-agreement", 0.999])
    assert text.returncode == 1 and "FAIL: spike agreement" in text.stdout and "Traceback" not in text.stderr


def agreement_as_computed_independently(report, runs, checkpoint):
    """The report is well formed and its per-layer agreement equals open_loop_fidelity on the logged
    observations; returns the checkpoint's actor."""
    netlist = load_netlist(runs.ex.netlist)
    _, obs = logged(runs.numpy)
    well_formed(report, len(obs), netlist)
    actor, _ = load_actor(checkpoint)
    expected = open_loop_fidelity(actor, Engine(netlist), obs)
    for r, e in zip(report["layers"], expected["layers"]):
        assert r["agreement"] == pytest.approx(e["agreement"], abs=1e-9)
    return actor


def test_perturbed_checkpoint_is_refused_then_compared(runs, verified, capsys):
    refused = call(capsys, "lisan-verify", [runs.numpy, "--against", verified["bad_ckpt"]])
    assert_one_line_error(refused, "lisan-verify", "is not the checkpoint", "--any-checkpoint")
    res = verified["res"]["perturbed ckpt any"]
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    agreement_as_computed_independently(report, runs, verified["bad_ckpt"])
    assert min(r["agreement"] for r in report["layers"]) < 1.0
    assert report["layers"][0]["agreement"] < 0.99


def float_return(actor, seed, max_steps):
    env = gym.make("Hopper-v5")
    obs, _ = env.reset(seed=seed)
    total = 0.0
    for _ in range(max_steps):
        with torch.no_grad():
            action = actor.trace(torch.as_tensor(obs[None], dtype=torch.float32))["action"].numpy()[0]
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        if terminated or truncated:
            break
    env.close()
    return total


def test_true_checkpoint_closed_loop_and_plot(runs, verified, capsys):
    res = verified["res"]["checkpoint"]
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    actor = agreement_as_computed_independently(report, runs, runs.ex.ckpt)
    assert all(r["agreement"] > 0.8 for r in report["layers"])
    loop = report["closed_loop"]
    assert [c["seed"] for c in loop] == [0, 1]
    assert [c["logged_return"] for c in loop] == [e["return"] for e in runs.report["episodes"]]
    for c in loop:
        assert c["float_return"] == pytest.approx(float_return(actor, c["seed"], 60), rel=1e-9)
    png = verified["plot"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    import matplotlib.image

    assert matplotlib.image.imread(verified["plot"]).ndim == 3
    text = call(capsys, "lisan-verify", [runs.numpy, "--against", runs.ex.ckpt])
    assert text.returncode == 0 and "hidden1" in text.stdout and "action error" in text.stdout


# -- bad input ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bad(runs, tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_logs")
    src = runs.numpy
    (d / "empty.mcap").write_bytes(b"")
    (d / "head.mcap").write_bytes(src.read_bytes()[:1000])
    with open(d / "foreign.mcap", "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="another-tool")
        sid = w.register_schema("Foo", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/foo", "json", sid)
        for i in range(3):
            w.add_message(cid, i, b'{"x": 1}', i)
        w.finish()
    copy_log(src, d / "no_attachment.mcap", attachment=False)
    copy_log(src, d / "wrong_hash.mcap", metadata_changes={"netlist_content_hash": "sha256:" + "0" * 64})
    doc = json.loads(runs.ex.netlist.read_bytes())
    doc["provenance"]["env_id"] = "Walker2d-v5"  # edited after export: its own hash no longer matches
    copy_log(src, d / "edited_attachment.mcap", attachment_data=json.dumps(doc).encode())
    copy_log(src, d / "list_attachment.mcap", attachment_data=b"[1, 2, 3]")
    copy = d / "copy_of_good.mcap"  # the copy itself must be a good log: the cases differ in one thing only
    copy_log(src, copy)
    import torch as _torch

    from lisan_deploy.config import preset_config
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint

    _torch.manual_seed(1)
    other = build_actor(preset_config("lisan", obs_dim=11, act_dim=3, act_limit=1.0, hidden=(16, 16)))
    save_torch_atomic(actor_checkpoint(other, "Hopper-v5", 0, 0), d / "other_sizes.pt")
    return d


BAD_LOGS = {
    "missing file": ("missing.mcap", "not found"),
    "empty file": ("empty.mcap", "empty file"),
    "no complete chunk": ("head.mcap", "TRUNCATED inside its first chunk"),  # lisan-inspect: a report, exit 1
    "not MCAP": ("NETLIST", "not an MCAP file"),
    "another tool's MCAP": ("foreign.mcap", "not a lisan-run log"),
    "no netlist attachment": ("no_attachment.mcap", "no netlist attachment"),
    "metadata hash differs": ("wrong_hash.mcap", "metadata names netlist sha256:000"),
    "attachment edited": ("edited_attachment.mcap", "content hash does not match its content"),
    "attachment not an object": ("list_attachment.mcap", "not a JSON object"),
}


def _path(bad, runs, name):
    return runs.ex.netlist if name == "NETLIST" else bad / name


def call(capsys, prog, argv):
    from lisan_deploy.cli import verify
    from lisan_deploy.cli import inspect as inspect_cli

    main = {"lisan-inspect": inspect_cli.main, "lisan-verify": verify.main}[prog]
    capsys.readouterr()
    code = run_main(prog, main, [str(a) for a in argv])
    out, err = capsys.readouterr()
    from types import SimpleNamespace

    return SimpleNamespace(returncode=code, stdout=out, stderr=err)


def test_copy_of_a_good_log_is_accepted(bad, runs, capsys):
    res = call(capsys, "lisan-inspect", [bad / "copy_of_good.mcap"])
    assert res.returncode == 0, res.stderr
    res = call(capsys, "lisan-verify", [bad / "copy_of_good.mcap", "--against", runs.ex.onnx,
                                        "--min-spike-agreement", 1])
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("prog", ["lisan-inspect", "lisan-verify"])
@pytest.mark.parametrize("case", list(BAD_LOGS))
def test_bad_log_is_a_one_line_error(bad, runs, capsys, prog, case):
    name, fragment = BAD_LOGS[case]
    if prog == "lisan-inspect" and case in ("no complete chunk", "another tool's MCAP"):
        pytest.skip("lisan-inspect reports on it (tests/test_truncated_logs.py, test_bad_logs_as_subprocesses)")
    argv = [_path(bad, runs, name)] + (["--against", runs.ex.ckpt] if prog == "lisan-verify" else [])
    res = call(capsys, prog, argv)
    assert_one_line_error(res, prog, fragment)
    assert res.stdout == ""


def test_bad_logs_as_subprocesses(bad, runs):
    res = run_all({"inspect head": ("lisan-inspect", bad / "head.mcap"),
                   "inspect foreign": ("lisan-inspect", bad / "foreign.mcap", "--json"),
                   "inspect foreign text": ("lisan-inspect", bad / "foreign.mcap"),
                   "inspect foreign topic": ("lisan-inspect", bad / "foreign.mcap", "--topic", "/foo"),
                   "verify no attachment": ("lisan-verify", bad / "no_attachment.mcap", "--against", runs.ex.ckpt),
                   "verify wrong hash": ("lisan-verify", bad / "wrong_hash.mcap", "--against", runs.ex.onnx)},
                  cwd=bad)
    assert res["inspect head"].returncode == 1 and "TRUNCATED" in res["inspect head"].stdout, res["inspect head"].stderr
    foreign = res["inspect foreign"]  # another program's MCAP file: the generic summary
    assert foreign.returncode == 0, foreign.stderr
    summary = json.loads(foreign.stdout)
    assert summary["lisan_run_log"] is False and summary["complete"] is True
    assert summary["profile"] == "ros2" and summary["library"] == "another-tool"
    assert summary["channels"] == [{"topic": "/foo", "messages": 3, "encoding": "json", "schema": "Foo"}]
    assert summary["time_span_s"] == [0.0, 2e-9] and summary["episodes"] == []
    text = res["inspect foreign text"]
    assert text.returncode == 0 and "not a lisan-run log: the generic summary" in text.stdout, text.stderr
    assert "/foo" in text.stdout and "3 messages" in text.stdout and "schema Foo (json)" in text.stdout
    topic = res["inspect foreign topic"]
    assert topic.returncode == 0 and [json.loads(line)["message"] for line in topic.stdout.splitlines()] == \
        [{"x": 1}] * 3
    assert_one_line_error(res["verify no attachment"], "lisan-verify", "no netlist attachment")
    assert_one_line_error(res["verify wrong hash"], "lisan-verify", "metadata names netlist")


def test_verify_rejects_a_checkpoint_of_other_sizes(bad, runs, capsys):
    other = bad / "other_sizes.pt"
    res = call(capsys, "lisan-verify", [runs.numpy, "--against", other])
    assert_one_line_error(res, "lisan-verify", "is not the checkpoint")
    res = call(capsys, "lisan-verify", [runs.numpy, "--against", other, "--any-checkpoint"])
    line = assert_one_line_error(res, "lisan-verify", "does not match the log's netlist")
    assert "[16, 16, 30]" in line and "[32, 32, 30]" in line


def test_verify_rejects_a_missing_or_unreadable_model(bad, runs, capsys):
    res = call(capsys, "lisan-verify", [runs.numpy, "--against", bad / "nope.pt"])
    assert_one_line_error(res, "lisan-verify", "float model not found")
    (bad / "garbage.onnx").write_bytes(b"not a model at all")
    res = call(capsys, "lisan-verify", [runs.numpy, "--against", bad / "garbage.onnx"])
    assert_one_line_error(res, "lisan-verify", "not a loadable ONNX model")
