"""lisan-sweep: the grid, its checks before anything runs, and a sweep through a local Ray that is
killed in the middle and started again (finished trials skipped, interrupted ones resumed, none lost)."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from _processes import kill_family
from lisan_deploy.errors import LisanError
from lisan_deploy.seeds import parse_seeds
from lisan_deploy.training.sweep import (Grid, NoSweepYet, OtherSeedBatching, OtherTrials, check_trials, open_sweep,
                                        read_status, save_sweep, Trial)


@pytest.fixture(autouse=True)
def ray_workers_at_normal_priority(monkeypatch):
    """Ray runs its workers at niceness 15 (RayConfig worker_niceness). Beside training runs on the same
    cores such trials get almost no CPU and the sweeps below run out of their timeouts; these tests check
    what a sweep does, not how the machine schedules it."""
    monkeypatch.setenv("RAY_worker_niceness", "0")


def grid(**kw):
    d = dict(envs=["Pendulum-v1"], presets=["popsan", "dan"], seeds=[0, 1], flags={"steps": 1000})
    d.update(kw)
    return Grid.from_dict(d)


def test_trials_are_the_product_of_the_axes_with_preset_flags_on_top():
    g = grid(axes={"coding": ["pop-det", "pop-poisson"]}, preset_flags={"dan": {"actor-lr": 1e-3}})
    trials = g.trials()
    assert len(trials) == 2 * 2 * 2
    names = {t.name for t in trials}
    assert "Pendulum-v1/popsan,coding=pop-poisson/s1" in names and "Pendulum-v1/dan,coding=pop-det/s0" in names
    dan = next(t for t in trials if t.preset == "dan")
    assert dict(dan.settings)["actor-lr"] == 1e-3
    assert "actor-lr" not in dict(next(t for t in trials if t.preset == "popsan").settings)
    request = dan.request()
    assert (request.env, request.preset, request.seed, request.td3["actor_lr"]) == ("Pendulum-v1", "dan", 0, 1e-3)


@pytest.mark.parametrize("text, seeds", [("0-3", [0, 1, 2, 3]), ("0,3,5", [0, 3, 5]), ("2", [2]), ([4, 1], [4, 1])])
def test_seeds(text, seeds):
    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["0,0", "-1", "3-1x", "", "a-b", [1, 1]])
def test_bad_seeds_are_refused(text):
    with pytest.raises(LisanError):
        parse_seeds(text)


@pytest.mark.parametrize("change, named", [
    (dict(presets=["popsan", "lisn"]), "lisn"),
    (dict(envs=["Pendulum-v1", "hoper"]), "hoper"),
    (dict(flags={"steps": 1000, "actor-lrr": 1e-4}), "actor-lrr"),
    (dict(flags={"steps": 1000, "coding": "pop-xyz"}), "pop-xyz"),
    (dict(axes={"reset": ["soft", "sideways"]}), "sideways"),
])
def test_a_bad_grid_is_refused_before_anything_runs_naming_what(tmp_path, change, named):
    with pytest.raises(LisanError, match=named):
        g = grid(**change)
        check_trials(g.trials(), tmp_path)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("flag", ["seed", "out", "resume", "init"])
def test_flags_the_sweep_sets_itself_are_refused(flag):
    with pytest.raises(LisanError, match=flag):
        grid(flags={flag: "x"})


def test_a_sweep_directory_of_another_grid_is_refused_unless_extended(tmp_path):
    g, trials = open_sweep(tmp_path, grid(), extend=False)
    save_sweep(tmp_path, g, trials)
    assert open_sweep(tmp_path, None, extend=False)[1] == trials  # no grid: continue the stored one
    assert open_sweep(tmp_path, grid(), extend=False)[1] == trials
    with pytest.raises(OtherTrials, match="another grid .this one adds Pendulum-v1/popsan/s2.: extend the sweep"):
        open_sweep(tmp_path, grid(seeds=[0, 1, 2]), extend=False)
    with pytest.raises(OtherSeedBatching, match="does not batch its seeds"):
        open_sweep(tmp_path, grid(batch_seeds=True), extend=False)
    with pytest.raises(NoSweepYet, match="holds no sweep yet: give a grid to start one"):
        open_sweep(tmp_path / "new", None, extend=False)
    g2, more = open_sweep(tmp_path, grid(seeds=[2]), extend=True)
    assert more[:4] == trials and {t.seed for t in more[4:]} == {2} and g2.seeds == [0, 1, 2]
    with pytest.raises(LisanError, match="other flags"):
        open_sweep(tmp_path, grid(flags={"steps": 2000}), extend=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    with pytest.raises(LisanError, match="not empty"):
        open_sweep(tmp_path / "other", grid(), extend=False)


def test_the_command_names_the_flags_that_give_or_extend_a_grid(tmp_path):
    """The library's refusals in its own terms, and the flags that act on them added by lisan-sweep."""
    def sweep(*args):
        return subprocess.run([sys.executable, "-m", "lisan_deploy.cli.sweep", *map(str, args)], capture_output=True,
                              text=True, timeout=120)

    res = sweep(tmp_path / "new")
    assert res.returncode == 2 and res.stderr == (f"lisan-sweep: error: {tmp_path / 'new'} holds no sweep yet: give a "
                                                  "grid to start one (--grid FILE, or --env/--preset/--seeds)\n")
    stored = grid(flags={"steps": 1000, "threads": 1})  # as the command's grid: threads from --cpus-per-trial
    save_sweep(tmp_path / "sw", *open_sweep(tmp_path / "sw", stored, extend=False))
    res = sweep(tmp_path / "sw", "--env", "Pendulum-v1", "--preset", "dan", "--seeds", "0-2", "--set", "steps=1000")
    assert res.returncode == 2 and res.stderr == (
        f"lisan-sweep: error: {tmp_path / 'sw'} holds a sweep of another grid (this one adds Pendulum-v1/dan/s2): "
        "extend the sweep with this grid's trials, or give another directory (--extend)\n")


def sweep_cmd(sweep_dir):
    return [sys.executable, "-m", "lisan_deploy.cli.sweep", str(sweep_dir), "--env", "Pendulum-v1",
            "--preset", "popsan", "dan", "--seeds", "0-1", "--cpus", "2", "--refresh", "1",
            "--set", "steps=1200", "--set", "eval-every=400", "--set", "eval-episodes=1", "--set", "start-steps=200",
            "--set", "hidden=32 32", "--set", "buffer-size=5000"]


def resume_step(run_dir):
    import torch

    path = run_dir / "resume.pt"
    return int(torch.load(path, weights_only=True)["step"]) if path.exists() else 0


@pytest.mark.slow
def test_a_killed_sweep_started_again_skips_finished_trials_and_resumes_the_others(tmp_path):
    sweep_dir = tmp_path / "sweep"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(sweep_cmd(sweep_dir), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True)
    trial_dirs = [sweep_dir / "Pendulum-v1" / p / f"s{s}" for p in ("popsan", "dan") for s in (0, 1)]
    deadline = time.monotonic() + 300
    try:
        # Kill the driver once two trials have a resume point past their first evaluation.
        while sum(resume_step(d) >= 400 for d in trial_dirs) < 2:
            assert proc.poll() is None, proc.stdout.read().decode()
            assert time.monotonic() < deadline, "no resume point within 5 minutes"
            time.sleep(0.5)
    finally:
        kill_family(proc.pid)  # the driver, Ray's processes, the trials
        proc.wait()
    time.sleep(1)  # the killed processes are gone before their files are read
    at_kill = {d: resume_step(d) for d in trial_dirs}
    assert any(0 < s < 1200 for s in at_kill.values())
    done = subprocess.run(sweep_cmd(sweep_dir), capture_output=True, text=True, env=env, timeout=400)
    assert done.returncode == 0, done.stderr
    assert "4 of 4 trials done" in done.stderr
    for d in trial_dirs:
        status = read_status(d)
        assert status["state"] == "done" and status["step"] == 1200
        if 0 < at_kill[d] < 1200:
            assert status["started_at"] == at_kill[d], d  # resumed from its resume point, not retrained
        with open(d / "curve.csv") as f:
            steps = [int(r["step"]) for r in csv.DictReader(f)]
        assert steps == [400, 800, 1200], d  # nothing lost, nothing evaluated twice
    # Started again once more: nothing left to run, and no Ray is started for it.
    again = subprocess.run(sweep_cmd(sweep_dir), capture_output=True, text=True, env=env, timeout=120)
    assert again.returncode == 0 and "4 done, 0 to run" in again.stderr
    assert json.loads((sweep_dir / "sweep.json").read_text())["format"] == "lisan-sweep"


@pytest.mark.slow
def test_a_failing_trial_stops_no_other_and_is_listed(tmp_path):
    sweep_dir = tmp_path / "sweep"
    cmd = sweep_cmd(sweep_dir)
    cmd[cmd.index("steps=1200")] = "steps=400"
    # A run directory in the way of one trial (a file where its folder goes) makes that trial fail.
    (sweep_dir / "Pendulum-v1" / "dan").mkdir(parents=True)
    (sweep_dir / "Pendulum-v1" / "dan" / "s1").write_text("in the way")
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "not empty" in out.stderr  # a non-empty folder without sweep.json: refused
    (sweep_dir / "sweep.json").write_text(json.dumps({"format": "lisan-sweep", "version": 1,
                                                      "grid": grid(flags={}).to_dict(), "trials": []}))
    out = subprocess.run(cmd + ["--extend"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 1, out.stderr
    assert "3 of 4 trials done" in out.stderr and "failed: Pendulum-v1/dan/s1" in out.stderr


@pytest.mark.slow
def test_a_batched_sweep_trains_each_configuration_as_one_group_in_the_report_layout(tmp_path):
    sweep_dir = tmp_path / "sweep"
    cmd = sweep_cmd(sweep_dir)
    cmd[cmd.index("steps=1200")] = "steps=800"
    cmd[cmd.index("popsan"):cmd.index("popsan") + 2] = ["dan"]  # one preset: one task of two seeds
    done = subprocess.run(cmd + ["--batch-seeds"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "1 of 1 tasks done" in done.stderr
    group = sweep_dir / "Pendulum-v1" / "dan"
    assert json.loads((group / "group.json").read_text())["seeds"] == [0, 1]
    assert read_status(group)["state"] == "done"
    from lisan_deploy.report.results import read_sweep, table2

    groups, missing = read_sweep(sweep_dir)
    assert not missing and len(groups) == 1 and len(groups[0].curves) == 2
    assert table2(groups)[0].at_step in (400, 800)
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)  # the stored grid batches
    assert again.returncode == 2 and again.stderr == (
        f"lisan-sweep: error: {sweep_dir} holds a sweep of another grid: it batches its seeds (batch_seeds); continue "
        f"it as it is, with no grid, or give another directory (--batch-seeds; lisan-sweep {sweep_dir} alone "
        "continues it)\n")


@pytest.mark.slow
def test_sigterm_ends_a_sweep_as_ctrl_c_does(tmp_path):
    sweep_dir = tmp_path / "sweep"
    proc = subprocess.Popen(sweep_cmd(sweep_dir), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 180
    while not any(read_status(d)["state"] == "running" for d in (sweep_dir / "Pendulum-v1").glob("*/s*")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "slow"
        time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted; start it again" in err, err
    states = {d.name: read_status(d)["state"] for d in (sweep_dir / "Pendulum-v1").glob("*/s*")}
    assert "interrupted" in states.values() and "running" not in states.values(), states  # none left "running"


def test_trials_still_running_when_the_sweep_stops_are_marked_interrupted(tmp_path):
    from lisan_deploy.training.sweep import Task, Trial, write_status
    from lisan_deploy.cli.sweep import mark_interrupted

    tasks = [Task((Trial("Pendulum-v1", p, 0, (), ()),), False) for p in ("dan", "lisan", "popsan")]
    for t, state in zip(tasks, ("running", "done", "pending")):
        write_status(tmp_path / t.name, state=state, step=100, total=400)
    mark_interrupted(tmp_path, tasks)
    assert [read_status(tmp_path / t.name)["state"] for t in tasks] == ["interrupted", "done", "pending"]
    assert read_status(tmp_path / tasks[0].name)["step"] == 100  # the rest of the status kept


def test_time_left_is_the_steps_left_at_the_running_trials_median_rate():
    from lisan_deploy.training.sweep import Task, Trial
    from lisan_deploy.cli.sweep import time_left

    tasks = [Task((Trial("hopper", p, 0, (), ()),), False) for p in ("lisan", "popsan", "popsan-sr", "dan", "pendulum")]
    statuses = [{"state": "done", "step": 300_000, "steps_per_s": 10.0},
                {"state": "running", "step": 100_000, "steps_per_s": 100.0},
                {"state": "running", "step": 250_000, "steps_per_s": 300.0},
                {"state": "pending"},
                {"state": "failed", "step": 60_000, "steps_per_s": 50.0}]
    totals = {t.name: 300_000 for t in tasks}
    # Left: 200k + 50k + 300k + 240k = 790k steps at 200 steps/s (median of the running 100 and 300), 2 at a time.
    line = time_left(tasks, statuses, totals, at_a_time=2)
    assert line == f"790,000 steps left in 4 trials: about {round(790_000 / 200 / 2 / 60)} min at 200 steps/s a " \
                   "trial, 2 at a time (an estimate)"  # below an hour: minutes (33), not "0.5 h"
    # More slots than trials left: the trials left; nothing running: every measured trial's rate (the failed one's 50).
    assert time_left(tasks[3:], statuses[3:], totals, at_a_time=8) == (
        f"540,000 steps left in 2 trials: about {540_000 / 50 / 2 / 3600:.1f} h at 50 steps/s a trial, 2 at a time "
        "(an estimate)")
    assert time_left(tasks[:1], statuses[:1], totals, at_a_time=2) is None  # nothing left
    # A trial's first seconds (random-action warm-up) are no rate: nothing is estimated before a measured one.
    early = [{"state": "running", "step": 2_000, "steps_per_s": 1500.0, "elapsed_s": 1.3}, {"state": "pending"}]
    assert time_left(tasks[1:3], early, totals, at_a_time=2) is None
    early[0]["elapsed_s"] = 45.0
    assert time_left(tasks[1:3], early, totals, at_a_time=2).startswith("598,000 steps left in 2 trials: about 3 min")
    fast = [{"state": "running", "step": 299_990, "steps_per_s": 500.0, "elapsed_s": 600.0}]
    assert "about 1 min" in time_left(tasks[1:2], fast, totals, at_a_time=1)  # never "about 0.0 h"


def test_a_trial_killed_after_its_last_evaluation_is_done_with_its_curves_figures(tmp_path):
    from lisan_deploy.training.sweep import Task, run_task

    (trial,) = grid(presets=["dan"], seeds=[0], flags={"steps": 400, "eval-every": 200, "eval-episodes": 1,
                                                     "start-steps": 100, "hidden": [16, 16]}).trials()
    run_dir = tmp_path / trial.name
    task = Task((trial,), False)
    first = run_task(task.to_dict(), str(run_dir))
    assert first["state"] == "done" and first["step"] == 400
    (run_dir / "status.json").unlink()  # as if killed between its last evaluation and its status
    latest = (run_dir / "latest.pt").stat().st_mtime_ns
    again = run_task(task.to_dict(), str(run_dir))
    returns = [float(line.split(",")[2]) for line in (run_dir / "curve.csv").read_text().splitlines()[1:]]
    assert len(returns) == 2
    assert {k: again[k] for k in ("state", "step", "total", "last", "best")} == {
        "state": "done", "step": 400, "total": 400, "last": returns[-1], "best": max(returns)}
    assert (run_dir / "latest.pt").stat().st_mtime_ns == latest  # nothing trained again


def test_a_sweep_file_that_stores_trials_as_arguments_reads_as_the_same_request():
    """sweep.json files whose trials hold lisan-train arguments (`argv`) give the trials their settings."""
    old = {"env": "hopper", "preset": "lisan", "seed": 3, "axes": [],
           "argv": ["--steps", "300000", "--actor-lr", "0.0001", "--hidden", "64", "32", "--no-obs-norm"]}
    new = dict(old, settings=[["steps", 300000], ["actor-lr", 1e-4], ["hidden", [64, 32]], ["no-obs-norm", True]])
    del new["argv"]
    assert Trial.from_dict(old).request() == Trial.from_dict(new).request()
    request = Trial.from_dict(old).request()
    assert (request.total_steps, request.td3, request.actor, request.obs_norm, request.seed) == (
        300000, {"actor_lr": 1e-4}, {"hidden": (64, 32)}, False, 3)
