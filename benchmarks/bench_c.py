"""Time per action of the generated C engine against the torch actor and the numpy engine, batch 1.

    python benchmarks/bench_c.py [--repeats 7] [--actions 1000] [--json [PATH]]

For the shipped Hopper actors (examples/hopper-lisan, examples/hopper-popsan) at int8, on the
observations of one float-actor episode, in one run:

    torch          the float torch actor with the native spiking recurrence (as training runs it)
    numpy engine   runtime/engine.py (the wavefront), Engine.act
    C via ctypes   lisan-run --backend c's call: the compiled netlist through ctypes, buffers reused
    C alone        the compiled netlist called from C in a loop (clock_gettime), the engine's own cost

Medians over repeats of the mean time per action; ratios against the torch actor. Every variant's
actions are first checked equal to the numpy engine's (the float actor's are not: it is not the
integer actor).
"""

from __future__ import annotations

import argparse
import ctypes
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # runnable from a checkout without installing

from lisan_deploy.cli import count
from lisan_deploy.rollout import rollout_observations
from lisan_deploy.runtime import Engine
from lisan_deploy.runtime.c_backend import CFLAGS, HOST_FLAGS, CBackend, find_compiler
from lisan_deploy.runtime.c_codegen import generate_c
from lisan_deploy.exporters import build_netlist, spec_from_actor
from lisan_deploy.training import load_actor
from lisan_deploy.training.evaluate import torch_policy
from bench_engine import time_per_call
from report import add_json_flag, print_report

ROOT = Path(__file__).resolve().parents[1]
ACTORS = {"lisan": ROOT / "examples/hopper-lisan/actor.pt", "popsan": ROOT / "examples/hopper-popsan/actor.pt"}

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "lisan_actor.h"
int main(int argc, char **argv) {
    FILE *f = fopen(argv[1], "rb");
    long n = atol(argv[2]), reps = atol(argv[3]), r, i;
    float *obs = malloc(sizeof(float) * LISAN_OBS_DIM * n), action[LISAN_ACT_DIM];
    int32_t y[LISAN_ACT_DIM];
    struct timespec a, b;
    if (argc < 4) return 2;
    if (!f || fread(obs, sizeof(float) * LISAN_OBS_DIM, n, f) != (size_t)n) return 1;
    for (r = 0; r < reps; ++r) {
        clock_gettime(CLOCK_MONOTONIC, &a);
        for (i = 0; i < n; ++i) lisan_infer(obs + i * LISAN_OBS_DIM, NULL, NULL, NULL, NULL, NULL, y, action);
        clock_gettime(CLOCK_MONOTONIC, &b);
        printf("%.1f\n", ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n);
    }
    return 0;
}
"""


def c_alone_ns(netlist, chash, obs: np.ndarray, repeats: int) -> list[float]:
    code = generate_c(netlist, chash)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "lisan_actor.c").write_text(code.source)
        (d / "lisan_actor.h").write_text(code.header)
        (d / "main.c").write_text(HARNESS)
        obs.astype(np.float32).tofile(d / "obs.bin")
        subprocess.run([find_compiler(), *[f for f in CFLAGS if f not in ("-pedantic", "-Werror")], *HOST_FLAGS, "-o",
                        str(d / "bench"),
                        str(d / "main.c"), str(d / "lisan_actor.c")], check=True)
        out = subprocess.run([str(d / "bench"), str(d / "obs.bin"), str(len(obs)), str(repeats)],
                             capture_output=True, text=True, check=True).stdout
    return [float(x) for x in out.split()]


def fast_c_call(backend: CBackend):
    """lisan_infer through ctypes with raw pointers and reused buffers (what a tight loop would do)."""
    fn = backend.lib.lisan_infer
    fn.argtypes = [ctypes.c_void_p] * 8
    y = np.empty(backend.act, np.int32)
    action = np.empty(backend.act, np.float32)
    yp, ap = y.ctypes.data, action.ctypes.data

    def act(obs32: np.ndarray) -> np.ndarray:
        fn(obs32.ctypes.data, None, None, None, None, None, yp, ap)
        return action.copy()
    act.buffers = (y, action)  # the raw pointers above are only valid while these live
    return act


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=count(1), default=7, help="repeats (median reported)")
    p.add_argument("--actions", type=count(10), default=1000, help="observations per repeat")
    p.add_argument("--threads", type=count(1), default=1, help="torch CPU threads")
    add_json_flag(p)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows, lines = [], [f"# shipped Hopper actors, int8, batch 1, median of {args.repeats} x {args.actions} actions",
                       f"{'preset':<8}{'torch us':>10}{'numpy us':>10}{'C ctypes us':>13}{'C alone us':>12}"
                       f"{'C alone vs torch':>18}{'SynOps/action':>15}"]
    for preset, path in ACTORS.items():
        actor, ckpt = load_actor(path)
        net = build_netlist(spec_from_actor(actor), 8, {"preset": preset, "env_id": ckpt["env_id"]})
        chash = net.to_dict()["content_hash"]
        obs = rollout_observations(torch_policy(actor), ckpt["env_id"], 1, 0, args.actions)[: args.actions]
        obs32 = [np.ascontiguousarray(o, np.float32) for o in obs]
        engine, backend = Engine(net), CBackend(net, chash)
        c_call = fast_c_call(backend)
        want = engine.run(obs).action
        got = np.stack([c_call(o) for o in obs32])
        assert np.array_equal(got, want), "the C engine's actions are the numpy engine's"
        from lisan_deploy.synops import count_per_sample

        res = engine.run(obs)
        synops = sum(float(v["synops"].mean()) for v in count_per_sample(net, res.encoder, res.spikes).values())
        med = {"torch": time_per_call(torch_policy(actor), obs, args.repeats),
               "numpy": time_per_call(engine.act, obs32, args.repeats),
               "c_ctypes": time_per_call(c_call, obs32, args.repeats),
               "c_alone": statistics.median(ns * 1e-9 for ns in c_alone_ns(net, chash, obs, args.repeats))}
        rows.append({"preset": preset, "us_per_action": {k: 1e6 * v for k, v in med.items()},
                     "c_alone_vs_torch": med["torch"] / med["c_alone"],
                     "c_ctypes_vs_torch": med["torch"] / med["c_ctypes"],
                     "synops_per_action": synops})
        lines.append(f"{preset:<8}{1e6 * med['torch']:>10.1f}{1e6 * med['numpy']:>10.1f}{1e6 * med['c_ctypes']:>13.1f}"
                     f"{1e6 * med['c_alone']:>12.1f}{med['torch'] / med['c_alone']:>17.1f}x{synops:>15.0f}")
    print_report("\n".join(lines), {"rows": rows, "repeats": args.repeats, "actions": args.actions}, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
