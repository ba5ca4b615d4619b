"""What `lisan-verify` says about what it compares: a checkpoint other than the netlist's named by both paths
(two files of one name told apart), the report's columns named after the reference (a float or a bit-true
actor, an integer or float ONNX model), --min-spike-agreement as a fraction or a percent, and a progress bar
on a terminal."""

import json
import shutil

import pytest
import torch

from _lisan_run_common import assert_one_line_error, logged_runs, run_all
from lisan_deploy.training.checkpoint import save_torch_atomic


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


def test_another_checkpoint_of_the_same_name_is_named_by_both_paths(runs, tmp_path_factory):
    ex = runs.ex
    other = tmp_path_factory.mktemp("other") / ex.ckpt.name  # the same file name in another folder
    ckpt = torch.load(ex.ckpt, weights_only=True)
    ckpt["state_dict"]["layers.0.ff.weight"] = -ckpt["state_dict"]["layers.0.ff.weight"]
    ckpt["step"] = 1234
    save_torch_atomic(ckpt, other)
    moved = tmp_path_factory.mktemp("moved")
    shutil.copy(runs.numpy, moved / "run.mcap")  # a log away from its netlist: the original is not found
    res = run_all({"beside": ("lisan-verify", runs.numpy, "--against", other),
                   "moved": ("lisan-verify", moved / "run.mcap", "--against", other)}, cwd=other.parent)
    line = assert_one_line_error(res["beside"], "lisan-verify", "is not the checkpoint", "--any-checkpoint")
    assert str(other.resolve()) in line and str(ex.ckpt.resolve()) in line, line
    assert "train step 1234" in line and "train step 0" in line, line
    line = assert_one_line_error(res["moved"], "lisan-verify", "is not the checkpoint")
    assert str(other.resolve()) in line and f"a file named {ex.ckpt.name} (not found" in line, line


def test_columns_are_named_after_what_they_compare(runs, tmp_path):
    ex = runs.ex
    res = run_all({"onnx": ("lisan-verify", runs.numpy, "--against", ex.onnx),
                   "ckpt": ("lisan-verify", runs.numpy, "--against", ex.ckpt, "--closed-loop")}, cwd=tmp_path)
    for name, kind in [("onnx", "integer ONNX"), ("ckpt", "float")]:
        r = res[name]
        assert r.returncode == 0, r.stderr
        header = next(line for line in r.stdout.splitlines() if line.startswith("layer"))
        assert header.split() == ["layer", "agreement", "rate", "log", "rate", *kind.split(), "per", "timestep"], header
    assert "rate float" not in res["onnx"].stdout and "float return" not in res["onnx"].stdout
    assert "logged (fixed point) return" in res["ckpt"].stdout and "float return" in res["ckpt"].stdout
    first = next(line for line in res["onnx"].stdout.splitlines() if line.startswith("hidden1"))
    assert first.split()[1:4] == ["100.00%", first.split()[2], first.split()[2]]  # the same rates: exact


def test_min_spike_agreement_takes_a_fraction_or_a_percent(runs, tmp_path, tmp_path_factory):
    import argparse

    from _lisan_run_common import perturbed_onnx
    from lisan_deploy.cli import fraction_or_percent

    assert [fraction_or_percent(v) for v in ("0.95", "95", "95%", " 95 %", "1", "100", "1%", "0")] == \
        pytest.approx([0.95, 0.95, 0.95, 0.95, 1.0, 1.0, 0.01, 0.0])
    for bad in ("150", "-1", "x", "nan", "95%%"):
        with pytest.raises(argparse.ArgumentTypeError):
            fraction_or_percent(bad)
    _, bad_onnx = perturbed_onnx(tmp_path_factory)
    res = run_all({v: ("lisan-verify", runs.numpy, "--against", bad_onnx, "--min-spike-agreement", v, "--json")
                   for v in ("0.999", "99.9", "99.9%")}, cwd=tmp_path)
    failures = {v: json.loads(r.stdout)["failures"] for v, r in res.items()}
    assert all(r.returncode == 1 for r in res.values())
    assert failures["0.999"] == failures["99.9"] == failures["99.9%"] and len(failures["0.999"]) == 1
    assert "< 0.999 (99.9 %)" in failures["0.999"][0]
    help_text = run_all({"help": ("lisan-verify", "--help")}, cwd=tmp_path)["help"].stdout
    assert "a value above 1 is a percent" in " ".join(help_text.split())


def test_progress_is_drawn_on_a_terminal_and_not_elsewhere(runs, tmp_path):
    """On a terminal (stderr a pseudo-terminal) the replay draws a bar; piped, or with --quiet, nothing."""
    import os
    import pty
    import subprocess
    import sys
    import threading

    from _lisan_run_common import MODULES, env_vars

    def verify_on_a_terminal(*extra):
        import fcntl
        import struct
        import termios

        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))  # a terminal 120 columns wide
        p = subprocess.Popen([sys.executable, "-m", MODULES["lisan-verify"], str(runs.numpy), "--against",
                              str(runs.ex.onnx), *extra], cwd=tmp_path, env=env_vars(), stdout=subprocess.PIPE,
                             stderr=slave, text=True)
        os.close(slave)
        seen = []

        def drain():
            while True:
                try:
                    data = os.read(master, 4096)
                except OSError:  # the child closed the terminal
                    return
                if not data:
                    return
                seen.append(data)

        t = threading.Thread(target=drain)
        t.start()
        out, _ = p.communicate(timeout=180)
        t.join(10)
        os.close(master)
        return p.returncode, out, b"".join(seen).decode(errors="replace")

    code, out, terminal = verify_on_a_terminal()
    assert code == 0 and "rate log" in out, terminal
    assert "replaying through hopper.int8.onnx" in terminal and "step" in terminal, terminal
    assert "reading the log" in terminal, terminal
    code, out, terminal = verify_on_a_terminal("--quiet")
    assert code == 0 and terminal.strip() == "", terminal
    piped = run_all({"piped": ("lisan-verify", runs.numpy, "--against", runs.ex.onnx)}, cwd=tmp_path)["piped"]
    assert piped.returncode == 0 and piped.stderr.strip() == "", piped.stderr
