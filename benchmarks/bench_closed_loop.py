"""Closed-loop cost on Hopper-v5: simulation, fixed-point engine, MCAP logging, float torch actor.

    python benchmarks/bench_closed_loop.py [--netlist N.json --checkpoint C.pt] [--steps 1000] [--repeats 5]

Drives 1000 environment steps (resetting when an episode ends) four ways in the same process:
the numpy engine without logging, the numpy engine with MCAP logging, and the float torch actor at
batch 1; the time inside env.step is measured separately. Without --netlist/--checkpoint it builds
an untrained `lisan` actor of the paper's size and exports it. Reports medians over repeats.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch


class Timed:
    """Wraps a callable (or an object's `run`) and accumulates the seconds spent in it."""

    def __init__(self, fn):
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *a):
        t0 = time.perf_counter()
        out = self.fn(*a)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return out


class TimedEnv:
    def __init__(self, env):
        self.env, self.unwrapped = env, env.unwrapped
        self.step = Timed(env.step)
        self.reset = env.reset


class TimedBackend:
    def __init__(self, backend):
        self.netlist, self.run = backend.netlist, Timed(backend.run)


def engine_loop(engine, env, steps: int, logger, model) -> tuple[float, float, float, int]:
    """The real lisan-run loop (runtime.closed_loop.run_episodes) over episodes until `steps` steps."""
    from lisan_deploy.runtime.closed_loop import run_episodes

    tenv, tback = TimedEnv(env), TimedBackend(engine)
    t0 = time.perf_counter()
    done, seed = 0, 0
    while done < steps:
        done += run_episodes(tback, tenv, [seed], steps - done, model, logger)[0].length
        seed += 1
    return time.perf_counter() - t0, tenv.step.seconds, tback.run.seconds, done


def torch_loop(policy, env, steps: int) -> tuple[float, float, float, int]:
    """The same episodes driven by the float actor (no counting, no logging)."""
    tenv, tpol = TimedEnv(env), Timed(policy)
    t0 = time.perf_counter()
    done, seed = 0, 0
    while done < steps:
        obs, _ = tenv.reset(seed=seed)
        while done < steps:
            obs, _, term, trunc, _ = tenv.step(tpol(obs))
            done += 1
            if term or trunc:
                break
        seed += 1
    return time.perf_counter() - t0, tenv.step.seconds, tpol.seconds, done


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--netlist", default=None, help="netlist to run (with --checkpoint: its float actor)")
    p.add_argument("--checkpoint", default=None, help="the float actor's checkpoint")
    p.add_argument("--steps", type=int, default=1000, help="environment steps per measurement")
    p.add_argument("--repeats", type=int, default=5, help="repeats; medians are reported")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    from lisan_deploy.training.actor_spec import spec_from_actor
    from lisan_deploy.netlist import build_netlist
    from lisan_deploy.config import preset_config
    from lisan_deploy.energy import ENERGY_MODELS
    from lisan_deploy.envs import make_env
    from lisan_deploy.netlist import load_netlist
    from lisan_deploy.runtime.engine import Engine
    from lisan_deploy.runtime.mcap_log import RunLogger
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import load_actor
    from lisan_deploy.training.evaluate import torch_policy

    if args.netlist:
        netlist = load_netlist(args.netlist)
        actor, _ = load_actor(args.checkpoint)
    else:
        torch.manual_seed(0)
        actor = build_actor(preset_config("lisan", obs_dim=11, act_dim=3)).eval()
        netlist = build_netlist(spec_from_actor(actor), 8, {"preset": "lisan", "env_id": "Hopper-v5"})
    engine = Engine(netlist)
    env = make_env("Hopper-v5")
    model = ENERGY_MODELS["horowitz45-int"]
    fp = torch_policy(actor)
    rows = {"engine": [], "engine+log": [], "torch": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            rows["engine"].append(engine_loop(engine, env, args.steps, None, model))
            with RunLogger(Path(tmp) / f"b{r}.mcap", b"{}", {"bench": "1"}) as logger:
                rows["engine+log"].append(engine_loop(engine, env, args.steps, logger, model))
            rows["torch"].append(torch_loop(fp, env, args.steps))
    med = {k: [statistics.median(x[i] for x in v) for i in range(3)] for k, v in rows.items()}
    # engine+log's "actor" column excludes the counting and logging, which land in "rest"
    n = args.steps
    from lisan_deploy.provenance import versions_line

    print(versions_line())
    print(f"{n} Hopper-v5 steps, medians of {args.repeats} (ms per step)")
    print(f"{'loop':<12}{'wall':>9}{'env.step':>10}{'actor':>9}{'rest (log)':>12}")
    for k, (wall, t_env, t_pol) in med.items():
        print(f"{k:<12}{1e3 * wall / n:>9.3f}{1e3 * t_env / n:>10.3f}{1e3 * t_pol / n:>9.3f}"
              f"{1e3 * (wall - t_env - t_pol) / n:>12.3f}")
    speed = med["torch"][2] / med["engine"][2]
    log_cost = (med["engine+log"][0] - med["engine"][0]) / n
    print(f"engine vs float torch actor per action (batch 1): {speed:.1f}x faster")
    print(f"logging adds {1e3 * log_cost:.3f} ms per step; "
          f"the simulation costs {1e3 * med['engine'][1] / n:.3f} ms per step")


if __name__ == "__main__":
    main()
