"""Time per action of the numpy fixed-point engine against the float torch actor, same run, batch 1.

    python benchmarks/bench_engine.py [--repeats 7] [--actions 300] [--threads 1] [--json]

Both map one Hopper-sized observation (11 -> 3, hidden 256-256, T 5) to one action, as in the
closed loop. The float torch actor runs twice: as training uses it (the native spiking recurrence,
training/csrc/) and in plain PyTorch operations (the recurrence's Python loops, as on a machine
without a C++ compiler). The engine runs its layers as one wavefront (runtime/wavefront.py) and,
for comparison, layer by layer. Reported: the median over repeats of the mean time per action, and
the ratios.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import torch

from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.netlist import build_netlist
from lisan_deploy.config import preset_config
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor
from lisan_deploy.training import neurons
from lisan_deploy.training.evaluate import torch_policy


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
        policy = torch_policy(actor)
        by_layer = Engine(engine.netlist)
        by_layer.wavefront = None
        native = neurons.native_recurrence
        t = {}
        for _ in range(2):  # interleaved, so that a slow phase of the machine hits every variant
            t.setdefault("torch_native", []).append(time_per_call(policy, obs, args.repeats))
            neurons.native_recurrence = lambda: None
            try:
                t.setdefault("torch_python", []).append(time_per_call(policy, obs, args.repeats))
            finally:
                neurons.native_recurrence = native
            t.setdefault("engine", []).append(time_per_call(engine.act, obs, args.repeats))
            t.setdefault("engine_by_layer", []).append(time_per_call(by_layer.act, obs, args.repeats))
        ms = {k: min(v) * 1e3 for k, v in t.items()}
        rows.append({"preset": preset, "native_recurrence": native() is not None,
                     **{f"{k}_ms": v for k, v in ms.items()},
                     "speedup_vs_torch_native": ms["torch_native"] / ms["engine"],
                     "speedup_vs_torch_python": ms["torch_python"] / ms["engine"]})
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    from lisan_deploy.provenance import versions_line

    print(versions_line())
    print("ms per action at batch 1 (median of repeats; best of two interleaved rounds)")
    print(f"{'preset':<8}{'torch native':>14}{'torch python':>14}{'engine':>9}{'by layer':>10}"
          f"{'x torch native':>16}{'x torch python':>16}")
    for r in rows:
        print(f"{r['preset']:<8}{r['torch_native_ms']:>14.3f}{r['torch_python_ms']:>14.3f}{r['engine_ms']:>9.3f}"
              f"{r['engine_by_layer_ms']:>10.3f}{r['speedup_vs_torch_native']:>15.1f}x{r['speedup_vs_torch_python']:>15.1f}x")


if __name__ == "__main__":
    main()
