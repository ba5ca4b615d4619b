"""`lisan-run`: drive a Gymnasium task with a fixed-point netlist (numpy engine, integer ONNX or generated C), log to MCAP."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from . import HelpFormatter, OneLineErrorParser, add_version, count, examples, run_main, seed
from lisan_deploy.energy import ENERGY_MODELS
from lisan_deploy.errors import LisanError

from lisan_deploy.runtime.backends import BACKENDS


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(
        prog="lisan-run",
        description="Run a lisan-netlist in closed loop on a Gymnasium MuJoCo task with the pure-numpy integer "
                    "engine (or its integer ONNX model) and log every step, spike raster and episode to MCAP.",
        epilog=examples(
            "lisan-run model.int8.netlist.json --env hopper --episodes 10 --seed 0   # numpy engine, MCAP log",
            "lisan-run model.int8.netlist.json --backend onnx --log run.mcap --force  # the integer ONNX model"),
        formatter_class=HelpFormatter)
    add_version(p)
    p.add_argument("netlist", help="netlist JSON written by lisan-export --int8")
    p.add_argument("--env", default=None, help="environment (short name or Gymnasium id); default: the netlist's")
    p.add_argument("--any-env-version", action="store_true",
                   help="allow another version of the netlist's environment (--env Hopper-v4 for a Hopper-v5 netlist)")
    p.add_argument("--episodes", type=count(1), default=1, help="number of episodes")
    p.add_argument("--seed", type=seed, default=0, help="seed of the first episode (then seed+1, ...)")
    p.add_argument("--max-steps", type=count(1), default=None,
                   help="step cap per episode (default: the environment's own limit, Hopper-v5's 1000, or 1000 where "
                        "it has none; a value above that limit is capped at it, with a note)")
    p.add_argument("--backend", choices=list(BACKENDS), default="numpy",
                   help="numpy: runtime engine; onnx: the integer ONNX model through onnxruntime; c: C99 generated "
                        "from the netlist, compiled by $CC (refused if it names no compiler) or else cc, gcc or clang, "
                        "cached by content hash (a cached build for this CPU runs where no compiler is installed), "
                        "run by ctypes")
    p.add_argument("--onnx", default=None, help="integer ONNX model for --backend onnx (default: beside the netlist)")
    p.add_argument("--log", default=None, help="MCAP log path (default: <out-dir>/run-s<seed>-<backend>.mcap)")
    p.add_argument("--out-dir", default=None,
                   help="output folder for the default log (default: a folder beside the netlist, named after it: "
                        "runs/A/best.int8.netlist.json logs to runs/A/best.int8/)")
    p.add_argument("--no-log", action="store_true", help="do not write an MCAP log")
    p.add_argument("--force", action="store_true", help="overwrite an existing log (never done without it)")
    p.add_argument("--energy-model", "--model", dest="energy_model", default="horowitz45-int",
                   help=f"energy model: {', '.join(ENERGY_MODELS)} or a JSON file (alias: --model)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table: only the log's path, warnings and errors (as --quiet in every "
                        "lisan command)")
    return p


def check_netlist_path(path: Path) -> None:
    """One-line errors that say what was given instead of a netlist (a folder, an ONNX model, a binary)."""
    if path.is_dir():
        raise LisanError(f"{path} is a folder: give the netlist file written by lisan-export --int8 "
                         "(<name>.int8.netlist.json)")
    if not path.is_file():
        return  # read_netlist: "netlist not found"
    from lisan_deploy.filekind import file_kind, read_head
    from lisan_deploy.netlist import not_a_netlist

    head = read_head(path)
    if file_kind(path, head) == "onnx":
        raise LisanError(f"{path} is an ONNX model, not a netlist: give the netlist, and for the integer ONNX model "
                         f"--backend onnx [--onnx {path}]")
    problem = not_a_netlist(path, head)
    if problem:
        raise LisanError(problem)


def default_log_dir(netlist: Path) -> Path:
    """The folder of the default log: beside the netlist, named after it (runs/A/best.int8.netlist.json ->
    runs/A/best.int8/), so that two netlists of one name in different folders never share a default log."""
    name = netlist.name
    base = name.removesuffix(".netlist.json") if name.endswith(".netlist.json") else Path(name).stem
    if not base or base == name:  # no suffix to drop: the folder cannot take the file's own name
        base = f"{name}.logs"
    return netlist.parent / base


def check_env_version(env_id: str, netlist_env: str, name: str) -> None:
    """Another version of the netlist's environment (Hopper-v4 for a Hopper-v5 netlist: other dynamics,
    other rewards) is refused unless --any-env-version; another environment entirely is the user's call
    (the shapes are checked against it)."""
    from gymnasium.envs.registration import parse_env_id

    try:
        ns, base, version = parse_env_id(env_id)
        nns, nbase, nversion = parse_env_id(netlist_env)
    except Exception:  # an id gymnasium cannot parse: nothing to compare
        return
    if (ns, base) == (nns, nbase) and version != nversion:
        raise LisanError(f"{name} was made for {netlist_env}, not {env_id} (another version of the environment): "
                         f"give --any-env-version to run it anyway")


def env_limit(env) -> int | None:
    """The environment's own episode limit (its TimeLimit, e.g. 1000 steps for Hopper-v5), if it has one."""
    spec = getattr(env, "spec", None)
    limit = getattr(spec, "max_episode_steps", None) if spec is not None else None
    return int(limit) if limit else None


DEFAULT_MAX_STEPS = 1000  # the step cap where neither --max-steps nor the environment gives one


def capped_max_steps(env, env_id: str, max_steps: int | None) -> int:
    """`--max-steps`, capped at the environment's own limit, saying so in one stderr line when it is; not
    given (None), the environment's limit, or DEFAULT_MAX_STEPS where it has none."""
    limit = env_limit(env)
    if max_steps is None:
        return limit if limit is not None else DEFAULT_MAX_STEPS
    if limit is not None and max_steps > limit:
        print(f"lisan-run: note: --max-steps {max_steps} is above {env_id}'s own limit of {limit} steps per episode: "
              f"episodes end at {limit}", file=sys.stderr)
        return limit
    return max_steps


class Progress:
    """The progress bar over episodes (a bar over steps would sit still through a long episode and leap at
    each short one's end), with the current episode's step beside it, redrawn at most twice a second."""

    REDRAW_S = 0.5

    def __init__(self, tqdm, episodes: int, disable: bool, desc: str):
        import time

        self.clock = time.monotonic
        self.bar = tqdm(total=episodes, unit="episode", desc=desc, disable=disable, mininterval=self.REDRAW_S)
        self.disabled = disable
        self.steps = 0
        self.drawn = self.clock()

    def step(self, n: int = 1) -> None:
        self.steps += n
        if not self.disabled and self.steps % 20 == 0 and self.clock() - self.drawn >= self.REDRAW_S:
            self.drawn = self.clock()
            self.bar.set_postfix_str(f"episode step {self.steps}")  # redraws the bar

    def episode(self, steps: int) -> None:
        self.steps = 0
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import numpy as np
    from tqdm import tqdm

    from lisan_deploy import __version__
    from lisan_deploy.atomic import refuse_existing
    from lisan_deploy.envs import make_env, resolve_env_id
    from lisan_deploy.netlist import read_netlist

    from lisan_deploy.runtime.backends import make_backend
    from lisan_deploy.runtime.closed_loop import RunInterrupted, run_episodes
    from lisan_deploy.energy import load_energy_model
    from lisan_deploy.runtime.mcap_log import RunLogger

    path = Path(args.netlist)
    check_netlist_path(path)
    log_path = None
    if not args.no_log:
        out_dir = Path(args.out_dir) if args.out_dir else default_log_dir(path)
        log_path = Path(args.log) if args.log else out_dir / f"run-s{args.seed}-{args.backend}.mcap"
        if not args.force:  # before the work; RunLogger's exclusive creation is what guarantees it
            refuse_existing(log_path)
    netlist, chash, raw = read_netlist(path)  # one read: the log attaches these very bytes
    env_id = resolve_env_id(args.env or netlist.provenance["env_id"])
    if not args.any_env_version:
        check_env_version(env_id, netlist.provenance["env_id"], path.name)
    env = make_env(env_id)
    obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    if (obs_dim, act_dim) != (netlist.obs_dim, netlist.act_dim):
        raise LisanError(f"{path.name} maps {netlist.obs_dim} observations to {netlist.act_dim} actions, but {env_id} "
                         f"has {obs_dim} and {act_dim}")
    max_steps = capped_max_steps(env, env_id, args.max_steps)
    backend = make_backend(args.backend, netlist, chash, path, args.onnx)
    model = load_energy_model(args.energy_model)
    seeds = list(range(args.seed, args.seed + args.episodes))

    logger = None
    if log_path is not None:
        meta = {"netlist_content_hash": chash, "env_id": env_id, "seed": args.seed, "episodes": args.episodes,
                "max_steps": max_steps, "backend": args.backend, "toolkit_version": __version__,
                "energy_model": model["name"], "netlist_file": path.name}
        logger = RunLogger(log_path, raw, meta, overwrite=args.force)
    progress = Progress(tqdm, args.episodes, disable=args.quiet or args.json, desc=f"{env_id} {args.backend}")
    # Ctrl-C sets a flag that the loop reads between steps, so it never lands inside a log write.
    import signal

    interrupted = []
    stopped = None  # RunInterrupted: Ctrl-C between two steps
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(True))
    try:
        summaries = run_episodes(backend, env, seeds, max_steps, model, logger, progress.step,
                                 stop_requested=lambda: bool(interrupted), episode_done=progress.episode)
    except RunInterrupted as exc:
        stopped, summaries = exc, exc.summaries
        if logger is not None:  # recorded in the log itself: its lisan-run metadata names the episodes asked for
            logger.add_metadata("interrupted", {"finished_episodes": str(len(summaries)),
                                                "requested_episodes": str(args.episodes),
                                                "cut_episode": str(exc.episode), "cut_at_step": str(exc.step)})
    finally:
        signal.signal(signal.SIGINT, previous)
        progress.close()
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
    if not args.quiet:
        print_table(report, summaries, model, stopped, args.episodes)
    if log_path:
        print(f"log: {log_path}")
    return code


def print_table(report: dict, summaries, model: dict, stopped, requested: int) -> None:
    print(f"{'episode':>7} {'seed':>5} {'return':>10} {'length':>7} {'spikes/action':>14} {'SynOps/action':>14} "
          f"{'energy/episode':>15}")
    for s in summaries:
        print(f"{s.episode:>7} {s.seed:>5} {s.ret:>10.1f} {s.length:>7} {s.spikes_per_action:>14.1f} "
              f"{s.synops_per_action:>14.0f} {s.energy_nj / 1000:>12.3f} uJ")
    if summaries:
        print(f"mean return {report['mean_return']:.1f} over {len(summaries)} episode(s) [{model['name']}]"
              + (f" (interrupted: {len(summaries)} of {requested})" if stopped is not None else ""))
    else:
        print("no episode finished")


def entry() -> int:
    return run_main("lisan-run", main)


if __name__ == "__main__":
    sys.exit(entry())
