"""The lisan-netlist: a JSON document that holds a whole fixed-point spiking actor.

docs/netlist.md describes the format; schemas/netlist.schema.json is its JSON Schema, checked on every
load together with the consistency of shapes and integer ranges. Arrays are base64 (arrays.py).
`content_hash` is the sha256 of the canonical JSON (sorted keys, no spaces) of the document without
that field: MCAP logs refer to a netlist by it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np

from .arrays import decode_array, encode_array
from .atomic import write_text_atomic
from .errors import LisanError
from .fixedpoint import GaussianEncoder, IntegerDecoder, IntegerLIF, ObservationQuantizer
from .fixedpoint.arith import symmetric_limit

FORMAT = "lisan-netlist"
VERSION = 1


@dataclass(frozen=True)
class Netlist:
    observation: ObservationQuantizer
    encoder: GaussianEncoder
    layers: tuple[IntegerLIF, ...]
    decoder: IntegerDecoder
    weight_bits: int
    provenance: dict = field(default_factory=dict)
    bounds: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_consistency(self)

    @property
    def obs_dim(self) -> int:
        return self.observation.dim

    @property
    def act_dim(self) -> int:
        return self.decoder.act_dim

    @property
    def timesteps(self) -> int:
        return self.encoder.timesteps

    def with_meta(self, **changes) -> "Netlist":
        return replace(self, **changes)

    # -- serialisation ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        o, e, d = self.observation, self.encoder, self.decoder
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "provenance": self.provenance,
            "fixed_point": {
                "weight_bits": self.weight_bits, "decay_bits": 12, "state_bits": 20, "action_frac_bits": 14,
                "division": "toward zero", "observation_rounding": "float32 multiply-add, round half to even",
            },
            "observation": {"gain": encode_array(o.gain), "offset": encode_array(o.offset),
                            "frac_bits": o.frac_bits, "q_max": o.q_max},
            "encoder": {"coding": e.coding, "timesteps": e.timesteps, "centers": encode_array(e.centers),
                        "inv_width": encode_array(e.inv_width), "index_shift": e.index_shift,
                        "table": encode_array(e.table), "table_frac_bits": e.table_frac_bits,
                        "stim_bits": e.stim_bits, "threshold": e.threshold},
            "layers": [_layer_to_dict(layer) for layer in self.layers],
            "decoder": {"weights": encode_array(d.weights), "bias": encode_array(d.bias),
                        "index_mult": encode_array(d.index_mult), "index_shift": d.index_shift,
                        "table": encode_array(d.table), "table_frac_bits": d.table_frac_bits,
                        "act_limit": d.act_limit, "scale": encode_array(d.scale)},
            "bounds": self.bounds,
            "stats": self.stats,
        }
        doc["content_hash"] = content_hash(doc)
        return doc

    @classmethod
    def from_dict(cls, doc: dict) -> "Netlist":
        validate_document(doc)
        o, e, d = doc["observation"], doc["encoder"], doc["decoder"]
        try:
            return cls(
                observation=ObservationQuantizer(_arr(o, "gain", "observation"), _arr(o, "offset", "observation"),
                                                 o["frac_bits"], o["q_max"]),
                encoder=GaussianEncoder(_arr(e, "centers", "encoder"), _arr(e, "inv_width", "encoder"),
                                        e["index_shift"], _arr(e, "table", "encoder"), e["table_frac_bits"],
                                        e["stim_bits"], e["threshold"], e["coding"], e["timesteps"]),
                layers=tuple(_layer_from_dict(layer) for layer in doc["layers"]),
                decoder=IntegerDecoder(_arr(d, "weights", "decoder"), _arr(d, "bias", "decoder"),
                                       _arr(d, "index_mult", "decoder"), d["index_shift"],
                                       _arr(d, "table", "decoder"), d["table_frac_bits"], float(d["act_limit"]),
                                       _arr(d, "scale", "decoder")),
                weight_bits=doc["fixed_point"]["weight_bits"],
                provenance=doc["provenance"], bounds=doc["bounds"], stats=doc["stats"],
            )
        except ValueError as exc:
            raise LisanError(f"inconsistent netlist: {exc}") from None


def _arr(d: dict, key: str, where: str) -> np.ndarray:
    if key not in d:  # the schema cannot require lateral.weights only where the topology is not "none"
        raise ValueError(f"{where}.{key}: missing")
    return decode_array(d[key], f"{where}.{key}")


def _layer_to_dict(layer: IntegerLIF) -> dict:
    lateral = {"topology": layer.lateral_topology, "k": layer.lateral_k}
    if layer.lateral_topology != "none":
        lateral["weights"] = encode_array(layer.lateral_weights)
    return {"name": layer.name, "neuron": "cuba-lif", "reset": layer.reset, "size": layer.size,
            "fan_in": layer.fan_in, "weights": encode_array(layer.weights), "bias": encode_array(layer.bias),
            "threshold": encode_array(layer.threshold), "current_decay": layer.current_decay,
            "voltage_decay": layer.voltage_decay, "input_shift": layer.input_shift,
            "weight_shift": layer.weight_shift,
            "reset_decrement": encode_array(layer.reset_decrement) if layer.reset == "soft" else None,
            "scale": encode_array(layer.scale), "lateral": lateral, "exact_dtype": layer.exact_dtype}


def _layer_from_dict(d: dict) -> IntegerLIF:
    where = f"layer {d['name']}"
    lat = d["lateral"]
    layer = IntegerLIF(
        name=d["name"], weights=_arr(d, "weights", where), bias=_arr(d, "bias", where),
        threshold=_arr(d, "threshold", where), current_decay=d["current_decay"], voltage_decay=d["voltage_decay"],
        reset=d["reset"], scale=_arr(d, "scale", where), input_shift=d["input_shift"],
        weight_shift=d["weight_shift"],
        reset_decrement=_arr(d, "reset_decrement", where) if d["reset"] == "soft" else None,
        lateral_topology=lat["topology"], lateral_k=lat["k"],
        lateral_weights=_arr(lat, "weights", where + " lateral") if lat["topology"] != "none" else None,
        exact_dtype=d["exact_dtype"],
    )
    if (layer.size, layer.fan_in) != (d["size"], d["fan_in"]):
        raise ValueError(f"{where}: declares size {d['size']} and fan_in {d['fan_in']} but its weights are "
                         f"{layer.size} x {layer.fan_in}")
    return layer


def check_consistency(n: Netlist) -> None:
    """Shapes chain from observation to action; integers lie within their declared widths."""
    if not n.layers:
        raise ValueError("a netlist needs at least one spiking layer")
    if not 2 <= n.weight_bits <= 8:
        raise ValueError(f"weight_bits {n.weight_bits} outside 2..8")
    if n.encoder.centers.shape[0] != n.observation.dim:
        raise ValueError(f"encoder has {n.encoder.centers.shape[0]} observation dimensions, observation {n.observation.dim}")
    fan_in = n.encoder.size
    limit = symmetric_limit(n.weight_bits)
    for layer in n.layers:
        if layer.fan_in != fan_in:
            raise ValueError(f"layer {layer.name} takes {layer.fan_in} inputs but receives {fan_in}")
        for what, w in (("weights", layer.weights), ("lateral weights", layer.lateral_weights)):
            if w is not None and np.any(np.abs(w.astype(np.int32)) > limit):
                raise ValueError(f"layer {layer.name}: {what} exceed {n.weight_bits}-bit range +-{limit}")
        fan_in = layer.size
    if n.decoder.weights.size != fan_in:
        raise ValueError(f"decoder reads {n.decoder.weights.size} neurons but the last layer has {fan_in}")
    if np.any(np.abs(n.decoder.weights) > limit):
        raise ValueError(f"decoder weights exceed {n.weight_bits}-bit range +-{limit}")


def content_hash(doc: dict) -> str:
    body = {k: v for k, v in doc.items() if k != "content_hash"}
    canonical = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(canonical.encode("utf-8")).hexdigest()


@lru_cache(maxsize=1)
def schema() -> dict:
    return json.loads(resources.files("lisan_deploy").joinpath("schemas/netlist.schema.json").read_text())


def validate_document(doc) -> None:
    """JSON Schema, then version; raises LisanError naming the first problem."""
    import jsonschema

    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise LisanError("not a lisan-netlist document (no \"format\": \"lisan-netlist\")")
    if doc.get("version") != VERSION:
        raise LisanError(f"netlist version {doc.get('version')!r} is not supported (this toolkit reads {VERSION})")
    error = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(schema()).iter_errors(doc))
    if error is not None:
        where = "/".join(str(p) for p in error.absolute_path) or "(top level)"
        raise LisanError(f"netlist fails its schema at {where}: {error.message[:160]}")


def save_netlist(netlist: Netlist, path: str | Path) -> dict:
    doc = netlist.to_dict()
    write_text_atomic(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return doc


def _parse(path: Path, raw: bytes) -> dict:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LisanError(f"{path}: not a JSON document ({exc})") from None


def load_netlist_document(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise LisanError(f"netlist not found: {path}")
    return _parse(path, path.read_bytes())


def read_netlist(path: str | Path) -> tuple[Netlist, str, bytes]:
    """Read a netlist file once: (netlist, its content hash, the file's bytes), every check applied."""
    path = Path(path)
    if not path.is_file():
        raise LisanError(f"netlist not found: {path}")
    raw = path.read_bytes()
    doc = _parse(path, raw)
    try:
        netlist = Netlist.from_dict(doc)
    except LisanError as exc:
        raise LisanError(f"{path}: {exc}") from None
    if doc.get("content_hash") != content_hash(doc):
        raise LisanError(f"{path}: content hash does not match the document (edited or damaged)")
    return netlist, doc["content_hash"], raw


def load_netlist(path: str | Path) -> Netlist:
    return read_netlist(path)[0]
