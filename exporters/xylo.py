"""An actor checkpoint for the xylo target: the netlist of profile xylo-v2 and the xylosim configuration.

`export_xylo(actor, ckpt, ckpt_path, opts)` (export_checkpoint with `target` xylo) maps the float actor
onto Xylo Audio 2 (lisan_deploy/fixedpoint/xylo_map.py: refused in one line naming the limit where it
does not fit), calibrates its statistics on the numpy engine of the xylo-v2 profile, and writes

    <name>.xylo.netlist.json   the netlist (lisan-run --backend numpy or xylosim runs it)
    <name>.xylo.json           the integer matrices and parameters of xylosim's layer (Rockpool's
                               XyloSim.from_specification arguments; runtime/xylo_backend.py)

A checkpoint fine-tuned bit-true for the xylo target (`fixed_point` of target xylo) maps at its own
width and stage shifts, so the netlist is the integer actor it trained (its calibration fidelity
against that actor, training/bit_true_xylo.py, is exact; the float actor's is kept beside it); one
fine-tuned for lisan-int32 is refused. Nothing is written before the mapping succeeded, and no existing
file is replaced without `force`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lisan_deploy.atomic import refuse_existing, write_text_atomic
from lisan_deploy.errors import LisanError


def xylo_output_paths(ckpt_path: Path, opts) -> tuple[Path, Path]:
    out_dir = Path(opts.out_dir) if opts.out_dir else ckpt_path.parent
    stem = ckpt_path.stem if opts.name is None else opts.name
    if not stem or stem in (".", "..") or "/" in stem or "\\" in stem:
        raise LisanError(f"output name {stem!r}: give a plain file name, without folders")
    return out_dir / f"{stem}.xylo.netlist.json", out_dir / f"{stem}.xylo.json"


def xylo_fidelity(actor, engine, obs: np.ndarray) -> dict:
    """Spike agreement of each block with its float layer (block k's steps k-1 .. k-1+T against the
    float layer's T, a spike count above 0 as a spike on both sides, as lisan-verify reads a log's spike
    bits) and the action error, on the same observations."""
    import torch

    with torch.no_grad():
        ref = actor.trace(torch.as_tensor(obs, dtype=torch.float32))
    res = engine.run(obs)
    T = engine.netlist.timesteps
    layers = []
    for k, (block, s_int, s_float) in enumerate(zip(engine.netlist.layers, res.spikes, ref["spikes"])):
        counts_int, counts_float = s_int[k:k + T], s_float.numpy()
        layers.append({"layer": block.name, "agreement": float(((counts_int > 0) == (counts_float > 0)).mean()),
                       "rate_int": float(counts_int.mean()), "rate_float": float(counts_float.mean())})
    err = np.abs(res.action - ref["action"].numpy())
    return {"layers": layers, "action_error_mean": float(err.mean()), "action_error_max": float(err.max()),
            "observations": int(obs.shape[0])}


def _xylo_width(ckpt_path: Path, opts, fixed) -> tuple[int, tuple[int, int, int] | None]:
    """The weight width and stage shifts to map at: a checkpoint fine-tuned bit-true for the xylo target
    at its own (the integer actor it trained, exactly), any other at the width asked (default 8)."""
    from lisan_deploy.fixedpoint.profile import Target

    if fixed is None:
        return opts.bits or 8, None
    if fixed.target is not Target.XYLO:
        raise LisanError(f"{ckpt_path} was fine-tuned bit-true for the lisan-int32 profile: its integers are not "
                         "Xylo's; export the float actor it was fine-tuned from for the xylo target")
    if opts.bits is not None and opts.bits != fixed.bits:
        raise LisanError(f"{ckpt_path} was fine-tuned for Xylo at {fixed.bits} bits; mapping it at {opts.bits} bits "
                         f"would export another actor (export it at its own width, {fixed.bits})")
    return fixed.bits, fixed.weight_shifts


def export_xylo(actor, ckpt: dict, ckpt_path: Path, opts, fixed) -> "object":
    """See the module docstring; returns an ExportResult."""
    from lisan_deploy.netlist import build_xylo_netlist, save_netlist
    from lisan_deploy.provenance import file_sha256
    from lisan_deploy.runtime.engine import Engine
    from lisan_deploy.runtime.xylo_backend import specification_json, xylo_specification

    from . import spec_from_actor
    from .calibrate import spike_statistics
    from .export import ExportResult, calibration_observations

    bits, shifts = _xylo_width(ckpt_path, opts, fixed)
    netlist_path, config_path = xylo_output_paths(ckpt_path, opts)
    if not opts.force:
        for path in (netlist_path, config_path):
            refuse_existing(path)
    spec = spec_from_actor(actor)
    provenance = {"preset": spec.config.preset, "env_id": ckpt["env_id"], "checkpoint_sha256": file_sha256(ckpt_path),
                  "checkpoint": ckpt_path.name, "train_step": int(ckpt["step"]), "target": "Xylo Audio 2",
                  "neuron_model": spec.config.neuron_model.value}
    if fixed is not None:
        provenance["fine_tuned"] = fixed.to_dict()
    netlist = build_xylo_netlist(spec, bits, provenance, shifts=shifts)
    engine = Engine(netlist)
    obs, source = calibration_observations(opts, actor, engine, fixed, ckpt["env_id"])
    stats = spike_statistics(netlist, engine.run(obs), spec.config.hidden, source)
    stats["fidelity_on_calibration"] = xylo_fidelity(actor, engine, obs)
    if fixed is not None:  # the trained actor is the bit-true one: agreement must be exact
        from lisan_deploy.training.bit_true import BitTrueActor

        from .fidelity import open_loop_fidelity

        stats["fidelity_to_float_on_calibration"] = stats["fidelity_on_calibration"]
        stats["fidelity_on_calibration"] = open_loop_fidelity(BitTrueActor(actor, fixed), engine, obs)
    netlist = netlist.with_meta(stats=stats)
    doc = save_netlist(netlist, netlist_path)
    config = dict(specification_json(xylo_specification(netlist)), netlist_content_hash=doc["content_hash"],
                  simulator="xylosim 0.1.3 (xylosim.v2.XyloLayer)")
    write_text_atomic(config_path, json.dumps(config) + "\n")
    return ExportResult(written=[netlist_path, config_path], netlist=netlist, content_hash=doc["content_hash"])


def xylo_summary(netlist, content_hash: str) -> str:
    """The export's table for a xylo-v2 netlist: the blocks on the reservoir, the shifts, the agreement."""
    from lisan_deploy.fixedpoint.xylo import stage_shifts

    s = netlist.stats
    lines = [f"netlist {content_hash[:19]}  {netlist.provenance['preset']} on {netlist.provenance['env_id']}, "
             f"profile xylo-v2 (Xylo Audio 2), int8 weights, T={netlist.timesteps} + "
             f"{len(netlist.layers) - 1} step(s) of delay, calibrated on {s['calibration']['inferences']} observations",
             f"{'block':<12}{'role':>8}{'neurons':>8}{'inputs':>8}{'spikes/inf':>12}{'SynOps/inf':>12}"]
    by_stage = {r["stage"]: r for r in s["stages"]}
    for b in netlist.layers:
        r = by_stage.get(b.name, {})
        lines.append(f"{b.name:<12}{'readout' if b.readout else 'hidden':>8}{b.size:>8}{b.fan_in:>8}"
                     f"{r.get('spikes_per_inference', 0):>12.1f}{r.get('synops_per_inference', 0):>12.1f}")
    lines.append("weight shifts: " + ", ".join(f"{k} {v}" for k, v in stage_shifts(netlist.layers).items()))
    f = s.get("fidelity_on_calibration")
    if f:
        agree = ", ".join(f"{r['layer']} {100 * r['agreement']:.2f}%" for r in f["layers"])
        whom = "the trained integer actor" if "fine_tuned" in netlist.provenance else "the float actor"
        lines.append(f"spike agreement with {whom}: {agree}; action error mean "
                     f"{f['action_error_mean']:.4f}, max {f['action_error_max']:.4f}")
    if netlist.provenance.get("neuron_model", "paper") == "paper":
        lines.append("the float actor has the paper's neurons: on Xylo the bias enters the voltage and the lateral "
                     "term a decaying current, so the agreement measures that change as well as rounding (train with "
                     "neuron_model xylo: docs/xylo.md)")
    sat = ", ".join(netlist.bounds.get("saturating", [])) or "none"
    lines.append(f"16-bit state, saturating by design; blocks whose current can reach saturation: {sat}")
    return "\n".join(lines)
