"""lisan-report: Table 2 from hand-made curve files against hand-computed values, its files, and Fig. 2's
neuron simulation against the training code's own recurrence."""

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.reset import Reset
from lisan_deploy.report.figures import coding_groups, fig2_inputs, simulate
from lisan_deploy.report.results import Curve, Group, read_sweep, table2, table2_csv, table2_markdown

HEADER = "step,episodes,eval_return,eval_return_std,eval_length,wall_s,steps_per_s,out_never,out_always\n"


def make_sweep(root, curves, codings=None):
    """curves: {(model, env, seed): [(step, return), ...]}; models may carry a coding axis. codings:
    {model: the coding its run.json records} (no run.json for the others)."""
    trials = []
    for (model, env, seed), points in curves.items():
        preset, *axes = model.split(",")
        name = f"{env}/{model}/s{seed}"
        trials.append({"name": name, "env": env, "preset": preset, "seed": seed, "model": model,
                       "axes": [a.split("=") for a in axes], "argv": []})
        d = root / name
        d.mkdir(parents=True)
        if model in (codings or {}):
            (d / "run.json").write_text(json.dumps({"actor": {"coding": codings[model]}}))
        if points is not None:
            (d / "curve.csv").write_text(HEADER + "".join(f"{s},0,{r},0,0,0,0,,\n" for s, r in points))
    (root / "sweep.json").write_text(json.dumps({"format": "lisan-sweep", "version": 1, "grid": {}, "trials": trials}))


CURVES = {
    # lisan: seed 0 peaks at 20k, seed 1 at 10k; their average is highest at 20k: (300 + 250) / 2 = 275.
    ("lisan", "hopper", 0): [(10000, 100.0), (20000, 300.0), (30000, 200.0)],
    ("lisan", "hopper", 1): [(10000, 280.0), (20000, 250.0), (30000, 150.0)],
    # popsan: seed 1 has only reached 20k, so the average is over 10k and 20k: max((10+30)/2, (50+20)/2) = 35.
    ("popsan", "hopper", 0): [(10000, 10.0), (20000, 50.0), (30000, 500.0)],
    ("popsan", "hopper", 1): [(10000, 30.0), (20000, 20.0)],
    ("popsan", "hopper", 2): None,  # no evaluation yet
    ("lisan", "Pendulum-v1", 0): [(1000, -900.0), (2000, -400.0)],
}


def test_table2_is_the_maximum_over_evaluations_of_the_seed_average(tmp_path):
    make_sweep(tmp_path, CURVES)
    groups, missing = read_sweep(tmp_path)
    assert missing == ["hopper/popsan/s2"]
    rows = {(r.model, r.env): r for r in table2(groups)}
    lisan = rows["lisan", "hopper"]
    assert (lisan.max_average, lisan.at_step, lisan.seeds) == (275.0, 20000, 2)
    assert lisan.best_mean == (300.0 + 280.0) / 2 and lisan.best_std == pytest.approx(np.std([300, 280], ddof=1))
    assert lisan.paper == 3781
    popsan = rows["popsan", "hopper"]
    assert (popsan.max_average, popsan.at_step, popsan.common_until) == (35.0, 20000, 20000)
    assert popsan.best_mean == (500.0 + 30.0) / 2  # each seed's best over everything it has evaluated
    pend = rows["lisan", "Pendulum-v1"]
    assert (pend.max_average, pend.best_std, pend.paper) == (-400.0, 0.0, None)
    csv_lines = table2_csv(table2(groups)).splitlines()
    # Two seeds' bests, 300 and 280: a resample's mean is 280, 290 or 300 (1/4, 1/2, 1/4), so the 95 %
    # interval is 280-300.
    assert csv_lines[1] == "lisan,hopper,2,275.0,20000,30000,290.0,14.1,3781,280.0,300.0,280.0"
    md = table2_markdown(table2(groups))
    assert "| lisan | 275.0 (2 seeds, at 20,000; paper 3,781) | -400.0 (1 seed, at 2,000) |" in md
    assert "| lisan | 290.0 ± 14.1 (95 % CI 280.0-300.0; lowest seed 280.0) | -400.0 (1 seed) |" in md
    assert "| popsan | 35.0 (2 seeds, at 20,000; paper 3,772) |  |" in md


def test_table2_csv_reads_back_a_model_named_with_its_axes():
    groups = [Group("popsan,recipe=popsan", "hopper", "popsan", {"recipe": "popsan"},
                    [Curve(0, np.array([10000, 20000]), np.array([40.0, 60.0]))])]
    rows = list(csv.DictReader(io.StringIO(table2_csv(table2(groups)))))
    assert len(rows) == 1 and rows[0]["model"] == "popsan,recipe=popsan" and rows[0]["env"] == "hopper"
    assert (rows[0]["max_average_return"], rows[0]["at_step"], rows[0]["paper"]) == ("60.0", "20000", "")


def test_lisan_report_writes_the_table_and_figures(tmp_path):
    sweep = tmp_path / "sweep"
    make_sweep(sweep, {**CURVES, ("lisan,coding=pop-poisson", "hopper", 0): [(10000, 5.0)],
                       ("lisan,coding=pop-det", "hopper", 0): [(10000, 7.0)]})
    cmd = [sys.executable, "-m", "lisan_deploy.cli.report", str(sweep)]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "275.0" in out.stdout and "not yet evaluated (1): hopper/popsan/s2" in out.stdout
    report = sweep / "report"
    for name in ("table2.md", "table2.csv", "curves.png", "codings.png", "neurons.png"):
        assert (report / name).stat().st_size > 0, name
    assert subprocess.run(cmd, capture_output=True).returncode == 0  # its own folder: rewritten
    other = tmp_path / "mine"
    other.mkdir()
    (other / "table2.md").write_text("my notes")
    refused = subprocess.run(cmd + ["--out", str(other)], capture_output=True, text=True)
    assert refused.returncode == 2 and "--force" in refused.stderr and (other / "table2.md").read_text() == "my notes"
    empty = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.report", str(tmp_path)], capture_output=True,
                           text=True)
    assert empty.returncode == 2 and empty.stderr == (
        f"lisan-report: error: {tmp_path} holds no sweep (no sweep.json) and no seed group (no group.json): run a "
        "sweep there first (lisan-sweep), or train a seed group there (lisan-train --seeds)\n")


def test_fig5_compares_a_coding_axis_with_the_presets_own_coding(tmp_path):
    point = [(10000, 1.0)]
    make_sweep(tmp_path, {("popsan", "hopper", 0): point, ("popsan,coding=pop-poisson", "hopper", 0): point,
                          ("popsan,recipe=popsan", "hopper", 0): point, ("lisan", "hopper", 0): point,
                          ("dan", "hopper", 0): point},
               codings={"popsan": "pop-det", "popsan,recipe=popsan": "pop-poisson", "lisan": "pop-det"})
    groups, _ = read_sweep(tmp_path)
    panels = coding_groups(groups)
    # popsan's own pop-det (from its run.json) against the axis's pop-poisson; the recipe run differs in
    # more than its coding, lisan has one coding only, dan's run records none.
    assert list(panels) == [("hopper", "popsan")]
    assert [(g.model, g.coding) for g in panels["hopper", "popsan"]] == [("popsan", "pop-det"),
                                                                       ("popsan,coding=pop-poisson", "pop-poisson")]


def test_a_sweep_without_evaluations_is_refused(tmp_path):
    make_sweep(tmp_path, {("lisan", "hopper", 0): None})
    from lisan_deploy.cli.report import main

    with pytest.raises(LisanError, match="no trial has an evaluation"):
        main([str(tmp_path), "--quiet"])


@pytest.mark.parametrize("reset", [Reset.HARD, Reset.SOFT])
@pytest.mark.parametrize("lateral", [False, True])
def test_fig2_simulation_is_the_training_recurrence(reset, lateral):
    from lisan_deploy.training.neurons import NeuronParams, run_dynamics_python

    drive, w = fig2_inputs(200)
    w = w if lateral else None
    spikes, volts = simulate(drive, w, reset)
    p = NeuronParams(0.5, 0.5, 0.5, 0.5, reset)
    ref_s, ref_v = run_dynamics_python(torch.from_numpy(drive)[:, None, :],
                                       None if w is None else torch.from_numpy(w), p)
    assert np.array_equal(spikes, ref_s[:, 0].numpy())
    assert np.array_equal(volts, ref_v[:, 0].numpy())
    assert 0 < spikes.mean() < 1  # the drive makes the neurons fire some of the time


def test_a_sweep_record_without_weights_reports_the_same_table(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import sweep_record

    sweep = tmp_path / "sweep"
    make_sweep(sweep, CURVES, codings={"lisan": "pop-det"})
    (sweep / "hopper/lisan/s0/resume.pt").write_bytes(b"weights")
    record = tmp_path / "record"
    assert sweep_record.copy_record(sweep, record) == 1 + 5 + 3  # sweep.json, 5 curves, 3 run.json (lisan)
    assert not (record / "hopper/lisan/s0/resume.pt").exists()
    assert table2_markdown(table2(read_sweep(record)[0])) == table2_markdown(table2(read_sweep(sweep)[0]))
    assert sweep_record.copy_record(sweep, record) == 9  # an earlier record is updated
    with pytest.raises(LisanError, match="holds no sweep record"):
        sweep_record.copy_record(sweep, sweep / "hopper")


def test_the_output_population_table_counts_dead_evaluations(tmp_path):
    from lisan_deploy.report.results import population, population_markdown

    make_sweep(tmp_path, {("popsan", "hopper", 0): [(10000, 1.0)], ("popsan", "hopper", 1): [(10000, 1.0)],
                          ("dan", "hopper", 0): [(10000, 1.0)]})
    rows = {0: [(10000, "0.1", "0.0"), (20000, "0.5333", "0.4667"), (30000, "0.6", "0.4")],  # dead, dead
            1: [(10000, "0.2", "0.1"), (20000, "0.3", "0.6667")]}   # 0.9667: one neuron of 30 alive
    for seed, evals in rows.items():
        (tmp_path / f"hopper/popsan/s{seed}/curve.csv").write_text(
            HEADER + "".join(f"{s},0,1.0,0,0,0,0,{never},{always}\n" for s, never, always in evals))
    (row,) = population(read_sweep(tmp_path)[0])  # dan records no output population
    assert (row.model, row.seeds, row.dead, row.evaluations) == ("popsan", 2, 2, 5)
    assert row.silent == pytest.approx((0.6 + 0.3) / 2) and row.saturated == pytest.approx((0.4 + 0.6667) / 2)
    assert "| popsan | 45.0% / 53.3%; dead at 2 of 5 evaluations |" in population_markdown([row])
    # curves that record out_dead_actions: seed 1's third evaluation has one action dead, though 80 % of
    # its output neurons vary (not dead by the whole-population criterion)
    (tmp_path / "hopper/popsan/s1/curve.csv").write_text(
        HEADER.rstrip("\n") + ",out_constant,out_dead_actions\n" + "".join(
            f"{s},0,1.0,0,0,0,0,{never},{always},{const},{dead}\n"
            for s, never, always, const, dead in [(10000, "0.2", "0.1", "0.3", "0"),
                                                  (20000, "0.3", "0.6667", "1.0", "3"),
                                                  (30000, "0.1", "0.1", "0.3333", "1")]))
    (row,) = population(read_sweep(tmp_path)[0])
    assert (row.dead, row.evaluations, row.dead_action_evaluations, row.action_evaluations) == (2, 6, 2, 3)
    assert "dead at 2 of 6 evaluations; an action dead at 2 of 3 |" in population_markdown([row])


def test_finished_only_leaves_out_trials_not_done(tmp_path):
    make_sweep(tmp_path, CURVES)
    for name, state in (("hopper/lisan/s0", "done"), ("hopper/lisan/s1", "running"), ("hopper/popsan/s0", "done")):
        (tmp_path / name / "status.json").write_text(json.dumps({"state": state}))
    groups, left_out = read_sweep(tmp_path, finished_only=True)
    assert [(g.model, g.env, [c.seed for c in g.curves]) for g in groups] == [("lisan", "hopper", [0]),
                                                                             ("popsan", "hopper", [0])]
    assert left_out == ["hopper/lisan/s1", "hopper/popsan/s1", "hopper/popsan/s2", "Pendulum-v1/lisan/s0"]
    (tmp_path / "hopper/lisan/status.json").write_text(json.dumps({"state": "done"}))  # batched: the group's
    (tmp_path / "hopper/lisan/s1/status.json").unlink()
    assert [len(g.curves) for g in read_sweep(tmp_path, finished_only=True)[0]] == [2, 1]


def make_group(root, preset, env, total, curves):
    """A lisan-train --seeds folder as lisan-train --seeds writes it: group.json and s<seed>/ run folders."""
    run = {"actor": {"preset": preset, "coding": "pop-det"}, "td3": {}, "loop": {"env": env, "total_steps": total},
           "recipe": "paper"}
    root.mkdir(parents=True)
    (root / "group.json").write_text(json.dumps({"format": "lisan-train-group", "version": 1,
                                                 "seeds": sorted(curves), "run": run, "resume_step": None}))
    for seed, points in curves.items():
        d = root / f"s{seed}"
        d.mkdir()
        (d / "run.json").write_text(json.dumps(dict(run, loop=dict(run["loop"], seed=seed))))
        if points is not None:
            (d / "curve.csv").write_text(HEADER + "".join(f"{s},0,{r},0,0,0,0,,\n" for s, r in points))


def test_lisan_report_reads_a_seed_group_as_one_models_seeds(tmp_path):
    group = tmp_path / "lisan-hopper-3"
    make_group(group, "lisan", "hopper", 30000, {0: CURVES[("lisan", "hopper", 0)], 1: CURVES[("lisan", "hopper", 1)],
                                                 2: [(10000, 50.0)]})
    out = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.report", str(group), "--out", str(tmp_path / "r")],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    rows = list(csv.DictReader(io.StringIO((tmp_path / "r" / "table2.csv").read_text())))
    assert [(r["model"], r["env"], r["seeds"]) for r in rows] == [("lisan", "hopper", "3")]
    assert rows[0]["common_steps_until"] == "10000" and rows[0]["paper"] == "3781"
    for name in ("table2.md", "curves.png", "neurons.png"):
        assert (tmp_path / "r" / name).stat().st_size > 0, name
    groups, left_out = read_sweep(group, finished_only=True)  # seed 2 has reached 10k of 30k
    assert [c.seed for c in groups[0].curves] == [0, 1] and left_out == ["s2"]
    assert groups[0].coding == "pop-det"
    (group / "group.json").write_text("{")
    bad = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.report", str(group)], capture_output=True, text=True)
    assert bad.returncode == 2 and "not a readable lisan-train seed group" in bad.stderr, bad.stderr
    assert bad.stderr.count("\n") == 1


@pytest.fixture
def saved_figures(monkeypatch):
    import lisan_deploy.report.figures as figures

    saved = []
    monkeypatch.setattr(figures, "save_figure", lambda fig, path, dpi=110: saved.append(fig))
    return saved


def test_curves_of_many_models_are_small_multiples_and_of_few_one_panel(tmp_path, saved_figures):
    from lisan_deploy.report.figures import FEW_MODELS, curves_figure

    models = ["lisan", "popsan", "popsan-sr", "popsan-li", "dan", "popsan,recipe=popsan", "popsan,coding=pop-poisson"]
    many = [Group(m, "hopper", m.split(",")[0], {}, [Curve(s, np.array([1000, 2000]), np.array([10.0 * i, 20.0 + s]))
                                                    for s in (0, 1)]) for i, m in enumerate(models)]
    curves_figure(many, tmp_path / "c.png", "Learning curves")
    fig, = saved_figures
    shown = [ax for ax in fig.axes if ax.axison]
    assert len(shown) == len(models) > FEW_MODELS and len(fig.axes) == 8  # 2 rows of 4, one left empty
    assert [ax.get_title() for ax in shown] == [f"{m} on hopper" for m in models]
    for ax in shown:
        assert ax.get_xlabel() == "environment steps" and "evaluation return" in ax.get_ylabel()
        assert ax.get_legend() is not None
    assert len({ax.get_ylim() for ax in shown}) == 1  # one y range: the panels compare
    w, h = fig.get_size_inches() * 110
    assert w >= 1600 and h >= 700, (w, h)
    saved_figures.clear()
    curves_figure(many[:3] + [Group("lisan", "Pendulum-v1", "lisan", {}, [many[0].curves[0]])], tmp_path / "d.png",
                  "Learning curves")
    fig, = saved_figures
    assert [ax.get_title() for ax in fig.axes] == ["Learning curves: hopper", "Learning curves: Pendulum-v1"]
    assert len(fig.axes[0].get_legend().get_texts()) == 3


def test_fig2_gives_every_neuron_a_voltage_scale(tmp_path, saved_figures):
    from lisan_deploy.report.figures import neuron_figure

    neuron_figure(tmp_path / "n.png")
    fig, = saved_figures
    assert len(fig.axes) == 6  # input, LIF, four LISN neurons
    assert fig.axes[0].get_ylabel() == "input x(t)" and "LIF voltage V(t)" in fig.axes[1].get_ylabel()
    for i, ax in enumerate(fig.axes[2:]):
        assert ax.get_ylabel() == f"LISN {i + 1}\nvoltage V(t)"
        ticks = [t for t in ax.get_yticks() if ax.get_ylim()[0] <= t <= ax.get_ylim()[1]]
        assert len(ticks) >= 2 and min(ticks) <= 0.0 and max(ticks) >= 1.0, ticks  # a scale, not neuron names
        assert any(line.get_ydata()[0] == 0.5 for line in ax.lines if len(line.get_ydata()) == 2)  # threshold
    assert fig.axes[-1].get_xlabel() == "timestep t"
