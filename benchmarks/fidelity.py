"""Fidelity of the fixed-point export to the float actor, at several weight widths.

    python benchmarks/fidelity.py --popsan ../shared/external/popsan-halfcheetah   # the authors' PopSAN actor
    python benchmarks/fidelity.py --checkpoint runs/lisan-hopper-s0/best.pt         # a lisan-deploy actor
    options: --bits 8 6 4 --episodes 10 --json out.json

For each width: spike agreement per layer (fraction of neuron-timesteps where the fixed-point spike
equals the float spike on the same observations, taken from one float-actor episode), action error,
and the closed-loop return of the engine against the float actor over seeded episodes 0..N-1.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def load_popsan(folder: Path):
    from training.popsan_import import actor_from_popsan

    state = torch.load(folder / "actor_state_dict.pt", map_location="cpu", weights_only=True)
    stats = json.loads((folder / "obs_normalization.json").read_text())
    return actor_from_popsan(state, np.float32(stats["mean"]), np.float32(stats["var"])), "HalfCheetah-v5"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a lisan-deploy actor checkpoint")
    src.add_argument("--popsan", help="a folder with PopSAN's actor_state_dict.pt and obs_normalization.json")
    p.add_argument("--bits", type=int, nargs="+", default=[8, 6, 4], help="weight widths to measure")
    p.add_argument("--episodes", type=int, default=10, help="closed-loop episodes (seeds 0..N-1)")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = p.parse_args()
    torch.set_num_threads(1)

    from exporters.fidelity import open_loop_fidelity
    from lisan_deploy.rollout import episode_returns, rollout_observations
    from exporters.float_spec import spec_from_actor
    from exporters.netlist_export import build_netlist
    from runtime.engine import Engine
    from training.checkpoint import load_actor
    from training.evaluate import torch_policy

    if args.popsan:
        actor, env_id = load_popsan(Path(args.popsan))
        name = "PopSAN HalfCheetah (authors' actor)"
    else:
        actor, ckpt = load_actor(args.checkpoint)
        env_id, name = ckpt["env_id"], f"{actor.config.preset} {ckpt['env_id']} ({args.checkpoint})"
    seeds = list(range(args.episodes))
    obs = rollout_observations(torch_policy(actor), env_id, 1, 1000, 1000)
    float_returns = episode_returns(torch_policy(actor), env_id, seeds)
    result = {"actor": name, "env_id": env_id, "seeds": seeds, "float_returns": float_returns.tolist(),
              "float_return_mean": float(float_returns.mean()), "bits": {}}
    print(f"{name}: float return {float_returns.mean():.1f} over seeds 0..{args.episodes - 1}", flush=True)
    print(f"{'bits':>4} {'return':>9} {'ratio':>7}  spike agreement per layer          action err mean/max")
    for bits in args.bits:
        engine = Engine(build_netlist(spec_from_actor(actor), bits, {"preset": actor.config.preset, "env_id": env_id}))
        f = open_loop_fidelity(actor, engine, obs)
        returns = episode_returns(engine.act, env_id, seeds)
        ratio = returns.mean() / float_returns.mean()
        result["bits"][bits] = dict(f, returns=returns.tolist(), return_mean=float(returns.mean()), ratio=float(ratio))
        agree = " / ".join(f"{100 * r['agreement']:.2f}" for r in f["layers"])
        print(f"{bits:>4} {returns.mean():>9.1f} {100 * ratio:>6.1f}%  {agree:<34} "
              f"{f['action_error_mean']:.4f} / {f['action_error_max']:.4f}", flush=True)
    if args.json:
        from lisan_deploy.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
