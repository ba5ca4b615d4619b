"""Checkpoint -> netlist: quantize, analyse bounds, calibrate spike statistics, attach provenance."""

from __future__ import annotations

import hashlib
from pathlib import Path

from lisan_deploy import __version__
from lisan_deploy.errors import LisanError
from lisan_deploy.fixedpoint.bounds import analyze
from lisan_deploy.netlist import Netlist
from lisan_deploy.provenance import environment_versions

from .float_spec import FloatActorSpec
from .quantize import quantize_actor


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def build_netlist(spec: FloatActorSpec, bits: int, provenance: dict,
                  weight_shifts: tuple[int, ...] | None = None) -> Netlist:
    """`weight_shifts`: the exponents K of a fixed-point checkpoint (None: chosen by the bound analysis)."""
    obs, enc, layers, dec = quantize_actor(spec, bits, weight_shifts)
    bounds = analyze(obs, enc, layers, dec)
    if not bounds["ok"]:
        bad = [s["stage"] for s in bounds["stages"] if not s["ok"]]
        raise LisanError(f"bound analysis: {', '.join(bad)} can overflow int32; cannot export at {bits} bits")
    prov = dict(provenance, toolkit_version=__version__, versions=environment_versions())
    return Netlist(obs, enc, layers, dec, bits, provenance=prov, bounds=bounds)
