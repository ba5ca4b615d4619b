"""Logs cut short (their writer killed): every tool says TRUNCATED and what it recovered.

The cuts are made in a complete log at the offsets its own summary gives (inside the first chunk, inside
the attachment, inside the header, inside the magic): a killed writer leaves exactly such a prefix.
"""

import json

import pytest

from _lisan_run_common import assert_one_line_error, logged_runs, run_all


@pytest.fixture(scope="module")
def cuts(tmp_path_factory):
    from mcap.reader import make_reader

    runs = logged_runs(tmp_path_factory)
    d = tmp_path_factory.mktemp("truncated")
    data = runs.numpy.read_bytes()
    with open(runs.numpy, "rb") as f:
        summary = make_reader(f).get_summary()
    chunk = summary.chunk_indexes[0]
    attachment = summary.attachment_indexes[0]
    offsets = {"first chunk": chunk.chunk_start_offset + chunk.chunk_length // 2,
               "attachment": attachment.offset + attachment.length // 2, "header": 12, "magic": 5,
               "after a chunk": chunk.chunk_start_offset + chunk.chunk_length + 10}
    paths = {}
    for name, offset in offsets.items():
        paths[name] = d / f"cut-in-{name.replace(' ', '-')}.mcap"
        paths[name].write_bytes(data[:offset])
    return runs, d, paths


def test_a_log_cut_inside_its_first_chunk_is_truncated_not_unreadable(cuts):
    runs, d, paths = cuts
    cases = {name: ("lisan-inspect", path) for name, path in paths.items()}
    cases["json"] = ("lisan-inspect", paths["first chunk"], "--json")
    res = run_all(cases, cwd=d)
    for name in paths:
        if name == "after a chunk":
            continue
        r = res[name]
        assert r.returncode == 1, (name, r.returncode, r.stderr)
        assert "Traceback" not in r.stderr and "error" not in r.stderr, r.stderr
        first = r.stdout.splitlines()[0]
        assert first.startswith(f"{paths[name]}: ") and "TRUNCATED" in first, first
    assert "recovered header, metadata lisan-run, metadata versions, attachment netlist.json, no messages" \
        in res["first chunk"].stdout
    assert "channels: none" in res["first chunk"].stdout
    assert "recovered header, metadata lisan-run, metadata versions, no messages" in res["attachment"].stdout
    for name in ("header", "magic"):
        assert "recovered nothing" in res[name].stdout, res[name].stdout
    s = json.loads(res["json"].stdout)
    assert s["complete"] is False and s["problem"] and s["channels"] == [] and s["episodes"] == []
    assert s["attachments"] == ["netlist.json"] and s["metadata"]["lisan-run"]["seed"] == "0"
    assert "attachment netlist.json" in s["recovered"]


def test_tools_that_need_messages_say_the_log_is_truncated(cuts):
    runs, d, paths = cuts
    res = run_all({"verify": ("lisan-verify", paths["first chunk"], "--against", runs.ex.onnx),
                   "energy": ("lisan-energy", runs.ex.netlist, "--log", paths["first chunk"]),
                   "verify header": ("lisan-verify", paths["header"], "--against", runs.ex.onnx)}, cwd=d)
    for name, prog in [("verify", "lisan-verify"), ("energy", "lisan-energy"), ("verify header", "lisan-verify")]:
        line = assert_one_line_error(res[name], prog, "TRUNCATED inside its first chunk", "recovered")
        assert res[name].returncode == 2, line
    assert "attachment netlist.json" in error_line(res["verify"])


def error_line(res):
    return res.stderr.strip().splitlines()[-1]


def test_verify_and_energy_on_a_truncated_log_say_so_and_keep_their_results(cuts):
    runs, d, paths = cuts
    path = paths["after a chunk"]
    res = run_all({"verify": ("lisan-verify", path, "--against", runs.ex.onnx, "--json"),
                   "energy": ("lisan-energy", runs.ex.netlist, "--log", path, "--json"),
                   "energy text": ("lisan-energy", runs.ex.netlist, "--log", path),
                   "verify complete": ("lisan-verify", runs.numpy, "--against", runs.ex.onnx)}, cwd=d)
    steps = sum(e["length"] for e in runs.report["episodes"])
    for name, prog in [("verify", "lisan-verify"), ("energy", "lisan-energy"), ("energy text", "lisan-energy")]:
        r = res[name]
        assert r.returncode == 0, (name, r.stderr)  # documented: the exit code is that of the checks
        lines = [line for line in r.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and lines[0].startswith(f"{prog}: warning: {path} is TRUNCATED"), r.stderr
        assert "messages in 1 complete chunks" in lines[0]
    v = json.loads(res["verify"].stdout)
    assert v["complete_log"] is False and v["steps"] == steps  # every step was in the complete chunk
    assert all(layer["agreement"] == 1.0 for layer in v["layers"])
    e = json.loads(res["energy"].stdout)
    assert e["source"].endswith("(TRUNCATED)") and f"measured on {steps} steps" in e["source"]
    assert "TRUNCATED" not in res["verify complete"].stderr and res["verify complete"].returncode == 0


def test_a_log_cut_inside_its_first_chunk_says_where_it_ends_not_when_it_was_killed(cuts):
    runs, d, paths = cuts
    path = paths["first chunk"]
    res = run_all({"verify": ("lisan-verify", path, "--against", runs.ex.onnx),
                   "energy": ("lisan-energy", runs.ex.netlist, "--log", path)}, cwd=d)
    for prog, r in [("lisan-verify", res["verify"]), ("lisan-energy", res["energy"])]:
        line = assert_one_line_error(r, prog, "TRUNCATED inside its first chunk",
                                     f"ends after {path.stat().st_size} bytes", "no footer", "recovered")
        assert "first seconds" not in line and "killed" not in line, line
