"""`lisan-export`: a trained actor checkpoint to a fixed-point netlist and integer ONNX (also C99, NIR), or float ONNX."""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path
from typing import Sequence

from . import HelpFormatter, OneLineErrorParser, add_version, count, examples, run_main, seed
from lisan_deploy.errors import LisanError


def load_observations(path: str | Path, obs_dim: int):
    """Calibration observations from a .npy file: a finite (N >= 1, obs_dim) array, else a one-line error."""
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise LisanError(f"{path} is a folder, not a .npy file" if path.is_dir()
                         else f"calibration observations not found: {path}")
    try:
        obs = np.load(path, allow_pickle=False)
    except (ValueError, EOFError, OSError):  # not .npy, truncated, or holding Python objects
        raise LisanError(f"{path}: not a numpy .npy array of observations") from None
    if not isinstance(obs, np.ndarray) or obs.dtype.kind not in "fiu":
        raise LisanError(f"{path}: expected a numeric .npy array (N, {obs_dim}), not {getattr(obs, 'dtype', type(obs))}")
    if obs.ndim != 2 or obs.shape[0] < 1 or obs.shape[1] != obs_dim:
        raise LisanError(f"{path}: expected observations of shape (N >= 1, {obs_dim}), found {list(obs.shape)}")
    if not np.isfinite(obs).all():
        raise LisanError(f"{path}: the observations contain NaN or infinite values")
    return obs.astype(np.float32)


def build_parser() -> argparse.ArgumentParser:
    p = OneLineErrorParser(
        prog="lisan-export",
        description="Convert a lisan-deploy actor checkpoint into a fixed-point spiking netlist (JSON) and an "
                    "integer ONNX model (--int8 or --bits N), or into a float ONNX model (no --int8/--bits). "
                    "A DAN actor (an MLP) exports to float ONNX only.",
        epilog=examples("lisan-export runs/lisan-hopper/best.pt --int8        # netlist + integer ONNX, 8-bit weights",
                        "lisan-export runs/lisan-hopper/best.pt --bits 4 --out-dir out",
                        "lisan-export runs/lisan-hopper/best.pt               # float ONNX of the float actor",
                        "lisan-export examples/hopper-dan/actor.pt            # a DAN (MLP) actor: float ONNX only",
                        "lisan-export runs/lisan-hopper/best.pt --int8 --force   # replace an earlier export"),
        formatter_class=HelpFormatter)
    add_version(p)
    p.add_argument("checkpoint", help="actor checkpoint written by lisan-train or lisan-import (.pt)")
    p.add_argument("--int8", action="store_true", help="export the fixed-point model with 8-bit weights")
    p.add_argument("--bits", type=count(2, 8), default=None,
                   help="export the fixed-point model with N-bit weights (2..8); a checkpoint of lisan-train "
                        "--fixed-point exports at its own width without it")
    p.add_argument("--out-dir", default=None, help="directory for the outputs (default: beside the checkpoint)")
    p.add_argument("--name", default=None, help="base name of the outputs (default: the checkpoint's stem)")
    p.add_argument("--no-onnx", action="store_true", help="write the netlist only, no integer ONNX model")
    p.add_argument("--nir", action="store_true",
                   help="also write the float actor's spiking layers as a NIR graph (<name>.nir; encoder and decoder "
                        "in its metadata; runs in Norse, and in snnTorch without lateral weights or soft reset: "
                        "exporters/nir_policy.py, docs/nir.md)")
    p.add_argument("--c", dest="c_code", action="store_true",
                   help="also write the integer actor as dependency-free C99 (<name>.intN.c and .h: const weights, "
                        "int32 state, no heap, no float between the quantized observation and action_int)")
    p.add_argument("--calibration-episodes", type=count(0), default=2,
                   help="episodes of the float actor in its environment whose observations calibrate the "
                        "spike and energy statistics (0: use --calibration-obs)")
    p.add_argument("--calibration-obs", default=None, help="a .npy file of observations (N, obs_dim) to calibrate on")
    p.add_argument("--seed", type=seed, default=0, help="seed of the first calibration episode")
    p.add_argument("--max-steps", type=count(1), default=1000, help="step cap of a calibration episode")
    p.add_argument("--force", action="store_true",
                   help="overwrite existing outputs (an existing file is never replaced without it)")
    p.add_argument("--quiet", action="store_true", help="print only the output paths")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.int8 and args.bits not in (None, 8):
        raise LisanError("--int8 means --bits 8; give one of them")
    bits = 8 if args.int8 else args.bits

    from lisan_deploy.atomic import write_bytes_atomic
    from lisan_deploy.netlist import save_netlist
    from lisan_deploy.runtime.engine import Engine
    from lisan_deploy.training.checkpoint import checkpoint_fixed_point, load_actor

    from lisan_deploy.rollout import rollout_observations

    from lisan_deploy.exporters.calibrate import spike_statistics
    from lisan_deploy.exporters.float_spec import mlp_spec_from_actor, spec_from_actor
    from lisan_deploy.exporters.netlist_export import build_netlist, file_sha256

    ckpt_path = Path(args.checkpoint)
    actor, ckpt = load_actor(ckpt_path)
    dan = actor.config.architecture == "dan"
    if dan and bits is not None:
        raise LisanError(f"{ckpt_path} is a DAN actor (an MLP, no spiking neurons): it has no integer spiking "
                         "netlist (--int8/--bits); lisan-export without them writes its float ONNX model")
    if dan and args.nir:
        raise LisanError(f"{ckpt_path} is a DAN actor (an MLP, no spiking neurons): NIR here carries spiking "
                         "layers (Affine -> CubaLIF); lisan-export without --nir writes its float ONNX model")
    # A fixed-point checkpoint is its integer actor: the width and exponents it was trained at, exactly.
    fixed = checkpoint_fixed_point(ckpt, ckpt_path)
    weight_shifts = None
    if fixed is not None:
        if bits is not None and bits != fixed.bits:
            raise LisanError(f"{ckpt_path} was fine-tuned at {fixed.bits} bits; --bits {bits} would export another "
                             f"actor (give --bits {fixed.bits}, or nothing)")
        bits, weight_shifts = fixed.bits, fixed.weight_shifts
    spec = mlp_spec_from_actor(actor) if dan else spec_from_actor(actor)
    out_dir = Path(args.out_dir) if args.out_dir else ckpt_path.parent
    stem = ckpt_path.stem if args.name is None else args.name
    if not stem or stem in (".", "..") or "/" in stem or os.sep in stem:
        raise LisanError(f"--name {stem!r}: give a plain file name, without folders (the folder is --out-dir)")
    if args.nir and fixed is not None:
        raise LisanError(f"{ckpt_path} is a fixed-point checkpoint (an integer actor): NIR carries float actors; "
                         "export its float source with --nir")
    nir_path, float_path = out_dir / f"{stem}.nir", out_dir / f"{stem}.float.onnx"
    outputs = [nir_path] if args.nir else []
    if bits is None:
        outputs.append(float_path)
    else:
        tag = f"int{bits}"
        # a name with other characters than these stays out of the #include
        header = f"{stem}.{tag}.h" if re.fullmatch(r"[A-Za-z0-9._-]+", stem) else f"lisan_actor.{tag}.h"
        net_path, onnx_path = out_dir / f"{stem}.{tag}.netlist.json", out_dir / f"{stem}.{tag}.onnx"
        c_paths = (out_dir / f"{stem}.{tag}.c", out_dir / header)
        outputs += [net_path, *([] if args.no_onnx else [onnx_path]), *(c_paths if args.c_code else ())]
    if not args.force:  # before the work: an existing output (a hand-edited netlist) is kept
        from lisan_deploy.atomic import refuse_existing

        for path in outputs:
            refuse_existing(path)
    written = []

    if args.nir:
        from lisan_deploy.exporters.nir_export import write_nir

        write_nir(actor, nir_path)
        written.append(nir_path)
    if bits is None:
        from lisan_deploy.exporters.onnx_float import build_float_onnx

        write_bytes_atomic(float_path, build_float_onnx(spec).SerializeToString())
        for p in (*written, float_path):
            print(p)
        return 0

    provenance = {"preset": spec.config.preset, "env_id": ckpt["env_id"], "checkpoint_sha256": file_sha256(ckpt_path),
                  "checkpoint": ckpt_path.name, "train_step": int(ckpt["step"])}
    if fixed is not None:
        provenance["fine_tuned"] = fixed.to_dict()
    netlist = build_netlist(spec, bits, provenance, weight_shifts)

    # Calibration: the trained actor's own rollouts unless observations are given: the float actor's, or
    # for a fixed-point checkpoint the integer actor's (the engine, which is its bit-true forward).
    engine = Engine(netlist)
    if args.calibration_obs:
        obs = load_observations(args.calibration_obs, netlist.obs_dim)
        source = f"file {Path(args.calibration_obs).name}"
    elif args.calibration_episodes > 0:
        from lisan_deploy.training.evaluate import torch_policy

        policy, who = (torch_policy(actor), "float-actor") if fixed is None else (engine.act, "integer-actor")
        obs = rollout_observations(policy, ckpt["env_id"], args.calibration_episodes, args.seed, args.max_steps)
        source = f"{args.calibration_episodes} {who} episodes of {ckpt['env_id']} from seed {args.seed}"
    else:
        raise LisanError("no calibration data: give --calibration-episodes N > 0 or --calibration-obs FILE")
    result = engine.run(obs)
    stats = spike_statistics(netlist, result, spec.config.hidden, source)
    from lisan_deploy.exporters.fidelity import open_loop_fidelity

    reference = actor
    if fixed is not None:  # the trained actor is the bit-true one: agreement must be exact
        from lisan_deploy.training.bit_true import BitTrueActor

        reference = BitTrueActor(actor, fixed)
    stats["fidelity_on_calibration"] = open_loop_fidelity(reference, engine, obs)
    netlist = netlist.with_meta(stats=stats)

    doc = save_netlist(netlist, net_path)
    written.append(net_path)
    if not args.no_onnx:
        from lisan_deploy.exporters.onnx_int import build_integer_onnx

        write_bytes_atomic(onnx_path, build_integer_onnx(netlist).SerializeToString())
        written.append(onnx_path)
    if args.c_code:
        from lisan_deploy.atomic import write_text_atomic
        from lisan_deploy.runtime.c_codegen import generate_c

        code = generate_c(netlist, doc["content_hash"], header)
        for path, text in zip(c_paths, (code.source, code.header)):
            write_text_atomic(path, text)
            written.append(path)
    if not args.quiet:
        print(summary_table(netlist, doc["content_hash"]))
    for path in written:
        print(path)
    return 0


def summary_table(netlist, content_hash: str) -> str:
    s = netlist.stats
    lines = [f"netlist {content_hash[:19]}  {netlist.provenance['preset']} on {netlist.provenance['env_id']}, "
             f"{netlist.weight_bits}-bit weights, T={netlist.timesteps}, calibrated on {s['calibration']['inferences']} "
             f"observations ({s['calibration']['source']})",
             f"{'stage':<18}{'neurons':>8}{'synapses':>10}{'bits':>6}{'spikes/inf':>12}{'SynOps/inf':>12}{'MACs/inf':>10}"]
    for r in s["stages"]:
        bits = netlist.weight_bits if r["synapses"] else ""
        lines.append(f"{r['stage']:<18}{r['neurons']:>8}{r['synapses']:>10}{bits:>6}{r['spikes_per_inference']:>12.1f}"
                     f"{r['synops_per_inference']:>12.1f}{r['macs_per_inference']:>10.0f}")
    t = s["totals_per_inference"]
    lines.append(f"{'total':<18}{'':>8}{'':>10}{'':>6}{'':>12}{t['synops']:>12.1f}{t['macs']:>10.0f}")
    for name, e in s["energy"].items():
        lines.append(f"energy [{name}]: SNN {e['snn_pj_per_inference'] / 1000:.2f} nJ/inference; dense ANN "
                     f"{s['ann']['macs_per_inference']} MACs: fp32 {e['ann_fp32_pj_per_inference'] / 1000:.2f} nJ, "
                     f"int8 {e['ann_int8_pj_per_inference'] / 1000:.2f} nJ")
    f = s.get("fidelity_on_calibration")
    if f:
        agree = ", ".join(f"{r['layer']} {100 * r['agreement']:.2f}%" for r in f["layers"])
        who = "the trained bit-true actor" if netlist.provenance.get("fine_tuned") else "the float actor"
        lines.append(f"spike agreement with {who}: {agree}; action error mean "
                     f"{f['action_error_mean']:.4f}, max {f['action_error_max']:.4f}")
    ok = "no intermediate can overflow int32" if netlist.bounds["ok"] else "OVERFLOW POSSIBLE"
    sat = ", ".join(netlist.bounds["saturating"]) or "none"
    lines.append(f"bound analysis: {ok}; stages that can saturate: {sat}")
    return "\n".join(lines)


def entry() -> int:
    return run_main("lisan-export", main)


if __name__ == "__main__":
    sys.exit(entry())
