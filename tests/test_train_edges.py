"""lisan-train as a user meets it: a --steps total below what a run has trained, a budget that trains
nothing, Ctrl-C (run as a user runs them: the console script in a subprocess)."""

import os
import signal
import subprocess
import sys
import time

from _lisan_run_common import assert_one_line_error

TINY = ["--env", "Pendulum-v1", "--preset", "dan", "--hidden", "16", "16", "--eval-episodes", "1",
        "--eval-max-steps", "50", "--threads", "1", "--quiet", "--batch-size", "32"]


def lisan_train(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=timeout)


def test_resume_refuses_a_total_below_the_steps_already_trained(tmp_path):
    run = tmp_path / "run"
    assert lisan_train(*TINY, "--steps", "600", "--start-steps", "100", "--eval-every", "200", "--out", str(run),
                       cwd=tmp_path).returncode == 0
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    res = lisan_train("--resume", str(run), "--steps", "300", cwd=tmp_path)
    line = assert_one_line_error(res, "lisan-train")
    assert line == (f"lisan-train: error: a total of 300 steps is below the 600 steps {run} has already trained; "
                    "give a total of at least 600 (--steps 600 or more)")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == before, "nothing rewritten"


def test_a_budget_at_or_below_start_steps_warns(tmp_path):
    res = lisan_train(*TINY, "--steps", "200", "--start-steps", "200", "--eval-every", "200", "--out",
                      str(tmp_path / "run"), cwd=tmp_path)
    assert res.returncode == 0
    assert "warning: --steps 200 is not above --start-steps 200" in res.stderr and "random-action phase" in res.stderr
    res = lisan_train(*TINY, "--steps", "400", "--start-steps", "200", "--eval-every", "200", "--out",
                      str(tmp_path / "run2"), cwd=tmp_path)
    assert res.returncode == 0 and "warning" not in res.stderr


def test_ctrl_c_says_what_resume_will_redo_and_draws_the_curve(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "lisan_deploy.cli.train", *TINY, "--steps", "100000",
                             "--start-steps", "100",
                             "--eval-every", "200", "--out", str(run)], cwd=tmp_path, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not (run / "resume.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    line = [x for x in err.splitlines() if "interrupted at step" in x]
    assert line and "resume point (resume.pt) is at step" in line[0] and "redoes the" in line[0], err
    assert (run / "curve.png").stat().st_size > 0
    assert os.path.exists(run / "curve.csv")
