"""How sensitive a float actor's spikes are to weight perturbations smaller than 8-bit rounding.

    python benchmarks/sensitivity.py --checkpoint runs/lisan-hopper-s0/best.pt
    python benchmarks/sensitivity.py --popsan ../shared/external/popsan-halfcheetah

Adds Gaussian noise of std `rel` x (each weight matrix's max |w|) to every spiking layer's weights of
the float actor and reports the spike agreement of the perturbed float actor with the original, on
observations of the original's own rollouts. 8-bit rounding with a per-neuron max scale is uniform
noise of std 0.5/127/sqrt(3) = 0.23 % of a row's max: spike agreement of a quantized actor cannot be
expected above what the float actor keeps under noise of that size.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import torch


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a lisan-deploy actor checkpoint")
    src.add_argument("--popsan", help="a folder with PopSAN's actor_state_dict.pt and obs_normalization.json")
    p.add_argument("--rel", type=float, nargs="+", default=[1e-3, 2.3e-3], help="noise std relative to max |w|")
    p.add_argument("--episodes", type=int, default=2, help="episodes of observations")
    p.add_argument("--returns", type=int, default=0,
                   help="also the closed-loop return of the perturbed float actor over seeds 0..N-1, against the "
                        "unperturbed one (how much of a return difference perturbations alone explain)")
    args = p.parse_args()
    torch.set_num_threads(1)
    sys.path.insert(0, str(Path(__file__).parent))
    from fidelity import load_popsan

    from lisan_deploy.rollout import rollout_observations
    from lisan_deploy.training.checkpoint import load_actor
    from lisan_deploy.training.evaluate import torch_policy

    if args.popsan:
        actor, env_id = load_popsan(Path(args.popsan))
    else:
        actor, ckpt = load_actor(args.checkpoint)
        env_id = ckpt["env_id"]
    obs = torch.as_tensor(rollout_observations(torch_policy(actor), env_id, args.episodes, 1000, 1000))
    with torch.no_grad():
        ref = actor.trace(obs)
        from lisan_deploy.provenance import versions_line

        print(versions_line())
        print(f"{'noise std / max|w|':>20}  spike agreement per layer with the unperturbed float actor")
        for rel in args.rel:
            noisy = copy.deepcopy(actor)
            g = torch.Generator().manual_seed(0)
            for name, w in noisy.named_parameters():
                if name.startswith("layers.") and name.endswith("weight"):
                    w.add_(torch.randn(w.shape, generator=g) * w.abs().max() * rel)
            tr = noisy.trace(obs)
            agree = " / ".join(f"{100 * float((a == b).float().mean()):.2f}"
                               for a, b in zip(ref["spikes"], tr["spikes"]))
            print(f"{rel:>20.4f}  {agree}")
            if args.returns:
                from lisan_deploy.rollout import episode_returns

                seeds = range(args.returns)
                base = episode_returns(torch_policy(actor), env_id, seeds).mean()
                moved = episode_returns(torch_policy(noisy), env_id, seeds).mean()
                print(f"{'':>20}  return over seeds 0..{args.returns - 1}: {moved:.1f} perturbed vs {base:.1f} "
                      f"({100 * moved / base:.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
