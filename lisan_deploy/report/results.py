"""A sweep's learning curves, grouped by model and environment, and Table 2 as the paper defines it.

A `lisan-train --seeds` group folder (group.json and one run folder s<seed>/ per seed) reads as a sweep
of one model: its seeds.

Table 2 of the LISAN paper: for each model and environment, the maximum over evaluations of the
evaluation return averaged over seeds. Each evaluation is the mean return of 10 deterministic
episodes (lisan-train's curve.csv). The average over seeds is taken at the steps every seed has
reached, so a sweep still running is reported over its common steps (and says which).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lisan_deploy.errors import LisanError
from lisan_deploy.stats import mean_interval

# Table 2 of the paper (maximum average return over 10 seeds, 1M steps), keyed by preset and task.
PAPER_TABLE2 = {
    "dan": {"ant": 5038, "halfcheetah": 10588, "walker2d": 4745, "hopper": 3685},
    "popsan": {"ant": 5736, "halfcheetah": 10899, "walker2d": 5605, "hopper": 3772},
    "popsan-sr": {"ant": 5799, "halfcheetah": 11295, "walker2d": 5379, "hopper": 3590},
    "popsan-li": {"ant": 5811, "halfcheetah": 11170, "walker2d": 5816, "hopper": 3675},
    "lisan": {"ant": 5965, "halfcheetah": 11893, "walker2d": 5901, "hopper": 3781},
}
PAPER_TASKS = {"hopper-v5": "hopper", "halfcheetah-v5": "halfcheetah", "walker2d-v5": "walker2d", "ant-v5": "ant"}


def task_of(env: str) -> str:
    """`Hopper-v5` or `hopper` -> `hopper` (the paper's column); anything else as it is."""
    return PAPER_TASKS.get(env.lower(), env.lower())


@dataclass
class Curve:
    """One seed's learning curve: evaluation steps and returns (mean over the evaluation's episodes)."""

    seed: int
    steps: np.ndarray
    returns: np.ndarray
    # Shares of output neurons silent / firing at every timestep at each evaluation (NaN: not recorded).
    silent: np.ndarray | None = None
    saturated: np.ndarray | None = None
    # Actions whose whole population is constant at each evaluation (NaN: not recorded).
    dead_actions: np.ndarray | None = None


@dataclass
class Group:
    """All seeds of one model on one environment."""

    model: str
    env: str
    preset: str
    axes: dict
    curves: list[Curve]
    coding: str | None = None  # the input coding its runs trained with (run.json), where known

    def common(self) -> tuple[np.ndarray, np.ndarray]:
        """The steps every seed has evaluated, and the returns there: (steps,), (seeds, steps)."""
        steps = self.curves[0].steps
        for c in self.curves[1:]:
            steps = np.intersect1d(steps, c.steps)
        table = np.array([[c.returns[np.searchsorted(c.steps, s)] for s in steps] for c in self.curves])
        return steps, table.reshape(len(self.curves), len(steps))

    def max_average(self) -> tuple[float, int] | None:
        """Table 2's figure: max over common steps of the mean over seeds, and the step it is at."""
        steps, table = self.common()
        if len(steps) == 0:
            return None
        mean = table.mean(axis=0)
        i = int(np.argmax(mean))
        return float(mean[i]), int(steps[i])

    def best_per_seed(self) -> np.ndarray:
        return np.array([c.returns.max() for c in self.curves])


def read_curve(path: Path, seed: int) -> Curve | None:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return None
    steps = np.array([int(r["step"]) for r in rows])
    order = np.argsort(steps, kind="stable")

    def column(name: str) -> np.ndarray:
        return np.array([float(r.get(name) or "nan") for r in rows])[order]

    return Curve(seed, steps[order], column("eval_return"), column("out_never"), column("out_always"),
                 column("out_dead_actions"))


def run_coding(run_dir: Path) -> str | None:
    """The input coding a run trained with (its run.json), or None where that is not readable."""
    try:
        return str(json.loads((run_dir / "run.json").read_text())["actor"]["coding"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def trial_finished(sweep_dir: Path, name: str) -> bool:
    """Whether lisan-sweep marked the trial done (in its own status.json, or its group's with batched seeds)."""
    for folder in (sweep_dir / name, (sweep_dir / name).parent):
        try:
            return json.loads((folder / "status.json").read_text()).get("state") == "done"
        except (OSError, ValueError, AttributeError):
            continue
    return False


GROUP_FILE = "group.json"  # training/resume_state.py's: a `lisan-train --seeds` folder


def read_group(group_dir: Path, finished_only: bool = False) -> tuple[list[Group], list[str]]:
    """A `lisan-train --seeds` group folder (group.json, one run folder s<seed>/ per seed) as one model's
    seeds: [its Group] (none if no seed has an evaluation) and the seeds left out, as read_sweep."""
    path = group_dir / GROUP_FILE
    try:
        meta = json.loads(path.read_text())
        seeds = [int(seed) for seed in meta["seeds"]]
        run = meta["run"]
        preset, env, total = str(run["actor"]["preset"]), str(run["loop"]["env"]), int(run["loop"]["total_steps"])
        recipe = str(run.get("recipe") or "paper")
    except (OSError, ValueError, KeyError, TypeError):
        raise LisanError(f"{path}: not a readable lisan-train seed group") from None
    model = preset if recipe == "paper" else f"{preset},recipe={recipe}"
    group = Group(model, env, preset, {} if recipe == "paper" else {"recipe": recipe}, [],
                  run_coding(group_dir / f"s{seeds[0]}") if seeds else None)
    missing = []
    for seed in seeds:
        curve_path = group_dir / f"s{seed}" / "curve.csv"
        curve = read_curve(curve_path, seed) if curve_path.exists() else None
        if curve is None or (finished_only and int(curve.steps[-1]) < total):
            missing.append(f"s{seed}")
            continue
        group.curves.append(curve)
    return ([group] if group.curves else []), missing


class NoSweep(LisanError):
    """The folder holds neither a sweep nor a seed group."""


def read_sweep(sweep_dir: str | Path, finished_only: bool = False) -> tuple[list[Group], list[str]]:
    """The sweep's groups (in the grid's order) and the trials left out: those with no evaluation yet,
    and with `finished_only` those not finished. A `lisan-train --seeds` group folder (group.json) reads as
    a sweep of one model (read_group)."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.exists():
        raise LisanError(f"no such folder: {sweep_dir}")
    if not sweep_dir.is_dir():
        raise LisanError(f"{sweep_dir} is a file: "
                         "give the sweep's folder (the one lisan-sweep wrote, holding sweep.json)")
    path = sweep_dir / "sweep.json"
    if not path.exists() and (sweep_dir / GROUP_FILE).exists():
        return read_group(sweep_dir, finished_only)
    try:
        sweep = json.loads(path.read_text())
        trials = sweep["trials"] if sweep.get("format") == "lisan-sweep" else None
    except FileNotFoundError:
        raise NoSweep(f"{sweep_dir} holds no sweep (no sweep.json) and no seed group (no group.json): run a sweep "
                      "there first (lisan-sweep), or train a seed group there") from None
    except (ValueError, KeyError, TypeError):
        trials = None
    if trials is None:
        raise LisanError(f"{path}: not a lisan-sweep file")
    groups: dict[tuple[str, str], Group] = {}
    missing = []
    for t in trials:
        curve_path = sweep_dir / t["name"] / "curve.csv"
        curve = read_curve(curve_path, int(t["seed"])) if curve_path.exists() else None
        if curve is None or (finished_only and not trial_finished(sweep_dir, t["name"])):
            missing.append(t["name"])
            continue
        key = (t["model"], t["env"])
        if key not in groups:
            axes = dict(t["axes"])
            groups[key] = Group(t["model"], t["env"], t["preset"], axes, [],
                                run_coding(sweep_dir / t["name"]) or axes.get("coding"))
        groups[key].curves.append(curve)
    return list(groups.values()), missing


@dataclass
class Table2Row:
    model: str
    env: str
    seeds: int
    max_average: float | None
    at_step: int | None
    common_until: int
    best_mean: float
    best_std: float  # sample std over seeds (ddof 1); 0 for one seed
    paper: int | None
    best_ci: tuple[float, float] | None = None  # 95 % bootstrap interval of best_mean (seeds resampled)
    best_worst: float | None = None  # the lowest seed's best


def table2(groups: list[Group]) -> list[Table2Row]:
    rows = []
    for g in groups:
        best = g.best_per_seed()
        steps, _ = g.common()
        ma = g.max_average()
        rows.append(Table2Row(g.model, g.env, len(g.curves), None if ma is None else ma[0],
                              None if ma is None else ma[1], int(steps[-1]) if len(steps) else 0,
                              float(best.mean()), float(best.std(ddof=1)) if len(best) > 1 else 0.0,
                              PAPER_TABLE2.get(g.model, {}).get(task_of(g.env)),
                              tuple(mean_interval(best)) if len(best) > 1 else None, float(best.min())))
    return rows


def table2_csv(rows: list[Table2Row]) -> str:
    """Table 2 as CSV (RFC 4180: a model named with its axes, `popsan,recipe=popsan`, is quoted)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["model", "env", "seeds", "max_average_return", "at_step", "common_steps_until",
                     "best_per_seed_mean", "best_per_seed_std", "paper", "best_per_seed_ci_low",
                     "best_per_seed_ci_high", "best_per_seed_min"])
    for r in rows:
        writer.writerow([r.model, r.env, r.seeds, "" if r.max_average is None else f"{r.max_average:.1f}",
                         "" if r.at_step is None else r.at_step, r.common_until, f"{r.best_mean:.1f}",
                         f"{r.best_std:.1f}", "" if r.paper is None else r.paper,
                         *(("", "") if r.best_ci is None else (f"{r.best_ci[0]:.1f}", f"{r.best_ci[1]:.1f}")),
                         "" if r.best_worst is None else f"{r.best_worst:.1f}"])
    return out.getvalue()


def markdown_grid(rows: list, text) -> str:
    """A Markdown table of models x environments, each cell `text(row)` (`text(None)` where none)."""
    models = list(dict.fromkeys(r.model for r in rows))
    envs = list(dict.fromkeys(r.env for r in rows))
    cell = {(r.model, r.env): r for r in rows}
    head = "| model | " + " | ".join(envs) + " |\n|---|" + "---|" * len(envs) + "\n"
    return head + "".join("| " + m + " | " + " | ".join(text(cell.get((m, e))) for e in envs) + " |\n"
                          for m in models)


def table2_markdown(rows: list[Table2Row]) -> str:
    """Two tables, models x environments: the paper's figure, then each seed's best as mean +- std."""
    def paper_figure(r):
        if r is None or r.max_average is None:
            return ""
        paper = "" if r.paper is None else f"; paper {r.paper:,}"
        return f"{r.max_average:,.1f} ({seeds(r)}, at {r.at_step:,}{paper})"

    def seeds(r):
        return "1 seed" if r.seeds == 1 else f"{r.seeds} seeds"

    def best(r):
        if r is None:
            return ""
        if r.seeds == 1:
            return f"{r.best_mean:,.1f} (1 seed)"
        return (f"{r.best_mean:,.1f} ± {r.best_std:,.1f} (95 % CI {r.best_ci[0]:,.1f}-{r.best_ci[1]:,.1f}; "
                f"lowest seed {r.best_worst:,.1f})")

    until = sorted({r.common_until for r in rows})
    span = f"{until[0]:,}" if len(until) == 1 else f"{until[0]:,}-{until[-1]:,}"
    return ("Maximum average return (Table 2's definition: the maximum over evaluations of the return averaged "
            f"over seeds; evaluations up to step {span}, each the mean of the run's evaluation episodes; the paper's "
            "figures are over 10 seeds and 1M steps):\n\n"
            + markdown_grid(rows, paper_figure)
            + "\nEach seed's best evaluation, mean ± std over seeds (sample std; the seed mean's 95 % bootstrap "
              "interval, seeds resampled; the lowest seed's best):\n\n" + markdown_grid(rows, best))


# Every output neuron silent or saturated, up to the 4-decimal rounding of curve.csv (a live neuron in a
# population of up to 1,000 leaves at least 0.001).
DEAD = 1 - 2e-4


@dataclass
class PopulationRow:
    """The output population of one model on one environment: its shares of silent and saturated neurons
    at each seed's last evaluation (means over seeds), and at how many evaluations it was dead (every
    output neuron silent or saturated: the decoder sees the same rates, so the actor gives the same
    action, whatever the observation), and at how many of the evaluations that record it an action was
    dead (its whole population constant: one value of that action whatever the observation)."""

    model: str
    env: str
    seeds: int
    silent: float
    saturated: float
    dead: int
    evaluations: int
    dead_action_evaluations: int = 0
    action_evaluations: int = 0  # evaluations that record out_dead_actions


def population(groups: list[Group]) -> list[PopulationRow]:
    """One row per group whose curves record the output population (spiking actors)."""
    rows = []
    for g in groups:
        recorded = []  # (silent, saturated) per seed, over the evaluations that recorded both
        for c in g.curves:
            if c.silent is None:
                continue
            ok = ~(np.isnan(c.silent) | np.isnan(c.saturated))
            if ok.any():
                recorded.append((c.silent[ok], c.saturated[ok]))
        if not recorded:
            continue
        actions = [c.dead_actions[~np.isnan(c.dead_actions)] for c in g.curves if c.dead_actions is not None]
        rows.append(PopulationRow(g.model, g.env, len(recorded),
                                  float(np.mean([never[-1] for never, _ in recorded])),
                                  float(np.mean([always[-1] for _, always in recorded])),
                                  int(sum(((never + always) >= DEAD).sum() for never, always in recorded)),
                                  int(sum(len(never) for never, _ in recorded)),
                                  int(sum((a > 0).sum() for a in actions)), int(sum(len(a) for a in actions))))
    return rows


def population_markdown(rows: list[PopulationRow]) -> str:
    """Models x environments: silent / saturated at the last evaluation, and the dead evaluations."""
    if not rows:
        return ""

    def text(r):
        if r is None:
            return ""
        actions = (f"; an action dead at {r.dead_action_evaluations} of {r.action_evaluations}"
                   if r.action_evaluations else "")
        return f"{r.silent:.1%} / {r.saturated:.1%}; dead at {r.dead} of {r.evaluations} evaluations{actions}"

    return ("Output population: shares of output neurons silent / firing at every timestep (on the last 1,000 "
            "stored observations) at each seed's last evaluation, mean over seeds; dead: every output neuron "
            "silent or saturated, so that the actor gives one and the same action on all of them; an action "
            "dead: every neuron of one action's population with one spike count for every observation, where "
            "the curves record it:\n\n"
            + markdown_grid(rows, text))
