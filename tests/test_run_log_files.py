"""`lisan-run` never loses a log: an existing log is refused unless --force (default path included), and two
runs given one --log cannot both write it (exclusive creation and an OS lock: one runs, the other is
refused in one line, and the file is the winner's, complete).
"""

import json

import pytest

from _lisan_run_common import assert_one_line_error, exported, read_mcap, run, run_all
from lisan_deploy.errors import LisanError

SHORT = ("--env", "hopper", "--episodes", 1, "--max-steps", 5, "--quiet")


def test_the_default_log_path_is_never_overwritten_unasked(tmp_path_factory):
    ex = exported(tmp_path_factory)
    cwd = tmp_path_factory.mktemp("default_log")
    first = run("lisan-run", ex.netlist, *SHORT, cwd=cwd)
    assert first.returncode == 0, first.stderr
    log = cwd / "runs" / "hopper.int8" / "run-s0-numpy.mcap"
    assert f"log: {log.relative_to(cwd)}" in first.stdout
    before = log.read_bytes()

    # The same netlist name again (every training writes best.pt): refused, naming the file and the flag.
    again = run("lisan-run", ex.netlist, *SHORT, "--max-steps", 7, cwd=cwd)
    line = assert_one_line_error(again, "lisan-run", str(log.relative_to(cwd)), "exists", "--force")
    assert again.returncode == 2 and again.stdout == "", line
    assert log.read_bytes() == before

    forced = run("lisan-run", ex.netlist, *SHORT, "--max-steps", 7, "--force", cwd=cwd)
    assert forced.returncode == 0, forced.stderr
    assert read_mcap(log).metadata["lisan-run"]["max_steps"] == "7"


def test_two_runs_with_one_log_cannot_both_write_it(tmp_path_factory):
    ex = exported(tmp_path_factory)
    cwd = tmp_path_factory.mktemp("same_log")
    log = cwd / "shared.mcap"
    args = (ex.netlist, "--env", "hopper", "--episodes", 2, "--max-steps", 60, "--quiet", "--json", "--log", log)
    res = run_all({"a": ("lisan-run", *args), "b": ("lisan-run", *args, "--seed", 5)}, cwd=cwd)
    codes = sorted(r.returncode for r in res.values())
    assert codes == [0, 2], {k: (r.returncode, r.stderr) for k, r in res.items()}
    winner = next(k for k, r in res.items() if r.returncode == 0)
    loser = res["b" if winner == "a" else "a"]
    assert_one_line_error(loser, "lisan-run", str(log))
    # The file is the winner's run, whole: every message of its report, read by the mcap library.
    report = json.loads(res[winner].stdout)
    logged = read_mcap(log)
    assert logged.metadata["lisan-run"]["seed"] == ("0" if winner == "a" else "5")
    steps = sum(e["length"] for e in report["episodes"])
    assert len(logged.messages) == 2 * steps + len(report["episodes"])
    chk = run("lisan-inspect", log, cwd=cwd)
    assert chk.returncode == 0 and "complete" in chk.stdout.splitlines()[0], chk.stderr


def test_a_second_writer_is_refused_even_with_overwrite(tmp_path):
    from lisan_deploy.atomic import open_exclusive

    path = tmp_path / "run.mcap"
    with open_exclusive(path) as f:
        f.write(b"first")
        for overwrite in (False, True):
            with pytest.raises(LisanError, match="being written by another process"):
                open_exclusive(path, overwrite=overwrite)
        f.write(b" writer")
    assert path.read_bytes() == b"first writer"
    with pytest.raises(LisanError, match="exists: give --force"):
        open_exclusive(path)
    with open_exclusive(path, overwrite=True) as f:  # asked, and nobody writes it: replaced
        f.write(b"new")
    assert path.read_bytes() == b"new"
