"""The main job end to end: a spiking actor -> int8 netlist + integer ONNX -> closed loop on Hopper.

    python examples/demo.py [--steps N] [--episodes N]

Uses the shipped actor (examples/hopper-lisan/actor.pt) when present; otherwise trains a `lisan`
actor briefly with lisan-train (a short run: the point is the pipeline, not the return). Then it
exports the actor with `lisan-export --int8`, runs the numpy fixed-point engine and the float actor
on the same seeded Hopper episodes, and prints a table. Exits non-zero if any stage fails.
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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=6000, help="training steps when no shipped actor exists")
    p.add_argument("--episodes", type=int, default=3, help="seeded evaluation episodes per actor")
    p.add_argument("--out", default=str(ROOT / "runs" / "demo"), help="output directory")
    args = p.parse_args()
    out = Path(args.out)
    t0 = time.perf_counter()

    from exporters.cli import main as export_main
    from exporters.fidelity import episode_returns
    from runtime.engine import Engine
    from training.checkpoint import load_actor
    from training.cli import main as train_main
    from training.evaluate import torch_policy

    if SHIPPED.exists():
        ckpt = SHIPPED
        stage(f"using the shipped actor {ckpt.relative_to(ROOT)}")
    else:
        stage(f"no shipped actor: training lisan on Hopper-v5 for {args.steps} steps")
        run = out / "train"
        if (run / "run.json").exists():
            train_main(["--resume", str(run), "--steps", str(args.steps)])
        else:
            train_main(["--env", "hopper", "--preset", "lisan", "--steps", str(args.steps), "--start-steps", "2000",
                        "--eval-every", "3000", "--eval-episodes", "3", "--actor-lr", "1e-4", "--out", str(run)])
        ckpt = run / "latest.pt"

    stage("lisan-export --int8")
    if export_main([str(ckpt), "--int8", "--out-dir", str(out), "--name", "actor", "--calibration-episodes", "1"]) != 0:
        return 1
    netlist = out / "actor.int8.netlist.json"

    stage(f"closed loop on Hopper-v5, seeds 0..{args.episodes - 1}: float actor and fixed-point engine")
    actor, meta = load_actor(ckpt)
    seeds = range(args.episodes)
    float_returns = episode_returns(torch_policy(actor), meta["env_id"], seeds)
    engine = Engine(str(netlist))
    int_returns = episode_returns(engine.act, meta["env_id"], seeds)
    stats = engine.netlist.stats
    energy = stats["energy"]["horowitz45-int"]
    agreement = stats["fidelity_on_calibration"]["layers"][-1]["agreement"]

    stage("summary")
    rows = [
        ("float return (mean)", f"{float_returns.mean():.1f}"),
        ("fixed-point return (mean)", f"{int_returns.mean():.1f}"),
        ("output spike agreement", f"{100 * agreement:.2f}%"),
        ("SynOps per action", f"{stats['totals_per_inference']['synops']:.0f}"),
        ("energy per action (horowitz45-int)", f"{energy['snn_pj_per_inference'] / 1000:.2f} nJ"),
        ("dense ANN fp32 / int8 per action", f"{energy['ann_fp32_pj_per_inference'] / 1000:.2f} / "
                                              f"{energy['ann_int8_pj_per_inference'] / 1000:.2f} nJ"),
        ("netlist", str(netlist)),
        ("integer ONNX", str(out / "actor.int8.onnx")),
        ("wall time", f"{time.perf_counter() - t0:.0f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    return 0


if __name__ == "__main__":
    from lisan_deploy.cli import run_main

    sys.exit(run_main("demo", lambda argv: main()))
