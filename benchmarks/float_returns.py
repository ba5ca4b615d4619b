"""Closed-loop return of a float actor checkpoint (any preset, DAN included) over seeds 0..N-1.

    python benchmarks/float_returns.py CHECKPOINT [--episodes 10] [--max-steps 1000]

The same seeds and step cap as the fixed-point figures (benchmarks/fidelity.py, lisan-run --seed 0),
so a DAN actor, which has no netlist, sits in the same table as the spiking ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.rollout import episode_returns  # noqa: E402
from lisan_deploy.training.checkpoint import load_actor  # noqa: E402
from lisan_deploy.training.evaluate import torch_policy  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("checkpoint", help="a lisan-deploy actor checkpoint")
    p.add_argument("--episodes", type=int, default=10, help="seeds 0..N-1")
    p.add_argument("--max-steps", type=int, default=1000, help="step cap per episode")
    args = p.parse_args(argv)
    actor, meta = load_actor(args.checkpoint)
    returns = episode_returns(torch_policy(actor.eval()), meta["env_id"], range(args.episodes), args.max_steps)
    from lisan_deploy.provenance import versions_line

    print(versions_line())
    print(f"{actor.config.preset} {meta['env_id']} ({args.checkpoint}, step {meta['step']}): "
          f"float return {returns.mean():.1f} over seeds 0..{args.episodes - 1}")
    print("per seed: " + " ".join(f"{r:.1f}" for r in returns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
