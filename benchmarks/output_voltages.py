"""Where a trained spiking actor's output voltages sit: their spread against the threshold, the share inside
the surrogate window, the share of output neurons whose spike count is the same for every state, and the
action dimensions whose whole population is constant (evaluate.OutputHealth: that joint never moves).

Each checkpoint acts in its own environment for `--steps` steps (deterministic actions, seeded resets), and
its output layer is traced on those observations. A population whose voltages run far from the threshold
passes little surrogate gradient, and neurons with one count for every state carry nothing, even while
the population as a whole is "alive" (docs/dead-outputs.md).

    python benchmarks/output_voltages.py runs/lisan-hopper-5seeds/hopper/lisan/s*/latest.pt [--steps 1000]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.cli import count  # noqa: E402
from report import add_json_flag, print_report  # noqa: E402


def visited_observations(actor, env_id: str, steps: int, seed: int) -> np.ndarray:
    """`steps` observations of `actor` acting deterministically, episodes reset from `seed` on."""
    import torch

    from lisan_deploy.envs import make_env

    env = make_env(env_id, seed=seed)
    obs, _ = env.reset()
    seen = []
    for _ in range(steps):
        seen.append(obs)
        with torch.no_grad():
            action = actor(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset()
    return np.asarray(seen, np.float32)


def output_voltages(path: str, steps: int, seed: int) -> dict:
    import torch

    from lisan_deploy.training.checkpoint import load_actor
    from lisan_deploy.training.evaluate import population_shares

    actor, ckpt = load_actor(path)
    actor.eval()
    cfg = actor.config
    with torch.no_grad():
        trace = actor.trace(torch.as_tensor(visited_observations(actor, ckpt["env_id"], steps, seed)))
    volts = trace["volts"][-1]
    health = population_shares(trace["spikes"][-1], cfg.act_dim)
    return {"checkpoint": path, "step": int(ckpt["step"]), "surrogate": cfg.surrogate.value,
            "volt_std": float(volts.std()), "volt_abs_p95": float(volts.abs().quantile(0.95)),
            "in_window": float(((volts - cfg.threshold).abs() < cfg.surrogate_window).double().mean()),
            "constant_share": health.constant, "dead_actions": health.dead_actions,
            "hidden_volt_std": [float(v.std()) for v in trace["volts"][:-1]]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", nargs="+", help="actor checkpoints (latest.pt, best.pt) of spiking actors")
    p.add_argument("--steps", type=count(1), default=1000, help="environment steps of observations per checkpoint")
    p.add_argument("--seed", type=int, default=1, help="seed of the first reset")
    add_json_flag(p)
    args = p.parse_args(argv)
    rows = [output_voltages(c, args.steps, args.seed) for c in args.checkpoints]
    head = f"{'checkpoint':56} {'step':>7} {'surrogate':>12} {'V std':>6} {'|V| p95':>7} {'in window':>9} " \
           f"{'constant':>8} {'dead actions':>12}  hidden V std"
    lines = [head] + [f"{r['checkpoint'][-56:]:56} {r['step']:7d} {r['surrogate']:>12} {r['volt_std']:6.2f} "
                      f"{r['volt_abs_p95']:7.2f} {r['in_window']:9.3f} {r['constant_share']:8.2f} "
                      f"{r['dead_actions']:12d}  "
                      + "/".join(f"{v:.2f}" for v in r["hidden_volt_std"]) for r in rows]
    print_report("\n".join(lines), {"steps": args.steps, "seed": args.seed, "rows": rows}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
