"""Time per action of the numpy fixed-point engine against the float torch actor, same run, batch 1.

    python benchmarks/bench_engine.py [--repeats 7] [--actions 300] [--threads 1] [--json]

Both map one Hopper-sized observation (11 -> 3, hidden 256-256, T 5) to one action, as in the
closed loop. Reported: the median over repeats of the mean time per action, and the ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from exporters.float_spec import spec_from_actor
from exporters.netlist_export import build_netlist
from lisan_deploy.config import preset_config
from runtime.engine import Engine
from training.actor import build_actor
from training.evaluate import torch_policy


def time_per_call(fn, inputs, repeats: int) -> float:
    for x in inputs[:20]:
        fn(x)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for x in inputs:
            fn(x)
        runs.append((time.perf_counter() - t0) / len(inputs))
    return statistics.median(runs)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=7, help="repeats; the median is reported")
    p.add_argument("--actions", type=int, default=300, help="actions per repeat")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--presets", nargs="+", default=["lisan", "popsan"], help="presets to measure")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(args.actions, 11)).astype(np.float32)
    rows = []
    for preset in args.presets:
        torch.manual_seed(0)
        actor = build_actor(preset_config(preset, obs_dim=11, act_dim=3)).eval()
        engine = Engine(build_netlist(spec_from_actor(actor), 8, {"preset": preset, "env_id": "Hopper-v5"}))
        t_torch = time_per_call(torch_policy(actor), obs, args.repeats)
        t_engine = time_per_call(engine.act, obs, args.repeats)
        rows.append({"preset": preset, "torch_ms": t_torch * 1e3, "engine_ms": t_engine * 1e3,
                     "speedup": t_torch / t_engine})
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(f"{'preset':<10}{'float torch ms/action':>24}{'int engine ms/action':>24}{'speedup':>10}")
    for r in rows:
        print(f"{r['preset']:<10}{r['torch_ms']:>24.3f}{r['engine_ms']:>24.3f}{r['speedup']:>9.1f}x")


if __name__ == "__main__":
    main()
