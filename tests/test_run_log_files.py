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
    (cwd / "A").mkdir()
    netlist = cwd / "A" / "best.int8.netlist.json"
    netlist.write_bytes(ex.netlist.read_bytes())
    first = run("lisan-run", netlist.relative_to(cwd), *SHORT, cwd=cwd)
    assert first.returncode == 0, first.stderr
    log = cwd / "A" / "best.int8" / "run-s0-numpy.mcap"  # beside the netlist, named after it
    assert f"log: {log.relative_to(cwd)}" in first.stdout
    before = log.read_bytes()

    # The same netlist again: refused, naming the file and the flag.
    again = run("lisan-run", netlist.relative_to(cwd), *SHORT, "--max-steps", 7, cwd=cwd)
    line = assert_one_line_error(again, "lisan-run", str(log.relative_to(cwd)), "exists", "--force")
    assert again.returncode == 2 and again.stdout == "", line
    assert log.read_bytes() == before

    forced = run("lisan-run", netlist.relative_to(cwd), *SHORT, "--max-steps", 7, "--force", cwd=cwd)
    assert forced.returncode == 0, forced.stderr
    assert read_mcap(log).metadata["lisan-run"]["max_steps"] == "7"


def test_netlists_of_one_name_in_two_folders_get_two_default_logs(tmp_path_factory):
    """Every training run writes best.pt, so every export a best.int8.netlist.json: their default logs differ."""
    ex = exported(tmp_path_factory)
    cwd = tmp_path_factory.mktemp("two_runs")
    for run_dir in ("runs/A", "runs/B"):
        (cwd / run_dir).mkdir(parents=True)
        (cwd / run_dir / "best.int8.netlist.json").write_bytes(ex.netlist.read_bytes())
    res = run_all({d: ("lisan-run", f"runs/{d}/best.int8.netlist.json", *SHORT) for d in "AB"}, cwd=cwd)
    for d, r in res.items():
        assert r.returncode == 0, (d, r.stderr)
        assert r.stdout.strip() == f"log: runs/{d}/best.int8/run-s0-numpy.mcap"
        assert read_mcap(cwd / "runs" / d / "best.int8" / "run-s0-numpy.mcap").metadata["lisan-run"]["episodes"] == "1"
    assert sorted(p.relative_to(cwd).as_posix() for p in cwd.rglob("*.mcap")) == [
        "runs/A/best.int8/run-s0-numpy.mcap", "runs/B/best.int8/run-s0-numpy.mcap"]


def test_the_default_log_folder_never_takes_the_netlists_own_name():
    from pathlib import Path

    from lisan_deploy.runtime.deploy import default_log_dir

    assert default_log_dir(Path("runs/A/best.int8.netlist.json")) == Path("runs/A/best.int8")
    assert default_log_dir(Path("edited.json")) == Path("edited")
    assert default_log_dir(Path("x/netlist")) == Path("x/netlist.logs")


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
