"""How often a spiking actor's output population dies early in training, seed by seed.

Trains N seeds of one lisan-train configuration to --steps (default 40k: the deaths in the Table 2
record happen between steps 20k and 30k) and reports, per seed, whether the output population is dead
at each --check step (an action dimension whose every output neuron has one spike count for every one of
the last 1,000 stored observations: out_dead_actions in curve.csv), the return there and the best return.
Every 500 steps each seed also records training/diagnostics.py's measurements (surrogate mass,
voltages, drive, decoder weights, gradients, the critic's action gradient) in diagnostics.csv.

    python benchmarks/dead_outputs.py runs/dead/lisan --seeds 0-9 -- --preset lisan --actor-lr 1e-4
    python benchmarks/dead_outputs.py runs/dead/lisan --report-only      # the table of a folder as it is
    python benchmarks/dead_outputs.py runs/dead/lisan --seeds 0-9        # started again: resumes every seed

OUT/bench.json records the flags; OUT/s<seed>/ is each seed's lisan-train run folder (resumable: a
killed benchmark started again continues every unfinished seed from its resume.pt). --jobs seeds train
at once, one torch thread each. The table goes to stdout and, with --json, to a file.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import json
import multiprocessing
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.atomic import make_folder, write_text_atomic
from lisan_deploy.cli import count, parse_seeds, run_main
from lisan_deploy.errors import LisanError
from report import add_json_flag, print_report

BENCH_FILE = "bench.json"
DIAGNOSTICS = "diagnostics.csv"
DEAD = 0.9999  # out_never + out_always at or above this: every output neuron silent or saturated


def read_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return [{k: (float(v) if v not in ("", None) else None) for k, v in row.items()} for row in csv.DictReader(f)]


class DiagnosticsLog:
    """A lisan-train observer: training/diagnostics.py's measurements every call, into diagnostics.csv
    (rewritten atomically; rows past the step a resumed run restarts from are dropped)."""

    def __init__(self, path: Path, start_step: int):
        self.path = path
        self.rows = [r for r in read_rows(path) if r["step"] <= start_step]

    def __call__(self, trainer) -> None:
        from lisan_deploy.training.diagnostics import actor_diagnostics
        from lisan_deploy.training.evaluate import DEAD_SAMPLE

        if self.rows and self.rows[-1]["step"] >= trainer.step:
            return
        obs = trainer.seats[0].buffer.recent_obs(DEAD_SAMPLE)
        row = {"step": trainer.step, "updates": trainer.agent.updates}
        row.update(actor_diagnostics(trainer.agent.actor.member(0), trainer.agent.critic.member(0), obs))
        self.rows.append(row)
        import io

        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=list(self.rows[-1]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        write_text_atomic(self.path, out.getvalue())


def last_step(run_dir: Path) -> int:
    rows = read_rows(run_dir / "curve.csv")
    return int(rows[-1]["step"]) if rows else 0


def train_seed(run_dir: str, seed: int, flags: list[str], steps: int, observe_every: int = 500) -> int:
    """Train (or resume) one seed's run folder to `steps`, recording diagnostics. Runs in a worker."""
    from lisan_deploy.cli.train import build_parser, given_options, prepare

    run_dir = Path(run_dir)
    if last_step(run_dir) >= steps:
        return seed
    if (run_dir / "run.json").exists():
        argv = ["--resume", str(run_dir), "--quiet"]
    else:
        argv = [*flags, "--seed", str(seed), "--steps", str(steps), "--out", str(run_dir), "--threads", "1", "--quiet"]
    parser = build_parser()
    args = parser.parse_args(argv)
    trainer = prepare(args, given_options(parser, args))
    trainer.observer = DiagnosticsLog(run_dir / DIAGNOSTICS, trainer.step)
    trainer.observe_every = observe_every
    trainer.train(progress=False)
    return seed


def dead_action_count(curve_row: dict, diagnostics_row: dict | None, act_dim: int, pop: int) -> int | None:
    """How many action dimensions have a dead population (every neuron one spike count for every
    state: that joint never moves; evaluate.OutputHealth) at one evaluation, or None where the record
    cannot say. From curve.csv's or diagnostics.csv's out_dead_actions; for records without it, exact
    where the number of constant neurons decides (all constant: every action dead; fewer than one
    population of `pop`: none), else its action std of exactly 0 (every action dead)."""
    for row in (curve_row, diagnostics_row):
        if row is not None and row.get("out_dead_actions") is not None:
            return int(row["out_dead_actions"])
    for row in (curve_row, diagnostics_row):
        if row is not None and row.get("out_constant") is not None:
            if row["out_constant"] >= DEAD:
                return act_dim
            if round(row["out_constant"] * act_dim * pop) < pop:  # the share is stored to 4 digits
                return 0
    if diagnostics_row is not None and diagnostics_row.get("act_std") == 0.0:
        return act_dim
    return None


ROLLOUT_MARK = "*"  # a cell judged on the actor's own rollout, not on the stored observations


def dead_actions_of_run(run_dir: Path) -> tuple[int, bool] | None:
    """A run's dead action dimensions at its last evaluation, for records that predate out_dead_actions,
    and whether they were judged on a rollout. As training judges them (the last 1,000 stored
    observations) where resume.pt's replay buffer is of latest.pt's step; else on 1,000 steps of
    latest.pt's own deterministic actions. None without latest.pt."""
    import torch

    from lisan_deploy.training.buffer import ReplayBuffer
    from lisan_deploy.training.checkpoint import load_actor
    from lisan_deploy.training.evaluate import DEAD_SAMPLE, output_saturation
    from output_voltages import visited_observations

    if not (run_dir / "latest.pt").is_file():
        return None
    actor, ckpt = load_actor(str(run_dir / "latest.pt"))
    actor.eval()
    state = torch.load(run_dir / "resume.pt", map_location="cpu", weights_only=True) \
        if (run_dir / "resume.pt").is_file() else {}
    if state.get("step") == ckpt["step"]:
        saved = state["buffer"]
        buffer = ReplayBuffer(saved["obs"].shape[1], saved["act"].shape[1], saved["capacity"])
        buffer.load_state_dict(saved)
        return output_saturation(actor, buffer.recent_obs(DEAD_SAMPLE)).dead_actions, False
    with torch.random.fork_rng():
        obs = visited_observations(actor, ckpt["env_id"], DEAD_SAMPLE, seed=1)
    return output_saturation(actor, obs).dead_actions, True


def seed_summary(run_dir: Path, checks: list[int]) -> dict:
    """At each check step: `dead` (one action for every state), `silent_saturated` (every output neuron
    silent or firing at every timestep: the stricter criterion), the shares behind it, the action's spread
    over states (diagnostics' act_std: near 0, a population that counts as alive still gives nearly one
    action), and the return."""
    rows = {int(r["step"]): r for r in read_rows(run_dir / "curve.csv")}
    diagnostics = {int(r["step"]): r for r in read_rows(run_dir / DIAGNOSTICS)}
    out = {"dead": {}, "dead_actions": {}, "silent_saturated": {}, "return": {}, "silent": {}, "saturated": {},
           "action_std": {}, "on_rollout": []}
    if not rows:  # a seed not started yet
        return {**out, "best": None, "reached": 0}
    actor = json.loads((run_dir / "run.json").read_text())["actor"]
    for step in checks:
        r = rows.get(step)
        if r is None or r["out_never"] is None:
            continue
        dead_actions = dead_action_count(r, diagnostics.get(step), actor["act_dim"], actor["decoder_pop"])
        if dead_actions is None and step == max(rows):
            judged = dead_actions_of_run(run_dir)
            if judged is not None:
                dead_actions = judged[0]
                if judged[1]:
                    out["on_rollout"].append(step)
        out["silent_saturated"][step] = r["out_never"] + r["out_always"] >= DEAD
        out["dead_actions"][step] = dead_actions
        out["dead"][step] = None if dead_actions is None else dead_actions > 0
        out["return"][step] = r["eval_return"]
        out["silent"][step], out["saturated"][step] = r["out_never"], r["out_always"]
        out["action_std"][step] = (diagnostics.get(step) or {}).get("act_std")
    out["best"] = max((r["eval_return"] for r in rows.values()), default=None)
    out["reached"] = max(rows, default=0)
    return out


def dead_cell(dead_actions: int | None, on_rollout: bool) -> str:
    cell = "?" if dead_actions is None else "alive" if dead_actions == 0 else f"dead ({dead_actions})"
    return (cell + (ROLLOUT_MARK if on_rollout else " ")).rjust(9)


def report(out_dir: Path, seeds: list[int], checks: list[int], flags: list[str]) -> tuple[str, dict]:
    per_seed = {s: seed_summary(out_dir / f"s{s}", checks) for s in seeds}
    last = checks[-1]
    head = "seed  " + "  ".join(f"{c / 1000:g}k ".rjust(9) for c in checks) + \
        f"  silent/saturated@{last / 1000:g}k  action std@{last / 1000:g}k  return@{last / 1000:g}k      best"
    lines = [f"{' '.join(flags) or 'lisan-train defaults'}; {len(seeds)} seeds",
             "dead: an action dimension whose every output neuron has one spike count for every state "
             "(that joint never moves; the number of dead actions in brackets)",
             head]
    for s, r in per_seed.items():
        cells = [dead_cell(r["dead_actions"][c], c in r["on_rollout"]) if c in r["dead"] else "-".rjust(9)
                 for c in checks]
        sat = f"{r['silent'][last]:.0%}/{r['saturated'][last]:.0%}" if last in r["silent"] else "-"
        ret = f"{r['return'][last]:.1f}" if last in r["return"] else "-"
        spread = r["action_std"].get(last)
        spread = "-" if spread is None else f"{spread:.4f}"
        best = f"{r['best']:.1f}" if r["best"] is not None else "-"
        lines.append(f"{s:>4}  " + "  ".join(cells) + f"  {sat:>21}  {spread:>14}  {ret:>10}  {best:>8}")
    reached = {c: sum(c in r["dead"] for r in per_seed.values()) for c in checks}
    dead = {c: sum(bool(r["dead"].get(c)) for r in per_seed.values()) for c in checks}
    strict = {c: sum(bool(r["silent_saturated"].get(c)) for r in per_seed.values()) for c in checks}
    unknown = {c: sum(c in r["dead"] and r["dead"][c] is None for r in per_seed.values()) for c in checks}
    lines.append("dead: " + ", ".join(f"{dead[c]} of {reached[c]} at {c / 1000:g}k"
                                      + (f" ({unknown[c]} unknown)" if unknown[c] else "") for c in checks))
    if any(r["on_rollout"] for r in per_seed.values()):
        lines.append(f"{ROLLOUT_MARK} judged from latest.pt on {1000:,} steps of its own deterministic actions "
                     "(a record without out_dead_actions and without the replay buffer of that step)")
    lines.append("every output neuron silent or firing at every timestep: " +
                 ", ".join(f"{strict[c]} of {reached[c]} at {c / 1000:g}k" for c in checks))
    done = [r for r in per_seed.values() if last in r["return"]]
    if done:
        import numpy as np

        rets = np.array([r["return"][last] for r in done])
        lines.append(f"return at {last / 1000:g}k: mean {rets.mean():.1f}, median {np.median(rets):.1f} "
                     f"over {len(done)} seeds (each the mean of the evaluation's episodes)")
    results = {"flags": flags, "checks": checks,
               "seeds": {str(s): {k: ({str(c): v for c, v in r[k].items()} if isinstance(r[k], dict) else r[k])
                                  for k in r} for s, r in per_seed.items()},
               "dead": {str(c): dead[c] for c in checks}, "silent_saturated": {str(c): strict[c] for c in checks},
               "reached": {str(c): reached[c] for c in checks}, "unknown": {str(c): unknown[c] for c in checks}}
    return "\n".join(lines), results


# The panels of --plot: (title, y label, [(diagnostics column, line style label)], log scale).
PANELS = [
    ("output neurons that carry no state", "share of output neurons",
     [("out_constant", "same spike count for every state"), ("out_dead_neurons", "silent or firing at every step")],
     False),
    ("surrogate mass", "share of voltages in |V - Vth| < w",
     [("l3_in_window", "output layer"), ("l2_in_window", "hidden 2"), ("l1_in_window", "hidden 1")], False),
    ("output layer voltage", "V (threshold 0.5)", [("out_v_mean", "mean"), ("out_v_std", "std")], False),
    ("the actor's state dependence", "std of the action over states", [("act_std", "")], False),
    ("actor gradient (TD3 loss)", "norm", [("grad_out", "output layer W"), ("grad_in", "first layer W")], True),
    ("critic's action gradient dQ/da", "share / agreement",
     [("dqda_agreement", "agreement over states"), ("dqda_outward", "pushes outward")], False),
]


def plot_diagnostics(out_dir: Path, seeds: list[int], path: Path, title: str, first_step: int = 0) -> None:
    """diagnostics.csv of `seeds` over training, one colour per seed, one panel per quantity."""
    from lisan_deploy.plotting import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(12, 10), sharex=True)
    styles = ["-", "--", ":"]
    for i, seed in enumerate(seeds):
        rows = [r for r in read_rows(out_dir / f"s{seed}" / DIAGNOSTICS) if r["step"] >= first_step]
        if not rows:
            raise LisanError(f"{out_dir / f's{seed}'} has no {DIAGNOSTICS}")
        steps = [r["step"] / 1000 for r in rows]
        for ax, (name, ylabel, columns, log) in zip(axes.flat, PANELS):
            for style, (column, label) in zip(styles, columns):
                if column not in rows[0]:
                    continue
                values = [r[column] for r in rows]
                ax.plot(steps, values, style, color=f"C{i}", lw=1.3,
                        label=f"s{seed}" + (f": {label}" if label else ""))
            ax.set_title(name)
            ax.set_ylabel(ylabel)
            ax.set_yscale("log" if log else "linear")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("environment steps (thousands; updates start at the end of the random actions)")
    for ax in axes.flat:
        ax.legend(fontsize=7, loc="best")
    fig.suptitle(title)
    save_figure(fig, path)


DEFAULTS = {"steps": 40_000, "checks": [20_000, 30_000, 40_000], "diagnose_every": 500}


def open_bench(out_dir: Path, args, flags: list[str]) -> dict:
    """The benchmark's record in OUT: written on the first start, checked against on later ones (what
    was not given is taken from it)."""
    path = out_dir / BENCH_FILE
    given = {"steps": args.steps, "checks": args.check, "diagnose_every": args.diagnose_every}
    given = {k: v for k, v in given.items() if v is not None}
    if flags:
        given["flags"] = flags
    if path.is_file():
        have = {**DEFAULTS, **json.loads(path.read_text())}
        clash = [k for k, v in given.items() if have.get(k) != v]
        if clash:
            raise LisanError(f"{out_dir} holds a benchmark with other {', '.join(clash)} "
                             f"({ {k: have[k] for k in clash} }): give another folder")
        return have
    if args.report_only:
        raise LisanError(f"{out_dir} holds no dead-output benchmark ({BENCH_FILE})")
    record = {"flags": [], **DEFAULTS, **given}
    make_folder(out_dir)
    write_text_atomic(path, json.dumps(record, indent=2) + "\n")
    return record


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    flags = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[:argv.index("--")] if "--" in argv else argv
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                usage="dead_outputs.py OUT [--seeds S] [--steps N] [--jobs J] [-- lisan-train flags]")
    p.add_argument("out", type=Path, help="the benchmark's folder (one lisan-train run folder per seed)")
    p.add_argument("--seeds", default="0-9", help="seeds: a range 0-9 or a list 0,3,5")
    p.add_argument("--steps", type=count(1), default=None, help="environment steps per seed (default: 40000)")
    p.add_argument("--check", type=count(1), nargs="+", default=None,
                   help="evaluation steps at which the table says whether the output population is dead "
                        "(default: 20000 30000 40000)")
    p.add_argument("--jobs", type=count(1), default=2, help="seeds trained at once (one torch thread each)")
    p.add_argument("--diagnose-every", type=count(1), default=None,
                   help="steps between two diagnostics.csv rows (default: 500; 50 to see the first updates)")
    p.add_argument("--report-only", action="store_true", help="train nothing: the table of the folder as it is")
    p.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="also draw the diagnostics of --plot-seeds over training into PNG")
    p.add_argument("--plot-seeds", default=None, help="the seeds --plot draws (default: the first two of --seeds)")
    p.add_argument("--title", default=None, help="the plot's title (default: the flags)")
    p.add_argument("--plot-from", type=count(0), default=0, metavar="STEP", help="the plot's first step")
    add_json_flag(p)
    args = p.parse_args(own)
    seeds = parse_seeds(args.seeds)
    bench = open_bench(args.out, args, flags)
    flags, args.steps, args.check = bench["flags"], bench["steps"], bench["checks"]
    if not args.report_only:
        train_all(args.out, seeds, flags, args.steps, args.jobs, args.check, bench["diagnose_every"])
    table, results = report(args.out, seeds, args.check, flags)
    print_report(table, results, args.json)
    if args.plot is not None:
        plot_seeds = parse_seeds(args.plot_seeds) if args.plot_seeds else seeds[:2]
        plot_diagnostics(args.out, plot_seeds, args.plot, args.title or " ".join(flags), args.plot_from)
    return 0


def train_all(out_dir: Path, seeds: list[int], flags: list[str], steps: int, jobs: int, checks: list[int],
              observe_every: int) -> None:
    pending = [s for s in seeds if last_step(out_dir / f"s{s}") < steps]
    print(f"{len(seeds) - len(pending)} of {len(seeds)} seeds already finished; training {len(pending)}, "
          f"{jobs} at a time", file=sys.stderr, flush=True)
    ctx = multiprocessing.get_context("spawn")
    started = time.perf_counter()
    with concurrent.futures.ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
        futures = {pool.submit(train_seed, str(out_dir / f"s{s}"), s, flags, steps, observe_every): s for s in pending}
        seen = {s: last_step(out_dir / f"s{s}") for s in pending}
        while futures:
            done, _ = concurrent.futures.wait(futures, timeout=30, return_when=concurrent.futures.FIRST_COMPLETED)
            for s in list(seen):
                step = last_step(out_dir / f"s{s}")
                if step != seen[s]:
                    seen[s] = step
                    r = seed_summary(out_dir / f"s{s}", sorted({*checks, step}))
                    dead = {True: "dead", False: "alive", None: "?"}[r["dead"].get(step)]
                    print(f"[{time.perf_counter() - started:7.0f} s] s{s} at step {step}: output {dead}, "
                          f"return {r['return'].get(step, float('nan')):.1f}", file=sys.stderr, flush=True)
            for f in done:
                s = futures.pop(f)
                f.result()  # a failed seed stops the benchmark with its error
                seen.pop(s, None)


if __name__ == "__main__":
    sys.exit(run_main("dead_outputs.py", main))
