"""`lisan-train`: train a LISAN actor (or a baseline) with TD3 on a Gymnasium task."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from typing import Sequence

from lisan_deploy.config import (CODINGS, DEFAULT_STEPS, LATERALS, NEURON_MODELS, PRESETS, RESETS, SPIKING_TD3_DEFAULTS,
                                 SURROGATES, FineTuneMethod, TD3Config)
from lisan_deploy.envs import SHORT_NAMES
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.profile import Target
from lisan_deploy.training.recipe import RECIPES

from . import command_parser, count, flag_hints, parse_seeds, run_main, seed, weight_bits

# Every option's stored default is None (or False for a switch): a value that is not None was given on
# the command line, and the library fills in the rest (training/configure.py). Defaults are in the help.
# Fine-tuning starts from a trained actor: small steps, no random-action phase.
FINE_TUNE_DEFAULTS = {"actor_lr": 1e-5, "start_steps": 0, "expl_noise": 0.1, "actor_lr_warmup": 0,
                      "actor_delay": 0, "poisson_anneal": 0,
                      "drive_penalty": 0.0}


# Actor fields that can override a preset, with their help texts.
ACTOR_FLAGS = {
    "hidden": (int, "+", "hidden layer sizes (default: 256 256)"),
    "coding": (str, None, f"input coding: {', '.join(CODINGS)} (default: pop-det)"),
    "encoder_pop": (int, None, "receptive fields per observation dimension (default: 10)"),
    "decoder_pop": (int, None, "output neurons per action dimension (default: 10)"),
    "timesteps": (int, None, "spiking timesteps T per action (default: 5)"),
    "threshold": (float, None, "neuron threshold Vth (default: 0.5)"),
    "current_decay": (float, None, "current decay a (default: 0.5)"),
    "voltage_decay": (float, None, "voltage decay b (default: 0.5; 0.75 in popsan-ref)"),
    "reset": (str, None, f"reset after a spike: {', '.join(RESETS)} (default: the preset's)"),
    "lateral": (str, None, f"lateral connection topology: {', '.join(LATERALS)} (default: the preset's)"),
    "lateral_k": (int, None, "neighbours per neuron for --lateral band (even; default: 8)"),
    "lateral_init_std": (float, None, "std of the lateral weights' normal initialisation (default: 0.05)"),
    "surrogate": (str, None, f"shape of the surrogate gradient dO/dV in training: {', '.join(SURROGATES)} "
                             "(the spikes and the deployed actor are the same under either; default: rectangle, the "
                             "paper's eq. 9; under fast-sigmoid whole action populations die more often: "
                             "docs/dead-outputs.md)"),
    "surrogate_window": (float, None, "half-width w of the surrogate gradient: the rectangle [|V - Vth| < w], "
                                      "the fast sigmoid 1/(1 + |V - Vth|/w)^2 (default: 0.5)"),
    "neuron_model": (str, None, f"where a neuron's bias and lateral term enter: {', '.join(NEURON_MODELS)} (paper: "
                                "the bias in the current, the lateral term on one step's voltage, eqs. 3 and 8; xylo: "
                                "the bias on every step's voltage, the lateral term a decaying current, as Xylo's "
                                "neuron; default: the preset's, xylo in lisan-xylo; docs/xylo.md)"),
    "encoder_threshold": (float, None, "encoder threshold (default: 0.999)"),
    "std_init": (float, None, "initial receptive-field std (default: sqrt(0.15))"),
    "obs_clip": (float, None, "clip of the normalised observation (default: 3)"),
}
TD3_HELP = {
    "actor_lr": f"actor learning rate (default: {SPIKING_TD3_DEFAULTS['actor_lr']:g} for a spiking actor, "
                f"{TD3Config.actor_lr:g} for dan)",
    "critic_lr": "critic learning rate", "batch_size": "mini-batch size",
    "gamma": "discount factor", "tau": "soft target update rate", "policy_delay": "critic updates per actor update",
    "buffer_size": "replay buffer capacity", "expl_noise": "exploration noise std (times the action limit)",
    "target_noise": "target policy smoothing noise std", "noise_clip": "clip of the target policy noise",
    "start_steps": "steps of uniformly random actions before learning starts",
    "update_after": "step from which updates happen (default: where the random actions end; PopSAN's code: 1000)",
    "update_every": "every N steps, N updates in a row (default 1; PopSAN's code: 50)",
    "actor_lr_warmup": "updates over which the actor's learning rate rises linearly from 0 to --actor-lr, against "
                       "the dead output population (docs/dead-outputs.md; default: "
                       f"{SPIKING_TD3_DEFAULTS['actor_lr_warmup']} for a spiking actor, 0 for dan; 0: none)",
    "actor_delay": "updates at the start that train the critics alone, the actor frozen (the lr warm-up counts "
                   "from the actor's first update), against the dead output population (docs/dead-outputs.md; "
                   "0: the actor learns from the first update)",
    "drive_penalty": "weight of the output drive penalty in the actor's loss: mean max(|W x + b - Vth| - w, 0)^2 "
                     "over output neurons, states and timesteps, against the dead output population "
                     f"(docs/dead-outputs.md; default: {SPIKING_TD3_DEFAULTS['drive_penalty']:g} for a spiking "
                     "actor; 0: the paper's loss; spiking actors only)",
    "poisson_anneal": "updates over which a pop-det actor's input is partly Poisson-coded in training, the share "
                      "falling linearly from 1 to 0 (0: deterministic from the start; evaluation and export "
                      "always see the deterministic encoder)",
}
TD3_TYPES = {"update_after": count(0), "update_every": count(1), "actor_lr_warmup": count(0),
             "actor_delay": count(0), "poisson_anneal": count(0)}  # the rest: the type of the field's default


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "lisan-train",
        "Train a spiking actor (LISAN or a baseline) with TD3. Writes checkpoints (latest.pt, "
        "best.pt), a resumable training state (resume.pt) and the learning curve (curve.csv, "
        "curve.png) into the run directory.",
        "lisan-train --env hopper --preset lisan --actor-lr 1e-4 --steps 1000000 --out runs/lisan-hopper",
        "lisan-train --resume runs/lisan-hopper            # continue an interrupted run exactly",
        "lisan-train --fixed-point 8 --init runs/lisan-hopper/best.pt --out runs/lisan-hopper-int8")
    p.add_argument("--env", default=None,
                   help=f"environment: {', '.join(SHORT_NAMES)} or a Gymnasium id such as Pendulum-v1 "
                        "(default: hopper)")
    p.add_argument("--preset", default=None, help=f"actor preset: {', '.join(PRESETS)} (default: lisan)")
    p.add_argument("--recipe", choices=RECIPES, default=None,
                   help="whose training recipe supplies the defaults: paper (the LISAN paper's TD3, one update "
                        "per step once the random actions end; the preset's coding) or popsan (PopSAN's public code: "
                        "updates from step 1000, 50 every 50 steps, actor lr 1e-4, Poisson coding on Hopper and "
                        "Walker2d); flags given explicitly override it (default: paper)")
    p.add_argument("--out", default=None, help="run directory (default runs/<preset>-<env>-s<seed>)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None,
                   help="continue the interrupted run in RUN_DIR (its configuration is read from there)")
    p.add_argument("--steps", type=count(1), default=None,
                   help=f"total environment steps (default: {DEFAULT_STEPS}; with --resume, the run's own)")
    p.add_argument("--seed", type=seed, default=None, help="random seed of the run (default: 0)")
    p.add_argument("--seeds", default=None, metavar="SEEDS",
                   help="train several seeds of this configuration in one process, their networks batched "
                        "(a range 0-9 or a list 0,3,5): --out is then a group folder holding one run folder "
                        "s<seed>/ per seed, each as a single run writes it")
    p.add_argument("--eval-every", type=count(1), default=None,
                   help="evaluate and checkpoint every N steps (default: 10000)")
    p.add_argument("--eval-episodes", type=count(1), default=None, help="episodes per evaluation (default: 10)")
    p.add_argument("--eval-max-steps", type=count(1), default=None,
                   help="step cap of an evaluation episode (default: 1000)")
    p.add_argument("--threads", type=count(0), default=None, help="torch CPU threads (default: 0, torch's own)")
    p.add_argument("--no-obs-norm", action="store_true", help="disable the running observation normalisation")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    ft = p.add_argument_group(
        "fixed-point fine-tuning (train the integer actor itself through the bit-true forward; evaluations "
        "are the integer actor's own returns; checkpoints record the fixed-point configuration)")
    ft.add_argument("--fixed-point", metavar="BITS", type=weight_bits, default=None,
                    help="fine-tune at this weight width (2..8) the actor given by --init")
    ft.add_argument("--init", metavar="ACTOR_OR_RUN", default=None,
                    help="the trained actor to fine-tune: an actor checkpoint "
                         "(.pt, e.g. examples/hopper-lisan/actor.pt "
                         "or one from lisan-import) or a run directory (its resume.pt: critics, buffer, optimisers)")
    ft.add_argument("--fine-tune", choices=[m.value for m in FineTuneMethod], default=None,
                    help="distill: the integer actor learns the float actor's actions on the states it visits "
                         "itself (DAgger); td3: TD3 through the bit-true actor (default: distill)")
    ft.add_argument("--target", choices=Target.values(), default=None,
                    help="the integer actor fine-tuned: lisan (the lisan-int32 netlist, its integer ONNX and C) or "
                         "xylo (the actor on SynSense's Xylo Audio 2 as lisan-export maps it for the xylo target and "
                         "xylosim runs it; docs/xylo.md) (default: lisan)")
    ft.add_argument("--critic-warmup", type=count(0), default=None,
                    help="td3 from a bare actor checkpoint: steps of critic-only updates (the integer actor "
                         "collecting with exploration noise) before actor updates begin (default: 10000)")
    actor = p.add_argument_group("actor (override the preset)")
    for name, (typ, nargs, help_) in ACTOR_FLAGS.items():
        actor.add_argument("--" + name.replace("_", "-"), type=typ, nargs=nargs, default=None, help=help_)
    td3 = p.add_argument_group("TD3")
    for f in dataclasses.fields(TD3Config):
        if f.name in TD3_HELP:
            text = TD3_HELP[f.name]
            td3.add_argument("--" + f.name.replace("_", "-"), type=TD3_TYPES.get(f.name, type(f.default)),
                             default=None, help=text if "default" in text else f"{text} (default: {f.default})")
    return p


RESUME_OPTIONS = {"resume", "steps", "quiet"}


def given_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, str]:
    """{dest: option} of every option given on the command line (a value that is not None or False)."""
    return {a.dest: a.option_strings[-1] for a in parser._actions
            if a.option_strings and getattr(args, a.dest, None) not in (None, False)}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from lisan_deploy.training.train import RunExists, SeedOfGroup, TotalBelowTrained

    with flag_hints({RunExists: lambda exc: f"{exc}: lisan-train --resume {exc.folder}",
                     SeedOfGroup: lambda exc: f"{exc}: lisan-train --resume {exc.group}",
                     TotalBelowTrained: lambda exc: f"{exc} (--steps {exc.reached} or more)"}):
        trainer = prepare(args, given_options(parser, args))
    if args.resume and trainer.trained_steps >= trainer.run.loop.total_steps:
        print(f"{args.resume} is complete: it has trained all {trainer.run.loop.total_steps} steps; nothing to "
              "resume (give --steps with a larger total to train it further)", file=sys.stderr)
        return 0
    trainer.train(progress=not args.quiet)
    if trainer.grouped:
        for seat in trainer.seats:
            best = max(h["eval_return"] for h in seat.history)
            print(f"seed {seat.seed}: last evaluation {seat.history[-1]['eval_return']:.1f}, best {best:.1f}")
        print(f"done: {trainer.step} steps x {len(trainer.seeds)} seeds; files in {trainer.folder}")
        return 0
    history = trainer.history
    best = max(h["eval_return"] for h in history)
    print(f"done: {trainer.step} steps, last evaluation {history[-1]['eval_return']:.1f}, best {best:.1f}; "
          f"files in {trainer.folder}")
    return 0


def prepare(args: argparse.Namespace, given: dict[str, str]):
    """The trainer that the parsed command line asks for: resumed (a run or a group), fine-tuning, a new
    group (--seeds) or a new run. `given`: the options given, as `given_options` returns them."""
    from lisan_deploy.training.run_folder import start_group, start_run

    if args.resume:
        return resume(args, given)
    if args.target is not None and args.fixed_point is None:
        raise LisanError("--target names the integer actor that fixed-point fine-tuning trains: give it with "
                         "--fixed-point BITS and --init ACTOR_OR_RUN")
    if args.seeds is not None:
        seeds = parse_seeds(args.seeds)
        if args.fixed_point is not None or args.init is not None:
            raise LisanError("--seeds trains new runs; fixed-point fine-tuning (--fixed-point, --init) takes one "
                             "actor at a time")
        if "seed" in given:
            raise LisanError("give either --seed (one run) or --seeds (a group), not both")
        run = run_config(request(args, 0))  # the group's own configuration; each seed's run carries its seed
        return start_group(args.out or f"runs/{run_name(args)}-s{seeds[0]}-{seeds[-1]}", run, seeds)
    if args.fixed_point is not None or args.init is not None:
        return start_fine_tune(args, given)
    run = run_config(request(args, args.seed or 0))
    trainer = start_run(args.out or f"runs/{run_name(args)}-s{args.seed or 0}", run)
    warn_early_end(run)
    return trainer


def run_name(args) -> str:
    return f"{args.preset or 'lisan'}-{args.env or 'hopper'}"


def given_values(args, names) -> dict:
    """{name: value} of the options among `names` that were given (not None)."""
    return {n: getattr(args, n) for n in names if getattr(args, n) is not None}


def request(args, seed_: int):
    """The TrainRequest of the flags given."""
    from lisan_deploy.training.configure import LOOP_FIELDS, TrainRequest

    actor = given_values(args, ACTOR_FLAGS)
    if "hidden" in actor:
        actor["hidden"] = tuple(actor["hidden"])
    return TrainRequest(env=args.env or "hopper", preset=args.preset or "lisan", recipe=args.recipe or "paper",
                        seed=seed_, total_steps=args.steps, obs_norm=not args.no_obs_norm, actor=actor,
                        td3=given_values(args, TD3_HELP), loop=given_values(args, LOOP_FIELDS))


def run_config(req):
    from lisan_deploy.training.configure import run_config as resolve

    return resolve(req)


def resume(args, given: dict[str, str]):
    from lisan_deploy.training.run_folder import is_group, resume_group, resume_run

    group = is_group(args.resume)
    if args.seeds is not None:
        if group:
            raise LisanError(f"{args.resume} resumes with its own seeds: drop --seeds")
        raise LisanError(f"{args.resume} is a single-seed run: --seeds cannot join it (resume it alone, or start "
                         "a group with --seeds and a new --out)")
    ignored = sorted(option for dest, option in given.items() if dest not in RESUME_OPTIONS)
    if ignored:
        raise LisanError(f"--resume continues the {'group' if group else 'run'} as it was configured: "
                         f"{', '.join(ignored)} cannot be changed (only --steps and --quiet)")
    trainer = (resume_group if group else resume_run)(args.resume, total_steps=args.steps)
    if trainer.trained_steps < trainer.run.loop.total_steps:
        what = f"the group {args.resume} ({len(trainer.seeds)} seeds)" if group else args.resume
        print(f"resuming {what} at step {trainer.step}", file=sys.stderr)
    return trainer


def warn_early_end(run) -> None:
    td3_cfg, total = run.td3, run.loop.total_steps
    if total <= td3_cfg.start_steps:
        print(f"lisan-train: warning: --steps {total} is not above --start-steps {td3_cfg.start_steps}: "
              "every action is random and the run ends in its random-action phase", file=sys.stderr)
    if total < td3_cfg.first_update:
        print(f"lisan-train: warning: --steps {total} is below the first update (step {td3_cfg.first_update}): "
              "no update happens (the actor stays as initialised)", file=sys.stderr)


def start_fine_tune(args, given: dict[str, str]):
    from lisan_deploy.config import FineTuneConfig
    from lisan_deploy.envs import resolve_env_id
    from lisan_deploy.training.finetune import check_fine_tunable, load_source
    from lisan_deploy.training.configure import LOOP_FIELDS
    from lisan_deploy.training.run_folder import start_run
    from lisan_deploy.training.train import LoopConfig, RunConfig

    if args.fixed_point is None or args.init is None:
        raise LisanError("fixed-point fine-tuning needs both --fixed-point BITS and --init ACTOR_OR_RUN")
    actor_flags = sorted(option for dest, option in given.items() if dest in ACTOR_FLAGS
                         or dest in ("preset", "no_obs_norm"))
    if actor_flags:
        raise LisanError(f"--init fine-tunes the given actor as it is: {', '.join(actor_flags)} cannot change it")
    source = load_source(args.init)
    check_fine_tunable(source.actor, args.init)
    if args.env is not None and resolve_env_id(args.env) != source.env_id:
        raise LisanError(f"{args.init} was trained on {source.env_id}, not {resolve_env_id(args.env)}")
    td3 = dict(FINE_TUNE_DEFAULTS, **given_values(args, TD3_HELP))
    if source.td3 is not None:  # the run's critics continue as they are, its buffer travels whole
        td3["critic_hidden"] = tuple(source.td3["critic_hidden"])
        td3["buffer_size"] = max(td3.get("buffer_size", TD3Config.buffer_size), int(source.td3["buffer_size"]))
    loop = LoopConfig(env=source.env_id, total_steps=100_000 if args.steps is None else args.steps,
                      seed=args.seed or 0, **given_values(args, LOOP_FIELDS))
    ft = FineTuneConfig(bits=args.fixed_point, method=args.fine_tune or FineTuneMethod.DISTILL.value,
                        source=str(args.init),
                        critic_warmup=10_000 if args.critic_warmup is None else args.critic_warmup,
                        target=args.target or Target.LISAN.value)
    xylo = ft.target is Target.XYLO
    if xylo:  # before anything is written: refused in one line where the actor does not fit Xylo
        from lisan_deploy.training.bit_true import fixed_point_config

        ft.weight_shifts = fixed_point_config(source.actor, ft.bits, ft.target).weight_shifts
    out = args.out or (f"runs/{source.actor.config.preset}-int{args.fixed_point}{'-xylo' if xylo else ''}-{ft.method}"
                       f"-s{args.seed or 0}")
    trainer = start_run(out, RunConfig(source.actor.config, TD3Config(**td3), loop, ft), source)
    if trainer.warm_critics and loop.total_steps <= ft.critic_warmup:
        print(f"lisan-train: warning: --steps {loop.total_steps} is within the critic warm-up (--critic-warmup "
              f"{ft.critic_warmup}): only the critics learn, the actor stays as it was given", file=sys.stderr)
    return trainer


def entry() -> int:
    return run_main("lisan-train", main)


if __name__ == "__main__":
    sys.exit(entry())
