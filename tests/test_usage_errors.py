"""A flag argparse refuses (out of range, unknown, missing) is one line, `prog: error: ...`, exit 2, in every
command, subcommands included: no usage printed above it (--help shows the usage)."""

import pytest

from _lisan_run_common import run_all

CASES = {
    "train steps": (("lisan-train", "--steps", 0), "lisan-train: error: argument --steps: must be at least 1, got 0"),
    "train seed": (("lisan-train", "--seed", -1), "lisan-train: error: argument --seed: a seed must lie in [0, 2^63)"),
    "run episodes": (("lisan-run", "x.json", "--episodes", 0),
                     "lisan-run: error: argument --episodes: must be at least 1, got 0"),
    "energy control rate": (("lisan-energy", "x.json", "--control-rate", 0),
                            "lisan-energy: error: argument --control-rate: must be above 0, got 0"),
    "export bits": (("lisan-export", "x.pt", "--bits", 9), "lisan-export: error: argument --bits: must lie in 2..8"),
    "verify fraction": (("lisan-verify", "x.mcap", "--against", "x.pt", "--min-spike-agreement", 150),
                        "lisan-verify: error: argument --min-spike-agreement: a percent is at most 100, got '150'"),
    "sweep cpus": (("lisan-sweep", "sw", "--cpus", 0), "lisan-sweep: error: argument --cpus: must be at least 1"),
    "inspect missing log": (("lisan-inspect",), "lisan-inspect: error: the following arguments are required: log"),
    "report unknown flag": (("lisan-report", "--bogus"), "lisan-report: error: unrecognized arguments: --bogus"),
    "netlist subcommand": (("lisan-netlist", "check"),
                           "lisan-netlist check: error: the following arguments are required: netlist"),
    "import subcommand": (("lisan-import", "popsan", "sd.pt"),
                          "lisan-import popsan: error: the following arguments are required: --stats, --env, --out"),
}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    d = tmp_path_factory.mktemp("usage_errors")
    return d, run_all({name: args for name, (args, _) in CASES.items()}, cwd=d, timeout=120)


@pytest.mark.parametrize("case", list(CASES))
def test_a_refused_flag_is_one_line_without_the_usage(results, case):
    d, res = results
    r = res[case]
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert r.stdout == ""
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(CASES[case][1]), r.stderr
    assert not list(d.iterdir())  # refused before anything is written


def test_help_still_shows_the_usage(tmp_path):
    res = run_all({"netlist": ("lisan-netlist", "check", "--help"), "run": ("lisan-run", "--help")}, cwd=tmp_path)
    assert res["netlist"].stdout.startswith("usage: lisan-netlist check ") and res["netlist"].returncode == 0
    assert res["run"].stdout.startswith("usage: lisan-run ") and res["run"].returncode == 0
