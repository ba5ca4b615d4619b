"""One spelling across the commands: --energy-model in lisan-run and lisan-energy (--model kept as an alias in
both), --quiet on the commands that print tables, energy per episode in uJ in lisan-run and lisan-inspect, energy
per inference in nJ in lisan-energy's table (as lisan-export prints it), and lisan-energy without --log calls its
figure a calibration estimate, never "as measured"."""

import json
import re

import pytest

from _lisan_run_common import logged_runs, run_all


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    runs = logged_runs(tmp_path_factory)
    net, log = runs.ex.netlist, runs.numpy
    cases = {
        "energy estimate": ("lisan-energy", net),
        "energy measured": ("lisan-energy", net, "--log", log, "--energy-model", "horowitz45-int"),
        "energy old spelling": ("lisan-energy", net, "--model", "horowitz45-int", "--json"),
        "energy new spelling": ("lisan-energy", net, "--energy-model", "horowitz45-int", "--json"),
        "energy measured json": ("lisan-energy", net, "--log", log, "--energy-model", "horowitz45-int", "--json"),
        "energy quiet": ("lisan-energy", net, "--quiet"),
        "run model alias": ("lisan-run", net, "--episodes", 1, "--max-steps", 5, "--no-log",
                            "--model", "horowitz45-int"),
        "run": ("lisan-run", net, "--episodes", 2, "--max-steps", 60, "--no-log"),
        "run quiet": ("lisan-run", net, "--episodes", 1, "--max-steps", 5, "--no-log", "--quiet"),
        "inspect": ("lisan-inspect", log),
        "inspect quiet": ("lisan-inspect", log, "--quiet"),
    }
    return runs, run_all(cases, cwd=runs.ex.dir)


def test_energy_model_flag_has_one_name_and_the_old_alias(results):
    _, res = results
    for name in ("energy old spelling", "energy new spelling", "run model alias"):
        assert res[name].returncode == 0, (name, res[name].stderr)
    assert json.loads(res["energy old spelling"].stdout) == json.loads(res["energy new spelling"].stdout)
    assert "horowitz45-int" in res["run model alias"].stdout


def test_energy_without_a_log_is_not_called_measured(results):
    _, res = results
    estimate, measured = res["energy estimate"], res["energy measured"]
    assert estimate.returncode == 0 and measured.returncode == 0, (estimate.stderr, measured.stderr)
    assert "measured" not in estimate.stdout, estimate.stdout
    assert "estimated on calibration" in estimate.stdout and "at the calibration estimate" in estimate.stdout
    assert "nJ as measured" in measured.stdout, measured.stdout


def test_quiet_prints_no_table(results):
    _, res = results
    for name in ("energy quiet", "inspect quiet", "run quiet"):
        assert res[name].returncode == 0 and res[name].stdout == "", (name, res[name].stdout, res[name].stderr)
    assert res["inspect"].stdout and res["energy estimate"].stdout


def test_energy_per_episode_is_in_uj_in_run_and_inspect(results):
    runs, res = results
    run_rows = [line for line in res["run"].stdout.splitlines() if line.rstrip().endswith(" uJ")]
    inspect_rows = [line for line in res["inspect"].stdout.splitlines() if line.rstrip().endswith(" uJ")]
    assert len(run_rows) == len(inspect_rows) == 2, (res["run"].stdout, res["inspect"].stdout)
    assert "energy/episode" in res["run"].stdout and "energy/episode" in res["inspect"].stdout
    assert "nJ" not in res["inspect"].stdout.split("energy/episode")[1]
    # the same episodes (same seeds, steps): the same figure, printed the same way
    for a, b in zip(run_rows, inspect_rows):
        assert re.findall(r"([\d.]+) uJ", a) == re.findall(r"([\d.]+) uJ", b), (a, b)
    want = [f"{e['energy_nj'] / 1000:.3f}" for e in runs.report["episodes"]]
    assert [re.findall(r"([\d.]+) uJ", r)[0] for r in inspect_rows] == want


def test_verify_quiet_prints_only_failures(results):
    runs, _ = results
    from _lisan_run_common import run

    quiet = run("lisan-verify", runs.numpy, "--against", runs.ex.ckpt, "--quiet", cwd=runs.ex.dir)
    assert quiet.returncode == 0 and quiet.stdout == "", (quiet.stdout, quiet.stderr)
    failing = run("lisan-verify", runs.numpy, "--against", runs.ex.ckpt, "--quiet", "--min-spike-agreement", "1.0",
                  "--max-action-error", "0", cwd=runs.ex.dir)
    lines = failing.stdout.splitlines()
    assert failing.returncode == 1 and lines and all(line.startswith("FAIL: ") for line in lines), failing.stdout


def test_energy_per_inference_is_in_nj_and_per_episode_in_uj(results):
    _, res = results
    table, report = res["energy measured"].stdout, json.loads(res["energy measured json"].stdout)
    lines = table.splitlines()
    header = next(line for line in lines if line.startswith("stage"))
    assert header.split()[-2:] == ["energy", "nJ"], header
    total = next(line for line in lines if line.startswith("total per inference"))
    assert float(total.split()[-1]) == pytest.approx(report["totals"]["energy_pj_per_inference"] / 1000, abs=5e-4)
    ann = next(line for line in lines if line.startswith("dense ANN"))
    assert re.search(r"fp32 [\d.]+ nJ .*int8 [\d.]+ nJ", ann), ann
    assert [line for line in lines[2:] if "pJ" in line] == [], table  # pJ only in the energy model's citation
    assert re.search(r"per 1000-step episode: [\d.]+ uJ", table), table
