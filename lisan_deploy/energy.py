"""Energy models as data, and energy estimates from operation counts.

Each model prices the operations counted in synops.py in picojoules and cites where its constants
come from. The default, `horowitz45-int`, prices the fixed-point chip as it computes: a SynOp is an
int32 add (the 20-bit state is held in 32-bit adders), a neuron update is its two decay multiplies
(int32) and four adds, a graded-input or decoder MAC an int32 multiply plus add. `literature-fp32`
prices a SynOp as an fp32 add and ignores neuron updates, as much of the SNN literature does, so
that figures can be compared with papers. The dense ANN is priced with fp32 MACs (4.6 pJ = 3.7 mult
+ 0.9 add) and, for the fair comparison against an integer chip, with int8 MACs (0.23 pJ).
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import LisanError

HOROWITZ = ("M. Horowitz, 'Computing's energy problem (and what we can do about it)', ISSCC 2014, "
            "45 nm figures: int8 add 0.03 pJ, int8 mult 0.2, int32 add 0.1, int32 mult 3.1, fp32 add 0.9, "
            "fp32 mult 3.7")

ENERGY_MODELS: dict[str, dict] = {
    "horowitz45-int": {
        "name": "horowitz45-int",
        "citation": HOROWITZ,
        "synop_pj": 0.1,                      # int32 add
        "neuron_update_pj": 2 * 3.1 + 4 * 0.1,  # two int32 decay multiplies, four int32 adds
        "encoder_update_pj": 2 * 0.1,         # integrate-and-fire input neuron: accumulate, subtract
        "mac_pj": 3.1 + 0.1,                  # int32 multiply + add
        "ann_fp32_mac_pj": 3.7 + 0.9,
        "ann_int8_mac_pj": 0.2 + 0.03,
        "assumptions": [
            "45 nm CMOS arithmetic only: no memory access, no interconnect, no leakage",
            "a SynOp is one int32 add; neuron state is 20-bit, priced as int32",
            "a neuron update is two int32 multiplies (current and voltage decay) and four int32 adds",
            "an encoder neuron update is two int32 adds (integrate, subtract on spike); its table lookup is free",
            "the ANN has the DAN shape (observation, hidden layers, action) and no activation cost",
        ],
    },
    "literature-fp32": {
        "name": "literature-fp32",
        "citation": HOROWITZ + "; SynOp priced as one fp32 add (0.9 pJ) as is common in SNN papers",
        "synop_pj": 0.9,
        "neuron_update_pj": 0.0,
        "encoder_update_pj": 0.0,
        "mac_pj": 4.6,
        "ann_fp32_mac_pj": 4.6,
        "ann_int8_mac_pj": 0.23,
        "assumptions": [
            "a SynOp is one fp32 add; neuron updates are not counted (as in much of the literature)",
            "the ANN has the DAN shape and is priced at 4.6 pJ per fp32 MAC",
        ],
    },
}
REQUIRED = ("synop_pj", "neuron_update_pj", "mac_pj", "ann_fp32_mac_pj", "ann_int8_mac_pj")


def load_energy_model(name_or_path: str) -> dict:
    """A named model, or a JSON file with the same keys (validated: numbers >= 0, a citation)."""
    if name_or_path in ENERGY_MODELS:
        return ENERGY_MODELS[name_or_path]
    path, names = Path(name_or_path), ", ".join(ENERGY_MODELS)
    if path.is_dir():
        raise LisanError(f"energy model {path} is a folder: give a JSON file or one of {names}")
    if not path.is_file():
        if path.suffix or len(path.parts) > 1:  # meant as a file
            raise LisanError(f"energy model file not found: {path} (or name one of {names})")
        raise LisanError(f"unknown energy model {name_or_path!r}: use {names} or a JSON file")
    try:
        model = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise LisanError(f"{path}: not JSON ({exc})") from None
    if not isinstance(model, dict):
        raise LisanError(f"{path}: an energy model is a JSON object")
    for key in (*REQUIRED, "encoder_update_pj"):
        if key == "encoder_update_pj" and key not in model:
            continue
        value = model.get(key)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value < 0:
            raise LisanError(f"{path}: energy model needs {key!r} as a number >= 0 (picojoules)")
    if not isinstance(model.get("citation"), str) or not model["citation"].strip():
        raise LisanError(f"{path}: energy model needs a 'citation' saying where its constants come from")
    model.setdefault("name", path.stem)
    model.setdefault("assumptions", [])
    return model


def stage_energy_pj(counts: dict, model: dict, stage: str = "") -> float:
    """Energy of one stage's counts (means per inference) under `model`, in pJ.

    The encoder's neurons are integrate-and-fire accumulators, priced by `encoder_update_pj`
    (optional in a user model, default 0); every other neuron update by `neuron_update_pj`.
    """
    update = model.get("encoder_update_pj", 0.0) if stage == "encoder" else model["neuron_update_pj"]
    return (counts["synops"] * model["synop_pj"] + counts["macs"] * model["mac_pj"]
            + counts["neuron_updates"] * update)
