"""`lisan-run`: drive a Gymnasium task with a fixed-point netlist (numpy engine or integer ONNX), log to MCAP."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from lisan_deploy.cli import count, run_main, seed
from lisan_deploy.energy import ENERGY_MODELS
from lisan_deploy.errors import LisanError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="lisan-run",
        description="Run a lisan-netlist in closed loop on a Gymnasium MuJoCo task with the pure-numpy integer "
                    "engine (or its integer ONNX model) and log every step, spike raster and episode to MCAP.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("netlist", help="netlist JSON written by lisan-export --int8")
    p.add_argument("--env", default=None, help="environment (short name or Gymnasium id); default: the netlist's")
    p.add_argument("--episodes", type=count(1), default=1, help="number of episodes")
    p.add_argument("--seed", type=seed, default=0, help="seed of the first episode (then seed+1, ...)")
    p.add_argument("--max-steps", type=count(1), default=1000, help="step cap per episode")
    p.add_argument("--backend", choices=["numpy", "onnx"], default="numpy",
                   help="numpy: runtime engine; onnx: the integer ONNX model through onnxruntime")
    p.add_argument("--onnx", default=None, help="integer ONNX model for --backend onnx (default: beside the netlist)")
    p.add_argument("--log", default=None, help="MCAP log path (default: <out-dir>/run-s<seed>-<backend>.mcap)")
    p.add_argument("--out-dir", default=None, help="output folder for the default log (default: runs/<netlist stem>)")
    p.add_argument("--no-log", action="store_true", help="do not write an MCAP log")
    p.add_argument("--force", action="store_true", help="overwrite an existing log (never done without it)")
    p.add_argument("--energy-model", default="horowitz45-int", help=f"energy model: {', '.join(ENERGY_MODELS)} or a JSON file")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def check_netlist_path(path: Path) -> None:
    """One-line errors that say what was given instead of a netlist (a folder, an ONNX model, a binary)."""
    if path.is_dir():
        raise LisanError(f"{path} is a folder: give the netlist file written by lisan-export --int8 "
                         "(<name>.int8.netlist.json)")
    if not path.is_file():
        return  # read_netlist: "netlist not found"
    with open(path, "rb") as f:
        head = f.read(4096)
    try:
        head.decode("utf-8")
        text = True
    except UnicodeDecodeError as exc:
        text = exc.start >= len(head) - 3  # a character cut at the end of the sample is still text
    if path.suffix.lower() == ".onnx" or not text:
        what = "an ONNX model" if path.suffix.lower() == ".onnx" else "a binary file"
        raise LisanError(f"{path} is {what}, not a netlist: give the netlist, and for the integer ONNX model "
                         f"--backend onnx [--onnx {path}]")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import numpy as np
    from tqdm import tqdm

    from lisan_deploy import __version__
    from lisan_deploy.atomic import refuse_existing
    from lisan_deploy.envs import make_env, resolve_env_id
    from lisan_deploy.netlist import read_netlist

    from .backends import make_backend
    from .closed_loop import RunInterrupted, run_episodes
    from .energy_cli import load_model
    from .mcap_log import RunLogger

    path = Path(args.netlist)
    check_netlist_path(path)
    log_path = None
    if not args.no_log:
        out_dir = Path(args.out_dir) if args.out_dir else Path("runs") / path.name.replace(".netlist.json", "")
        log_path = Path(args.log) if args.log else out_dir / f"run-s{args.seed}-{args.backend}.mcap"
        if not args.force:  # before the work; RunLogger's exclusive creation is what guarantees it
            refuse_existing(log_path)
    netlist, chash, raw = read_netlist(path)  # one read: the log attaches these very bytes
    env_id = resolve_env_id(args.env or netlist.provenance["env_id"])
    env = make_env(env_id)
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    if (obs_dim, act_dim) != (netlist.obs_dim, netlist.act_dim):
        raise LisanError(f"{path.name} maps {netlist.obs_dim} observations to {netlist.act_dim} actions, but {env_id} "
                         f"has {obs_dim} and {act_dim}")
    backend = make_backend(args.backend, netlist, chash, path, args.onnx)
    model = load_model(args.energy_model)
    seeds = list(range(args.seed, args.seed + args.episodes))

    logger = None
    if log_path is not None:
        meta = {"netlist_content_hash": chash, "env_id": env_id, "seed": args.seed, "episodes": args.episodes,
                "max_steps": args.max_steps, "backend": args.backend, "toolkit_version": __version__,
                "energy_model": model["name"], "netlist_file": path.name}
        logger = RunLogger(log_path, raw, meta, overwrite=args.force)
    bar = tqdm(total=args.episodes * args.max_steps, disable=args.quiet or args.json, unit="step",
               desc=f"{env_id} {args.backend}", mininterval=0.5)
    # Ctrl-C sets a flag that the loop reads between steps, so it never lands inside a log write.
    import signal

    interrupted = []
    stopped = None  # RunInterrupted: Ctrl-C between two steps
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True))
    try:
        summaries = run_episodes(backend, env, seeds, args.max_steps, model, logger, bar.update,
                                 stop_requested=lambda: bool(interrupted))
    except RunInterrupted as exc:
        stopped, summaries = exc, exc.summaries
        if logger is not None:  # recorded in the log itself: its lisan-run metadata names the episodes asked for
            logger.add_metadata("interrupted", {"finished_episodes": str(len(summaries)),
                                                "requested_episodes": str(args.episodes),
                                                "cut_episode": str(exc.episode), "cut_at_step": str(exc.step)})
    finally:
        signal.signal(signal.SIGINT, previous)
        bar.close()
        if logger is not None:
            logger.close()  # Ctrl-C included: the file is finished and readable
    env.close()
    report = {"netlist": str(path), "netlist_content_hash": chash, "env_id": env_id, "backend": args.backend,
              "energy_model": model["name"], "log": str(log_path) if log_path else None,
              "episodes": [s.to_dict() for s in summaries],
              "mean_return": float(np.mean([s.ret for s in summaries])) if summaries else None,
              "interrupted": stopped is not None}
    code = 130 if stopped is not None else 0  # the shell's code for SIGINT, as before
    if stopped is not None:
        print(f"lisan-run: interrupted after {len(summaries)} of {args.episodes} episode(s) (episode "
              f"{stopped.episode} cut at step {stopped.step}, not counted)"
              + (f"; the log is complete: {log_path}" if log_path else ""), file=sys.stderr)
    if args.json:
        print(json.dumps(report, indent=2))
        return code
    print(f"{'episode':>7} {'seed':>5} {'return':>10} {'length':>7} {'spikes/action':>14} {'SynOps/action':>14} "
          f"{'energy/episode':>15}")
    for s in summaries:
        print(f"{s.episode:>7} {s.seed:>5} {s.ret:>10.1f} {s.length:>7} {s.spikes_per_action:>14.1f} "
              f"{s.synops_per_action:>14.0f} {s.energy_nj / 1000:>12.3f} uJ")
    if summaries:
        print(f"mean return {report['mean_return']:.1f} over {len(summaries)} episode(s) [{model['name']}]"
              + (f" (interrupted: {len(summaries)} of {args.episodes})" if stopped is not None else ""))
    else:
        print("no episode finished")
    if log_path:
        print(f"log: {log_path}")
    return code


def entry() -> int:
    return run_main("lisan-run", main)


if __name__ == "__main__":
    sys.exit(entry())
