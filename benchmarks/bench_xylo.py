"""Time per action with SynSense's xylosim computing it, beside the generated C engine, batch 1.

    python benchmarks/bench_xylo.py [--repeats 5] [--actions 300] [--xylo-actor PATH] [--json [PATH]]

For the shipped Hopper actors (examples/hopper-lisan, examples/hopper-popsan), on the observations of
one float-actor episode, in one run:

    C via ctypes        lisan-run --backend c's call on the actor's int8 netlist (profile lisan-int32)
    numpy lisan-int32   the numpy engine on that netlist
    numpy xylo-v2       the numpy engine on the actor's xylo-v2 netlist
    xylosim             lisan-run --backend xylosim's call: xylosim.v2.XyloLayer computes every spike

The xylo-v2 netlists are the shipped actors mapped as far as Xylo carries them: 110 input channels,
512 hidden and 30 readout neurons exceed Xylo Audio 2 (16, 1000, 8), so they map with xylosim's own
limits only, and LISAN's output population loses its lateral weights (readout neurons have none).
And the chip-sized actor of the `lisan-xylo` preset (examples/hopper-lisan-xylo, or --xylo-actor),
mapped within Xylo Audio 2's limits. It runs Xylo's neuron model, which the lisan-int32 netlist does
not: it has no C or lisan-int32 time, and its xylosim/C ratio is against the first shipped actor's C.

Medians over repeats of the mean time per action; ratios against C via ctypes. xylosim's and the
xylo-v2 numpy engine's actions are first checked equal.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.cli import count
from lisan_deploy.config import NeuronModel
from lisan_deploy.fixedpoint.xylo_map import XYLO_AUDIO2, XYLOSIM_ONLY
from lisan_deploy.netlist import build_xylo_netlist
from lisan_deploy.rollout import rollout_observations
from lisan_deploy.runtime import Engine
from lisan_deploy.runtime.c_backend import CBackend
from lisan_deploy.runtime.xylo_backend import XylosimBackend
from lisan_deploy.exporters import build_netlist, spec_from_actor
from lisan_deploy.training import load_actor
from lisan_deploy.training.evaluate import torch_policy
from bench_engine import time_per_call
from report import add_json_flag, print_report

ROOT = Path(__file__).resolve().parents[1]
ACTORS = {"lisan": ROOT / "examples/hopper-lisan/actor.pt", "popsan": ROOT / "examples/hopper-popsan/actor.pt"}
XYLO_ACTOR = ROOT / "examples/hopper-lisan-xylo/actor.pt"


def measure(preset: str, path: Path, actions: int, repeats: int) -> dict:
    actor, ckpt = load_actor(path)
    spec = spec_from_actor(actor)
    prov = {"preset": preset, "env_id": ckpt["env_id"]}
    chip_sized = actor.config.neuron_model is NeuronModel.XYLO
    if chip_sized:  # Xylo's own actor: it fits Xylo Audio 2 and has no lisan-int32 netlist
        xylo = build_xylo_netlist(spec, 8, prov, XYLO_AUDIO2)
    else:
        carried = dataclasses.replace(spec, layers=(*spec.layers[:-1], dataclasses.replace(spec.layers[-1],
                                                                                          lateral=None)))
        xylo = build_xylo_netlist(carried, 8, prov, XYLOSIM_ONLY)
    obs = rollout_observations(torch_policy(actor), ckpt["env_id"], 1, 0, actions)[:actions]
    rows = [o[None] for o in obs]
    numpy_x, sim = Engine(xylo), XylosimBackend(xylo)
    if not all(np.array_equal(numpy_x.run(r).action_int, sim.run(r).action_int) for r in rows[:50]):
        raise SystemExit(f"{preset}: xylosim's actions differ from the xylo-v2 engine's")
    runs = [("numpy_xylo_us", numpy_x.run), ("xylosim_us", sim.run)]
    if not chip_sized:
        int32 = build_netlist(spec, 8, prov)
        c = CBackend(int32, int32.to_dict()["content_hash"])
        runs = [("c_ctypes_us", c.run), ("numpy_int32_us", Engine(int32).run), *runs]
    times = {name: time_per_call(fn, rows, repeats) * 1e6 for name, fn in runs}
    spikes = float(np.mean([sum(int(s.sum()) for s in numpy_x.run(r).spikes) for r in rows[:50]]))
    return dict(preset=preset, actions=len(rows), **{k: round(v, 1) for k, v in times.items()},
                xylo_spikes_per_action=round(spikes, 1))


def _cell(row: dict, key: str, width: int) -> str:
    return f"{row[key]:>{width}.1f}" if row.get(key) is not None else f"{'-':>{width}}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=count(1), default=5, help="repeats; the median is reported")
    p.add_argument("--actions", type=count(20), default=300, help="actions per repeat (one episode's observations)")
    p.add_argument("--presets", nargs="+", default=list(ACTORS), choices=list(ACTORS), help="shipped actors to time")
    p.add_argument("--xylo-actor", type=Path, default=XYLO_ACTOR if XYLO_ACTOR.exists() else None,
                   help="also a chip-sized actor of the lisan-xylo preset (default: examples/hopper-lisan-xylo's, "
                        "where shipped)")
    add_json_flag(p)
    args = p.parse_args(argv)
    actors = {**{preset: ACTORS[preset] for preset in args.presets}, **({"lisan-xylo": args.xylo_actor}
                                                                          if args.xylo_actor else {})}
    rows = [measure(preset, path, args.actions, args.repeats) for preset, path in actors.items()]
    c_us = rows[0].get("c_ctypes_us")  # the baseline: C via ctypes on the first paper-model actor
    for r in rows:
        r["xylosim_vs_c"] = round(r["xylosim_us"] / c_us, 1) if c_us else None
    lines = [f"# Hopper actors, int8, batch 1, median of {args.repeats} x up to {args.actions} actions; xylo-v2: "
             "shipped actors mapped with xylosim's own limits, lisan-xylo within Xylo Audio 2's; "
             f"xylosim/C: against C via ctypes on {rows[0]['preset']}",
             f"{'preset':<11}{'C ctypes us':>12}{'numpy int32 us':>15}{'numpy xylo us':>14}{'xylosim us':>11}"
             f"{'xylosim/C':>10}{'spikes/action':>14}"]
    for r in rows:
        lines.append(f"{r['preset']:<11}{_cell(r, 'c_ctypes_us', 12)}{_cell(r, 'numpy_int32_us', 15)}"
                     f"{_cell(r, 'numpy_xylo_us', 14)}{_cell(r, 'xylosim_us', 11)}{_cell(r, 'xylosim_vs_c', 9)}x"
                     f"{r['xylo_spikes_per_action']:>14.1f}")
    print_report("\n".join(lines), {"rows": rows, "repeats": args.repeats, "actions": args.actions}, args.json,
                 extra=("xylosim",))
    return 0


if __name__ == "__main__":
    sys.exit(main())
