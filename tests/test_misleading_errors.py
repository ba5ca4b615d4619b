"""Errors that say what was actually given: a netlist or random bytes as a checkpoint, a folder, an ONNX model
or a checkpoint as a netlist, a reversed seed range, a missing sweep folder, a missing energy-model file, and a
closed pipe (`lisan-inspect | head`)."""

import fcntl
import os
import subprocess
import sys

import pytest

from _lisan_run_common import MODULES, assert_one_line_error, env_vars, logged_runs, run_all


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    runs = logged_runs(tmp_path_factory)
    ex = runs.ex
    d = tmp_path_factory.mktemp("misleading")
    (d / "a-folder").mkdir()
    (d / "random.pt").write_bytes(bytes(range(128, 256)) * 32)  # no magic number, not text
    cases = {
        "export random bytes": ("lisan-export", d / "random.pt", "--int8", "--out-dir", d / "out"),
        "verify against netlist": ("lisan-verify", runs.numpy, "--against", ex.netlist),
        "run checkpoint": ("lisan-run", ex.ckpt, "--no-log"),
        "energy onnx": ("lisan-energy", ex.onnx),
        "netlist check onnx": ("lisan-netlist", "check", ex.onnx),
        "train seeds reversed": ("lisan-train", "--env", "Pendulum-v1", "--seeds", "1-0", "--out", d / "t"),
        "sweep seeds reversed": ("lisan-sweep", d / "sw", "--env", "Pendulum-v1", "--preset", "dan", "--seeds", "3-1"),
        "report missing": ("lisan-report", d / "no-sweep-here"),
        "export netlist": ("lisan-export", ex.netlist, "--int8", "--out-dir", d / "out"),
        "run folder": ("lisan-run", d / "a-folder", "--no-log"),
        "run onnx": ("lisan-run", ex.onnx, "--no-log"),
        "energy model missing": ("lisan-energy", ex.netlist, "--model", "nope.json"),
        "run energy model missing": ("lisan-run", ex.netlist, "--no-log", "--energy-model", "nope.json"),
        "energy model unknown": ("lisan-energy", ex.netlist, "--model", "nope"),
    }
    return runs, d, run_all(cases, cwd=d)


EXPECTED = {
    "export random bytes": ("lisan-export", "random.pt: not a readable checkpoint (a binary file, not the zip archive "
                                            "or pickle that torch.save writes)"),
    "verify against netlist": ("lisan-verify", "is a lisan netlist, not an actor checkpoint (.pt)"),
    "run checkpoint": ("lisan-run", "hopper.pt is a torch file (an actor checkpoint?), not a netlist",
                       "--int8 writes the netlist"),
    "energy onnx": ("lisan-energy", "hopper.int8.onnx is an ONNX model, not a netlist"),
    "netlist check onnx": ("lisan-netlist", "hopper.int8.onnx is an ONNX model, not a netlist"),
    "train seeds reversed": ("lisan-train", "seeds '1-0': the range 1-0 runs backwards (write 0-1)"),
    "sweep seeds reversed": ("lisan-sweep", "seeds '3-1': the range 3-1 runs backwards (write 1-3)"),
    "report missing": ("lisan-report", "no such folder: ", "no-sweep-here"),
    "export netlist": ("lisan-export", "is a lisan netlist, not an actor checkpoint", "lisan-run"),
    "run folder": ("lisan-run", "a-folder is a folder", "netlist file"),
    "run onnx": ("lisan-run", "is an ONNX model, not a netlist", "--backend onnx"),
    "energy model missing": ("lisan-energy", "energy model file not found: nope.json"),
    "run energy model missing": ("lisan-run", "energy model file not found: nope.json"),
    "energy model unknown": ("lisan-energy", "unknown energy model 'nope'"),
}


@pytest.mark.parametrize("case", list(EXPECTED))
def test_errors_name_what_was_given(results, case):
    prog, *fragments = EXPECTED[case]
    line = assert_one_line_error(results[2][case], prog, *fragments)
    assert results[2][case].returncode == 2
    assert "Python objects" not in line and "not found" not in line.replace("file not found", "")
    assert "--onnx" not in line or case == "run onnx"
    assert "codec" not in line and "holds no sweep" not in line and "at least one seed" not in line


def test_nothing_written_where_refused(results):
    _, d, _ = results
    assert not (d / "out").exists() and not (d / "t").exists() and not (d / "sw").exists()


@pytest.mark.parametrize("buffered", [False, True])
def test_inspect_into_a_closed_pipe_stops_quietly(results, buffered):
    runs, d, _ = results
    env = env_vars()
    if buffered:
        env.pop("PYTHONUNBUFFERED")  # stdout block-buffered, as in a user's shell pipe
    read_end, write_end = os.pipe()
    fcntl.fcntl(write_end, fcntl.F_SETPIPE_SZ, 4096)  # the output (~60 KB) cannot all fit before we close
    p = subprocess.Popen([sys.executable, "-m", MODULES["lisan-inspect"], str(runs.numpy), "--topic", "/step"],
                         cwd=d, env=env, stdout=write_end, stderr=subprocess.PIPE)
    os.close(write_end)
    reader = os.fdopen(read_end, "rb")
    first = reader.readline()  # `| head -1`: read a line, then close the pipe
    reader.close()
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert first.startswith(b'{"log_time": 0'), first
    assert err == "", err  # no "error: Broken pipe", no "Exception ignored"
    assert p.returncode == 141
