"""`lisan-netlist check|rehash`, the supported edit path for a netlist, and the loader's semantic checks:
an encoder threshold no stimulation reaches, a removed layer, a fan-in that does not chain, weights and
thresholds outside their ranges are each one line of `check` (exit 1) and refused by every loader."""

import json

import numpy as np
import pytest

from _lisan_run_common import assert_one_line_error, exported, run, run_all
from lisan_deploy.arrays import decode_array, encode_array
from lisan_deploy.netlist import content_hash


def write(path, doc, rehash=False):
    if rehash:  # what a user did by hand before this tool: the hash no longer tells the edit apart
        doc = dict(doc, content_hash=content_hash(doc))
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    ex = exported(tmp_path_factory)
    return ex, json.loads(ex.netlist.read_text()), tmp_path_factory.mktemp("netlist_cli")


def edited(doc, **changes):
    doc = json.loads(json.dumps(doc))
    for key, fn in changes.items():
        fn(doc)
    return doc


def high_encoder_threshold(doc):
    doc["encoder"]["threshold"] = 1_000_000_000


def remove_hidden2(doc):
    del doc["layers"][1]  # hidden1 (32) -> output (fan-in 32): the shapes still chain


def bad_weights_and_fan_in(doc):
    layer = doc["layers"][1]
    w = decode_array(layer["weights"], "w").copy()
    w[0, 0] = -128  # outside the 8-bit symmetric range +-127
    layer["weights"] = encode_array(w)
    out = doc["layers"][2]
    w2 = decode_array(out["weights"], "w")[:, :31].copy()  # output takes 31 inputs, hidden2 has 32
    out["weights"], out["fan_in"] = encode_array(np.ascontiguousarray(w2)), 31
    high_encoder_threshold(doc)


def threshold_above_state(doc):
    th = decode_array(doc["layers"][1]["threshold"], "t").copy()
    th[:2] = 1 << 20  # above the 20-bit state: those neurons could never fire
    doc["layers"][1]["threshold"] = encode_array(th)


@pytest.fixture(scope="module")
def results(base):
    ex, doc, d = base
    files = {
        "sound": ex.netlist,
        "encoder": write(d / "encoder.netlist.json", edited(doc, e=high_encoder_threshold), rehash=True),
        "removed": write(d / "removed.netlist.json", edited(doc, e=remove_hidden2), rehash=True),
        "several": write(d / "several.netlist.json", edited(doc, e=bad_weights_and_fan_in), rehash=True),
        "threshold": write(d / "threshold.netlist.json", edited(doc, e=threshold_above_state), rehash=True),
    }
    cases = {f"check {k}": ("lisan-netlist", "check", v) for k, v in files.items()}
    for k in ("encoder", "removed", "several", "threshold"):
        cases[f"run {k}"] = ("lisan-run", files[k], "--max-steps", 5, "--no-log", "--quiet")
    return files, run_all(cases, cwd=d)


def problem_lines(res, path):
    assert res.returncode == 1 and "Traceback" not in res.stderr, (res.returncode, res.stderr)
    lines = res.stdout.splitlines()
    assert lines and all(line.startswith(f"{path}: ") for line in lines), res.stdout
    return lines


def test_a_sound_netlist_checks_ok(results):
    files, res = results
    r = res["check sound"]
    assert r.returncode == 0 and r.stdout.startswith(f"{files['sound']}: ok (sha256:"), (r.stdout, r.stderr)


def test_an_unreachable_encoder_threshold(results):
    files, res = results
    lines = problem_lines(res["check encoder"], files["encoder"])
    assert len(lines) == 1 and "encoder threshold 1000000000 is never crossed" in lines[0], lines
    assert_one_line_error(res["run encoder"], "lisan-run", "never crossed", "no input spike")


def test_a_removed_layer(results):
    files, res = results
    lines = problem_lines(res["check removed"], files["removed"])
    assert len(lines) == 2, lines  # bounds and stats both describe three layers
    assert all("has layers hidden1, output but its" in line and "hidden1, hidden2, output" in line for line in lines)
    assert_one_line_error(res["run removed"], "lisan-run", "removed", "lisan-netlist check")


def test_every_problem_is_its_own_line(results):
    files, res = results
    lines = problem_lines(res["check several"], files["several"])
    text = "\n".join(lines)
    assert len(lines) == 3, lines
    assert "layer hidden2: weights exceed 8-bit range +-127 (largest 128)" in text
    assert "encoder threshold 1000000000 is never crossed" in text
    assert "layer output takes 31 inputs but receives 32 (from layer hidden2)" in text
    assert_one_line_error(res["run several"], "lisan-run", "2 more problem(s)", "lisan-netlist check")


def test_an_intended_edit_is_accepted_by_rehash(base):
    ex, doc, d = base
    work = d / "rehash"
    work.mkdir()

    def bias_edit(doc):
        b = decode_array(doc["layers"][0]["bias"], "b").copy()
        b[0] += 1
        doc["layers"][0]["bias"] = encode_array(b)

    path = write(work / "edit.netlist.json", edited(doc, e=bias_edit))
    before = path.read_bytes()
    res = run_all({"check": ("lisan-netlist", "check", path),
                   "in place unasked": ("lisan-netlist", "rehash", path),
                   "run": ("lisan-run", path, "--max-steps", 5, "--no-log", "--quiet")}, cwd=work)
    lines = problem_lines(res["check"], path)
    assert len(lines) == 1 and "content hash" in lines[0] and "lisan-netlist rehash" in lines[0], lines
    assert_one_line_error(res["in place unasked"], "lisan-netlist", "exists", "--force")
    assert_one_line_error(res["run"], "lisan-run", "content hash does not match")
    assert path.read_bytes() == before

    out = work / "accepted.netlist.json"
    made = run("lisan-netlist", "rehash", path, "--out", out, cwd=work)
    assert made.returncode == 0 and f"{out}: content hash sha256:" in made.stdout, made.stderr
    assert path.read_bytes() == before  # the input is left as it was
    again = run("lisan-netlist", "rehash", path, "--out", out, cwd=work)
    assert_one_line_error(again, "lisan-netlist", str(out), "exists", "--force")
    forced = run("lisan-netlist", "rehash", path, "--force", cwd=work)
    assert forced.returncode == 0, forced.stderr
    assert path.read_bytes() == out.read_bytes()
    assert not [p for p in work.iterdir() if p.name.startswith(".") or p.suffix == ".tmp"]  # atomic: no leftovers
    checked = run_all({"check": ("lisan-netlist", "check", path),
                       "run": ("lisan-run", path, "--env", "hopper", "--max-steps", 5, "--no-log", "--json")}, cwd=work)
    assert checked["check"].returncode == 0 and ": ok (" in checked["check"].stdout, checked["check"].stdout
    assert checked["run"].returncode == 0, checked["run"].stderr
    assert json.loads(checked["run"].stdout)["netlist_content_hash"] == json.loads(path.read_text())["content_hash"]


def test_rehash_refuses_a_broken_netlist(base):
    ex, doc, d = base
    path = write(d / "broken.netlist.json", edited(doc, e=high_encoder_threshold))
    before = path.read_bytes()
    res = run("lisan-netlist", "rehash", path, "--force", cwd=d)
    assert_one_line_error(res, "lisan-netlist", "not a sound netlist", "never crossed")
    assert path.read_bytes() == before


def test_a_threshold_outside_the_state_width(results):
    files, res = results
    lines = problem_lines(res["check threshold"], files["threshold"])
    assert len(lines) == 1 and "layer hidden2: bias and threshold must fit the state width" in lines[0], lines
    assert_one_line_error(res["run threshold"], "lisan-run", "layer hidden2", "state width")
