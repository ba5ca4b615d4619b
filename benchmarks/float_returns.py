"""Closed-loop return of a float actor checkpoint (any preset, DAN included) over seeds 0..N-1.

    python benchmarks/float_returns.py CHECKPOINT [--episodes 10] [--max-steps 1000] [--coding CODING]

`--coding` runs the same weights behind another input coding: an actor trained with the Poisson
encoder (`--recipe popsan` on Hopper), which the integer export refuses, behind the deterministic one
it would be deployed with (the encoders share their receptive fields). A Poisson actor draws its input
spikes from torch's generator, seeded 0 here.

The same seeds and step cap as the fixed-point figures (benchmarks/fidelity.py, lisan-run --seed 0),
so a DAN actor, which has no netlist, sits in the same table as the spiking ones.
"""

from __future__ import annotations

import argparse
import sys

import torch
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.config import CODINGS
from lisan_deploy.rollout import episode_returns
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training.checkpoint import load_actor
from lisan_deploy.training.evaluate import torch_policy


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a lisan-deploy actor checkpoint")
    p.add_argument("--episodes", type=int, default=10, help="seeds 0..N-1")
    p.add_argument("--max-steps", type=int, default=1000, help="step cap per episode")
    p.add_argument("--coding", choices=CODINGS, default=None,
                   help="run the weights behind this input coding instead of the checkpoint's own")
    args = p.parse_args(argv)
    actor, meta = load_actor(args.checkpoint)
    if args.coding is not None and args.coding != actor.config.coding:
        swapped = build_actor(actor.config.replace(coding=args.coding))
        swapped.load_state_dict(actor.state_dict())
        actor = swapped
    torch.manual_seed(0)
    returns = episode_returns(torch_policy(actor.eval()), meta["env_id"], range(args.episodes), args.max_steps)
    from lisan_deploy.provenance import versions_line

    print(versions_line())
    print(f"{actor.config.preset} {meta['env_id']} ({args.checkpoint}, step {meta['step']}, coding "
          f"{actor.config.coding}): "
          f"float return {returns.mean():.1f} (std {returns.std(ddof=1) if len(returns) > 1 else 0.0:.1f}) over seeds "
          f"0..{args.episodes - 1}")
    print("per seed: " + " ".join(f"{r:.1f}" for r in returns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
