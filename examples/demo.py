"""The main job end to end: a spiking actor -> int8 netlist + integer ONNX -> closed loop on Hopper, logged,
verified, priced.

    python examples/demo.py [--steps N] [--episodes N] [--out DIR]

Uses the shipped actor (examples/hopper-lisan/actor.pt) when present; otherwise trains a `lisan` actor
briefly with lisan-train (a short run: the point is the pipeline, not the return). Then, each stage a
command a user would type: lisan-export --int8, lisan-run (numpy engine, MCAP log), lisan-verify
against the float actor with --closed-loop, lisan-energy on the log, lisan-inspect. Ends with a table.
Exits non-zero if any stage fails.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "examples" / "hopper-lisan" / "actor.pt"


def stage(title: str) -> None:
    print(f"\n== {title}", flush=True)


def check(code: int, what: str) -> None:
    if code != 0:
        raise SystemExit(f"demo: {what} failed (exit {code})")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=6000, help="training steps when no shipped actor exists")
    p.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden sizes when training (default 256 256)")
    p.add_argument("--episodes", type=int, default=3, help="seeded closed-loop episodes")
    p.add_argument("--max-steps", type=int, default=1000, help="step cap per episode")
    p.add_argument("--checkpoint", default=None, help="use this actor checkpoint instead of the shipped one ('' trains one, even if one is shipped)")
    p.add_argument("--out", default=str(ROOT / "runs" / "demo"), help="output directory")
    args = p.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()

    from exporters.cli import main as export_main
    from exporters.verify import FloatReference, verify
    from exporters.verify import main as verify_main
    from lisan_deploy.netlist import load_netlist
    from runtime.cli import main as run_cli
    from runtime.energy_cli import main as energy_main
    from runtime.inspect_cli import main as inspect_main
    from runtime.mcap_read import read_run_log
    from training.cli import main as train_main

    if args.checkpoint or (args.checkpoint is None and SHIPPED.exists()):
        ckpt = Path(args.checkpoint) if args.checkpoint else SHIPPED
        stage(f"actor: {ckpt}")
    else:
        stage(f"no shipped actor: lisan-train --env hopper --preset lisan --steps {args.steps}")
        run = out / "train"
        extra = ["--hidden", *map(str, args.hidden)] if args.hidden else []
        if (run / "run.json").exists():
            check(train_main(["--resume", str(run), "--steps", str(args.steps), "--quiet"]), "lisan-train")
        else:
            check(train_main(["--env", "hopper", "--preset", "lisan", "--steps", str(args.steps), "--start-steps",
                              str(min(2000, args.steps // 2)), "--eval-every", str(args.steps), "--eval-episodes", "2",
                              "--actor-lr", "1e-4", "--quiet", "--out", str(run), *extra]), "lisan-train")
        ckpt = run / "latest.pt"

    stage("lisan-export --int8")
    check(export_main([str(ckpt), "--int8", "--out-dir", str(out), "--name", "actor", "--calibration-episodes", "1",
                       "--max-steps", str(args.max_steps)]), "lisan-export")
    netlist = out / "actor.int8.netlist.json"
    log_path = out / "run.mcap"

    stage(f"lisan-run --env hopper --episodes {args.episodes} (numpy engine, MCAP log)")
    check(run_cli([str(netlist), "--env", "hopper", "--episodes", str(args.episodes), "--max-steps",
                   str(args.max_steps), "--log", str(log_path), "--quiet"]), "lisan-run")

    stage("lisan-verify --closed-loop (float actor on the same observations and seeds)")
    check(verify_main([str(log_path), "--against", str(ckpt), "--closed-loop", "--plot", str(out / "verify.png")]),
          "lisan-verify")

    stage("lisan-energy --log (measured from the logged spikes)")
    check(energy_main([str(netlist), "--log", str(log_path), "--plot", str(out / "energy.png")]), "lisan-energy")

    stage("lisan-inspect")
    check(inspect_main([str(log_path), "--plot", str(out / "inspect.png")]), "lisan-inspect")

    # The final table, from the files the stages wrote.
    from lisan_deploy.rollout import episode_returns
    from lisan_deploy.energy import ENERGY_MODELS
    from runtime.energy_cli import measured_counts, report

    log = read_run_log(log_path)
    net = load_netlist(netlist)
    reference = FloatReference(ckpt, net)
    agreement = verify(log, reference)["layers"][-1]["agreement"]
    episodes = log.topic("/episode")
    float_returns = episode_returns(reference.policy(), net.provenance["env_id"], [e["seed"] for e in episodes],
                                    args.max_steps)
    stages, _, _ = measured_counts(net, log)
    energy = report(net, stages, ENERGY_MODELS["horowitz45-int"], 1.0, "log")
    int_return = sum(e["return"] for e in episodes) / len(episodes)
    rows = [
        ("float actor return (mean)", f"{float_returns.mean():.1f}"),
        ("fixed-point return (mean)", f"{int_return:.1f}"),
        ("output-layer spike agreement", f"{100 * agreement:.2f}%"),
        ("SynOps per action (measured)", f"{energy['totals']['synops_per_inference']:.0f}"),
        ("energy per action (horowitz45-int)", f"{energy['totals']['energy_pj_per_inference'] / 1000:.2f} nJ"),
        ("dense ANN fp32 / int8 per action", f"{energy['ann']['fp32_pj_per_inference'] / 1000:.2f} / "
                                              f"{energy['ann']['int8_pj_per_inference'] / 1000:.2f} nJ"),
        ("netlist / integer ONNX", f"{netlist} / {out / 'actor.int8.onnx'}"),
        ("MCAP log", str(log_path)),
        ("plots", f"{out / 'verify.png'}, {out / 'energy.png'}, {out / 'inspect.png'}"),
        ("wall time", f"{time.perf_counter() - t0:.0f} s"),
    ]
    stage("summary")
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    return 0


if __name__ == "__main__":
    from lisan_deploy.cli import run_main

    sys.exit(run_main("demo", lambda argv: main()))
