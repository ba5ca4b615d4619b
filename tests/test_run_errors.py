"""`lisan-run` on bad input: a one-line error on stderr, no traceback, a non-zero exit, and no log written."""

import json

import pytest

from _lisan_run_common import assert_one_line_error, exported, perturbed_onnx, run_all


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    ex = exported(tmp_path_factory)
    _, other_onnx = perturbed_onnx(tmp_path_factory)
    d = tmp_path_factory.mktemp("run_errors")
    (d / "broken.netlist.json").write_text('{"format": "lisan-netlist", "version": 1, ')
    (d / "other.netlist.json").write_text(json.dumps({"format": "something-else"}))
    doc = json.loads(ex.netlist.read_text())
    doc["provenance"]["train_step"] = 12345  # edited after export: the content hash no longer matches
    (d / "edited.netlist.json").write_text(json.dumps(doc))
    cases = {
        "env sizes differ": (ex.netlist, "--env", "halfcheetah"),
        "missing netlist": (d / "nope.netlist.json",),
        "invalid JSON": (d / "broken.netlist.json",),
        "not a netlist": (d / "other.netlist.json",),
        "edited netlist": (d / "edited.netlist.json",),
        "missing ONNX": (ex.netlist, "--backend", "onnx", "--onnx", d / "nope.onnx"),
        "ONNX of another netlist": (ex.netlist, "--backend", "onnx", "--onnx", other_onnx),
        "unknown env": (ex.netlist, "--env", "nosuchenv"),
    }
    res = run_all({name: ("lisan-run", *args, "--episodes", 1, "--max-steps", 5, "--log", d / f"{i}.mcap")
                   for i, (name, args) in enumerate(cases.items())}, cwd=d)
    return d, list(cases), res


EXPECTED = {
    "env sizes differ": ("maps 11 observations to 3 actions", "HalfCheetah-v5 has 17 and 6"),
    "missing netlist": ("netlist not found", "nope.netlist.json"),
    "invalid JSON": ("broken.netlist.json", "not a JSON document"),
    "not a netlist": ("not a lisan-netlist document",),
    "edited netlist": ("content hash does not match",),
    "missing ONNX": ("integer ONNX model not found: ", "nope.onnx (export it beside the netlist, or name the file it "
                     "is in): lisan-export --int8 writes it, --onnx names it"),
    "ONNX of another netlist": ("was not exported from this netlist",),
    "unknown env": ("unknown environment 'nosuchenv'",),
}


@pytest.mark.parametrize("case", list(EXPECTED))
def test_bad_input_is_a_one_line_error(results, case):
    d, names, res = results
    assert_one_line_error(res[case], "lisan-run", *EXPECTED[case])
    assert res[case].returncode == 2
    assert not (d / f"{names.index(case)}.mcap").exists()  # nothing half-written
