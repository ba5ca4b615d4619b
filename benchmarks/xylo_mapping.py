"""What the Xylo mapping keeps of a float actor, by neuron model and spikes per step (docs/xylo.md).

    python benchmarks/xylo_mapping.py [--seeds 0-4] [--steps 500] [--json [PATH]]

For each combination of the float actor's neuron model (paper, xylo) and its hidden neurons' spikes per
step (1, or bursts of up to 31 as Xylo's), the lisan-xylo preset on Hopper-v5 at its initialisation
(no training: what the mapping changes, not what a trained actor happens to do), one actor per seed, its
observation statistics and the test observations from `--steps` steps of uniformly random actions
(env seed = actor seed). `lisan-export --target xylo`'s mapping at 8 bits, and on those observations:
each block's spikes per neuron and step in float and on the chip (the numpy engine's xylo-v2 profile,
equal to xylosim's: tests/test_xylo.py), the share of (step, neuron) cells where both fire or both stay
silent (`xylo_fidelity`), and the action error. Means over seeds.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.cli import parse_seeds  # noqa: E402
from lisan_deploy.config import preset_config  # noqa: E402
from lisan_deploy.envs import make_env  # noqa: E402

MODELS, BURSTS = ("paper", "xylo"), (1, 31)


def random_observations(seed: int, steps: int) -> np.ndarray:
    env = make_env("Hopper-v5")
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    for _ in range(steps):
        out.append(obs)
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return np.asarray(out, np.float32)


def measure(model: str, bursts: int, seed: int, obs: np.ndarray) -> dict:
    import torch

    from lisan_deploy.exporters import spec_from_actor
    from lisan_deploy.exporters.xylo import xylo_fidelity
    from lisan_deploy.netlist import build_xylo_netlist
    from lisan_deploy.runtime.engine import Engine
    from lisan_deploy.training.actor import build_actor

    torch.manual_seed(seed)
    actor = build_actor(preset_config("lisan-xylo", obs_dim=11, act_dim=3, neuron_model=model,
                                      hidden_max_spikes=bursts))
    actor.obs_norm.update(obs)
    actor.eval()
    netlist = build_xylo_netlist(spec_from_actor(actor), 8, {"preset": "lisan-xylo", "env_id": "Hopper-v5"})
    return xylo_fidelity(actor, Engine(netlist), obs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=parse_seeds, default=parse_seeds("0-4"), help="actor seeds (default 0-4)")
    p.add_argument("--steps", type=int, default=500, help="random-action steps of observations per seed")
    p.add_argument("--json", nargs="?", const="-", help="also write the rows as JSON (to PATH, or stdout)")
    args = p.parse_args(argv)
    rows = []
    for model, bursts in itertools.product(MODELS, BURSTS):
        runs = [measure(model, bursts, s, random_observations(s, args.steps)) for s in args.seeds]
        layers = [r["layer"] for r in runs[0]["layers"]]
        row = {"neuron_model": model, "hidden_max_spikes": bursts, "seeds": len(runs),
               "action_error_mean": float(np.mean([r["action_error_mean"] for r in runs]))}
        for k, name in enumerate(layers):
            for key in ("rate_float", "rate_int", "agreement"):
                row[f"{name}_{key}"] = float(np.mean([r["layers"][k][key] for r in runs]))
        rows.append(row)
    print(f"lisan-xylo at initialisation, Hopper-v5, {len(args.seeds)} seeds x {args.steps} random-action observations")
    print(f"{'neuron':<7}{'spikes':>7}  {'rate float / chip (hidden1, hidden2, output)':<50}{'agreement %':<22}"
          f"{'action err':>10}")
    blocks = ("hidden1", "hidden2", "output")
    for r in rows:
        rates = ", ".join(f"{r[f'{b}_rate_float']:.2f}/{r[f'{b}_rate_int']:.2f}" for b in blocks)
        agree = ", ".join(f"{100 * r[f'{b}_agreement']:.1f}" for b in blocks)
        print(f"{r['neuron_model']:<7}{r['hidden_max_spikes']:>7}  {rates:<50}{agree:<22}"
              f"{r['action_error_mean']:>10.4f}")
    if args.json:
        import json

        text = json.dumps(rows, indent=1)
        print(text) if args.json == "-" else Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
