"""`lisan-train`: train a LISAN actor (or a baseline) with TD3 on a Gymnasium task."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Sequence

from lisan_deploy.cli import count, run_main, seed
from lisan_deploy.config import CODINGS, LATERALS, PRESETS, RESETS, preset_config
from lisan_deploy.envs import SHORT_NAMES
from lisan_deploy.errors import LisanError

DEFAULT_STEPS = 1_000_000

# Actor fields that can override a preset, with their help texts.
ACTOR_FLAGS = {
    "hidden": (int, "+", "hidden layer sizes (default 256 256)"),
    "coding": (str, None, f"input coding: {', '.join(CODINGS)} (default pop-det)"),
    "encoder_pop": (int, None, "receptive fields per observation dimension (default 10)"),
    "decoder_pop": (int, None, "output neurons per action dimension (default 10)"),
    "timesteps": (int, None, "spiking timesteps T per action (default 5)"),
    "threshold": (float, None, "neuron threshold Vth (default 0.5)"),
    "current_decay": (float, None, "current decay a (default 0.5)"),
    "voltage_decay": (float, None, "voltage decay b (default 0.5; 0.75 in popsan-ref)"),
    "reset": (str, None, f"reset after a spike: {', '.join(RESETS)}"),
    "lateral": (str, None, f"lateral connection topology: {', '.join(LATERALS)}"),
    "lateral_k": (int, None, "neighbours per neuron for --lateral band (even, default 8)"),
    "lateral_init_std": (float, None, "std of the lateral weights' normal initialisation (default 0.05)"),
    "surrogate_window": (float, None, "half-width of the rectangular surrogate gradient (default 0.5)"),
    "encoder_threshold": (float, None, "encoder threshold (default 0.999)"),
    "std_init": (float, None, "initial receptive-field std (default sqrt(0.15))"),
    "obs_clip": (float, None, "clip of the normalised observation (default 3)"),
}
TD3_HELP = {
    "actor_lr": "actor learning rate", "critic_lr": "critic learning rate", "batch_size": "mini-batch size",
    "gamma": "discount factor", "tau": "soft target update rate", "policy_delay": "critic updates per actor update",
    "buffer_size": "replay buffer capacity", "expl_noise": "exploration noise std (times the action limit)",
    "target_noise": "target policy smoothing noise std", "noise_clip": "clip of the target policy noise",
    "start_steps": "steps of uniformly random actions before learning starts",
}


def build_parser() -> argparse.ArgumentParser:
    from training.td3 import TD3Config

    p = argparse.ArgumentParser(
        prog="lisan-train",
        description="Train a spiking actor (LISAN or a baseline) with TD3. Writes checkpoints (latest.pt, "
                    "best.pt), a resumable training state (resume.pt) and the learning curve (curve.csv, "
                    "curve.png) into the run directory.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default="hopper",
                   help=f"environment: {', '.join(SHORT_NAMES)} or a Gymnasium id such as Pendulum-v1")
    p.add_argument("--preset", default="lisan", help=f"actor preset: {', '.join(PRESETS)}")
    p.add_argument("--out", default=None, help="run directory (default runs/<preset>-<env>-s<seed>)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue the interrupted run in RUN_DIR (its configuration is read from there)")
    # No stored default: with --resume, "was --steps given?" must hold for every spelling (--steps=N, --step N).
    p.add_argument("--steps", type=count(1), default=argparse.SUPPRESS,
                   help=f"total environment steps (default: {DEFAULT_STEPS}; with --resume, the run's own)")
    p.add_argument("--seed", type=seed, default=0, help="random seed of the run")
    p.add_argument("--eval-every", type=count(1), default=10_000, help="evaluate and checkpoint every N steps")
    p.add_argument("--eval-episodes", type=count(1), default=10, help="episodes per evaluation")
    p.add_argument("--eval-max-steps", type=count(1), default=1000, help="step cap of an evaluation episode")
    p.add_argument("--threads", type=count(0), default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--no-obs-norm", action="store_true", help="disable the running observation normalisation")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    actor = p.add_argument_group("actor (override the preset)")
    for name, (typ, nargs, help_) in ACTOR_FLAGS.items():
        actor.add_argument("--" + name.replace("_", "-"), type=typ, nargs=nargs, default=None, help=help_)
    td3 = p.add_argument_group("TD3")
    for f in dataclasses.fields(TD3Config):
        if f.name in TD3_HELP:
            td3.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                             help=TD3_HELP[f.name])
    return p


RESUME_FLAGS = {"--resume", "--steps", "--quiet"}


def given_flags(argv: Sequence[str] | None) -> set[str]:
    """The long options written on the command line, whatever their spelling (--flag=V, an unambiguous
    prefix), found by parsing again with every default suppressed."""
    parser = build_parser()
    for action in parser._actions:
        action.default = argparse.SUPPRESS
    given = vars(parser.parse_args(sys.argv[1:] if argv is None else argv))
    return {a.option_strings[-1] for a in parser._actions if a.dest in given and a.option_strings}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from training.td3 import TD3Config
    from training.train import LoopConfig, RunConfig, resume_run, start_run

    steps = getattr(args, "steps", None)  # None: not given on the command line
    if args.resume:
        ignored = sorted(given_flags(argv) - RESUME_FLAGS)
        if ignored:
            raise LisanError(f"--resume continues the run as it was configured: {', '.join(ignored)} cannot be "
                             "changed (only --steps and --quiet)")
        trainer = resume_run(args.resume, total_steps=steps)
        print(f"resuming {args.resume} at step {trainer.step}", file=sys.stderr)
    else:
        overrides = {name: getattr(args, name) for name in ACTOR_FLAGS}
        if args.no_obs_norm:
            overrides["obs_norm"] = False
        actor_cfg = preset_config(args.preset, **overrides)
        td3_cfg = TD3Config(**{f: getattr(args, f) for f in TD3_HELP})
        loop = LoopConfig(env=args.env, total_steps=DEFAULT_STEPS if steps is None else steps, seed=args.seed,
                          eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                          eval_max_steps=args.eval_max_steps, threads=args.threads)
        out = args.out or f"runs/{args.preset}-{args.env}-s{args.seed}"
        trainer = start_run(out, RunConfig(actor_cfg, td3_cfg, loop))
    history = trainer.train(progress=not args.quiet)
    best = max(h["eval_return"] for h in history)
    print(f"done: {trainer.step} steps, last evaluation {history[-1]['eval_return']:.1f}, best {best:.1f}; "
          f"files in {trainer.run_dir}")
    return 0


def entry() -> int:
    return run_main("lisan-train", main)


if __name__ == "__main__":
    sys.exit(entry())
