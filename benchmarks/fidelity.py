"""Fidelity of fixed-point actors to their float actor, as statistics over many seeded episodes.

    python benchmarks/fidelity.py --checkpoint examples/hopper-lisan/actor.pt --bits 8 4 \\
        --fine-tuned runs/hopper-int8/best.pt runs/hopper-int4/best.pt          # post-training and fine-tuned
    python benchmarks/fidelity.py --popsan ../shared/external/popsan-halfcheetah --bits 8 6 4
    python benchmarks/fidelity.py --checkpoint runs/lisan-xylo-hopper-s0/best.pt --bits --xylo \
        --fine-tuned runs/lisan-xylo-hopper-int8/best.pt --backend xylosim        # on SynSense's simulator
    options: --episodes 100 --first-seed 0 (seeds 0..99) --json out.json --workers 2

Rows: the float actor; its post-training export at each --bits (the exporter's choice of everything);
each --fine-tuned checkpoint (a fixed-point checkpoint of lisan-train --fixed-point, run as the netlist
that lisan-export writes of it). For each: the mean closed-loop return over the same seeded episodes
with its 95 % bootstrap interval, the ratio to the float actor's with its interval (paired by seed),
catastrophic episodes (return below half the float actor's median) on each side, and open-loop spike
agreement per layer with the float actor on the observations of one float-actor episode. `--xylo` adds
the post-training xylo-v2 mapping at 8 bits (lisan-export --target xylo; each block's agreement
aligned by its delay); `--backend xylosim` runs every xylo-v2 row's episodes with xylosim computing each
spike (bit for bit the numpy engine's, tests/test_xylo.py), the rest on the numpy engine.

With --json, every episode's return is appended to JSON.episodes.jsonl as it ends (benchmarks/
episode_log.py): a run that is killed part-way and started again with the same command runs only the
episodes that log lacks. A progress bar per row goes to stderr; --workers N runs N episodes at a time
in forked processes (an episode's return depends on its seed only).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing


def load_popsan(folder: Path):
    from lisan_deploy.training.popsan_import import actor_from_popsan

    state = torch.load(folder / "actor_state_dict.pt", map_location="cpu", weights_only=True)
    stats = json.loads((folder / "obs_normalization.json").read_text())
    return actor_from_popsan(state, np.float32(stats["mean"]), np.float32(stats["var"])), "HalfCheetah-v5"


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="the float actor: a lisan-deploy actor checkpoint")
    src.add_argument("--popsan",
                     help="the float actor: a folder with PopSAN's actor_state_dict.pt and obs_normalization.json")
    p.add_argument("--bits", type=int, nargs="*", default=[8, 6, 4], help="post-training export widths to measure")
    p.add_argument("--fine-tuned", nargs="*", default=[], help="fixed-point checkpoints fine-tuned from this actor")
    p.add_argument("--episodes", type=int, default=100, help="closed-loop episodes (seeds S..S+N-1)")
    p.add_argument("--first-seed", type=int, default=0, help="S, the first episode's seed")
    p.add_argument("--max-steps", type=int, default=1000, help="step cap per episode")
    p.add_argument("--xylo", action="store_true", help="also the post-training xylo-v2 mapping at 8 bits")
    p.add_argument("--backend", choices=["numpy", "xylosim"], default="numpy",
                   help="what runs the episodes of xylo-v2 rows (lisan-int32 rows: the numpy engine)")
    p.add_argument("--workers", type=int, default=1,
                   help="processes that run episodes side by side (the returns do not depend on it)")
    p.add_argument("--json", default=None,
                   help="also write the figures to this JSON file; every episode's return is kept in "
                        "JSON.episodes.jsonl as it ends, and the same command started again runs only the "
                        "episodes missing there")
    return p.parse_args(argv)


def load_float_actor(args):
    """(actor, env_id, name) of --checkpoint or --popsan."""
    from lisan_deploy.training.checkpoint import checkpoint_fixed_point, load_actor

    if args.popsan:
        actor, env_id = load_popsan(Path(args.popsan))
        return actor, env_id, "PopSAN HalfCheetah (authors' actor)"
    actor, ckpt = load_actor(args.checkpoint)
    if checkpoint_fixed_point(ckpt, args.checkpoint) is not None:
        raise SystemExit(f"{args.checkpoint} is a fixed-point checkpoint: give its float source as --checkpoint")
    return actor, ckpt["env_id"], f"{actor.config.preset} {ckpt['env_id']} ({args.checkpoint})"


def integer_rows(args, actor, env_id) -> list:
    """(label, engine factory) of every integer actor measured, in order."""
    from lisan_deploy.netlist import build_netlist, build_xylo_netlist
    from lisan_deploy.runtime.engine import Engine
    from lisan_deploy.training.actor_spec import spec_from_actor
    from lisan_deploy.training.checkpoint import checkpoint_fixed_point, load_actor
    from lisan_deploy.training.finetune import integer_engine

    provenance = {"preset": actor.config.preset, "env_id": env_id}
    rows = [(f"post-training {bits} bit", lambda bits=bits: Engine(build_netlist(
        spec_from_actor(actor), bits, provenance))) for bits in args.bits]
    if args.xylo:
        rows.append(("post-training xylo-v2 8 bit",
                     lambda: Engine(build_xylo_netlist(spec_from_actor(actor), 8, provenance))))
    for path in args.fine_tuned:
        tuned, tck = load_actor(path)
        fp = checkpoint_fixed_point(tck, path)
        if fp is None:
            raise SystemExit(f"{path} is not a fixed-point checkpoint (lisan-train --fixed-point writes them)")
        rows.append((f"fine-tuned {fp.bits} bit ({Path(path).parent.name}, step {tck['step']})",
                     lambda tuned=tuned, fp=fp: integer_engine(tuned, fp, env_id)))
    return rows


def episode_log(args):
    """The log of every episode's return beside --json (None without it), tied to these inputs."""
    from episode_log import EpisodeLog
    from lisan_deploy.provenance import file_sha256

    if not args.json:
        return None
    inputs = [args.checkpoint] if args.checkpoint else [str(Path(args.popsan) / "actor_state_dict.pt")]
    header = {"benchmark": "fidelity", "args": {k: v for k, v in sorted(vars(args).items())
                                                if k not in ("json", "workers")},
              "sha256": {p: file_sha256(p) for p in inputs + list(args.fine_tuned)}}
    return EpisodeLog(f"{args.json}.episodes.jsonl", header)


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    from episode_log import logged_returns
    from lisan_deploy.exporters.fidelity import open_loop_fidelity
    from lisan_deploy.exporters.xylo import xylo_fidelity
    from lisan_deploy.provenance import environment_versions, versions_line
    from lisan_deploy.rollout import rollout_observations
    from lisan_deploy.runtime.backends import make_backend
    from lisan_deploy.stats import compare_returns
    from lisan_deploy.training.evaluate import torch_policy

    actor, env_id, name = load_float_actor(args)
    log = episode_log(args)
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    obs = rollout_observations(torch_policy(actor), env_id, 1, 1000, 1000)
    float_returns = logged_returns(log, "float", torch_policy(actor), env_id, seeds, args.max_steps, args.workers)
    extra = ("xylosim",) if args.backend == "xylosim" else ()
    result = {"actor": name, "env_id": env_id, "seeds": [seeds[0], seeds[-1]], "versions": environment_versions(extra),
              "float_returns": float_returns.tolist(), "float_return_mean": float(float_returns.mean()), "rows": []}
    print(versions_line(extra))
    print(f"{name}: float return {float_returns.mean():.1f} over seeds {seeds[0]}..{seeds[-1]}", flush=True)
    print(f"{'integer actor':<44} {'return [95% CI]':>24} {'of float [95% CI]':>24} {'catastrophes':>13}  "
          "spike agreement per layer   action err", flush=True)
    for label, make in integer_rows(args, actor, env_id):
        engine = make()
        f = (xylo_fidelity if engine.netlist.is_xylo else open_loop_fidelity)(actor, engine, obs)
        runner = engine
        if engine.netlist.is_xylo and args.backend == "xylosim":
            runner = make_backend("xylosim", engine.netlist, "", "")
            label += " (xylosim)"
        returns = logged_returns(log, label, lambda o, runner=runner: runner.run(o[None]).action[0], env_id, seeds,
                                 args.max_steps, args.workers)
        s = compare_returns(returns, float_returns)
        result["rows"].append(dict(f, label=label, returns=returns.tolist(), statistics=s))
        print_row(label, s, f)
    lo, hi = compare_returns(float_returns, float_returns)["reference_ci"]
    print(f"float return {float_returns.mean():.1f} [{lo:.0f}, {hi:.0f}]; catastrophic: return below "
          f"{0.5 * np.median(float_returns):.1f} (half the float median)")
    if args.json:
        from lisan_deploy.atomic import write_text_atomic

        write_text_atomic(args.json, json.dumps(result, indent=2))
    return 0


def print_row(label: str, s: dict, f: dict) -> None:
    agree = " / ".join(f"{100 * r['agreement']:.2f}" for r in f["layers"])
    ret = f"{s['deployed_mean']:.1f} [{s['deployed_ci'][0]:.0f}, {s['deployed_ci'][1]:.0f}]"
    ratio = f"{100 * s['ratio']:.2f}% [{100 * s['ratio_ci'][0]:.1f}, {100 * s['ratio_ci'][1]:.1f}]"
    cat = f"{s['deployed_catastrophes']} vs {s['reference_catastrophes']}"
    print(f"{label:<44} {ret:>24} {ratio:>24} {cat:>13}  {agree:<27} {f['action_error_mean']:.4f}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
