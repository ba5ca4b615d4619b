"""The lisan-netlist document: round trip, schema, every kind of invalid document, hash, atomic save."""

import base64
import copy
import json
import os
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch

from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.arrays import decode_array, encode_array
from lisan_deploy.config import preset_config
from lisan_deploy.errors import LisanError
from lisan_deploy.netlist import (Netlist, build_netlist, content_hash, load_netlist, save_netlist, schema,
                                  validate_document)
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.actor import build_actor


def make_netlist(preset="lisan", bits=8, **kw):
    torch.manual_seed(0)
    cfg = preset_config(preset, obs_dim=4, act_dim=2, hidden=(12, 10), **kw)
    actor = build_actor(cfg)
    actor.obs_norm.update(np.random.default_rng(0).normal(1, 2, (50, 4)))
    return build_netlist(spec_from_actor(actor), bits, {"preset": preset, "env_id": "Hopper-v5"})


@pytest.fixture(scope="module")
def netlist():
    return make_netlist()


@pytest.fixture
def doc(netlist):
    return copy.deepcopy(netlist.to_dict())


def rehash(doc):
    doc["content_hash"] = content_hash(doc)
    return doc


def assert_same_arrays(a, b):
    assert a.dtype == b.dtype and a.shape == b.shape
    np.testing.assert_array_equal(a, b)


def assert_same_netlist(a: Netlist, b: Netlist):
    for f in ("gain", "offset"):
        assert_same_arrays(getattr(a.observation, f), getattr(b.observation, f))
    assert (a.observation.frac_bits, a.observation.q_max) == (b.observation.frac_bits, b.observation.q_max)
    for f in ("centers", "inv_width", "table"):
        assert_same_arrays(getattr(a.encoder, f), getattr(b.encoder, f))
    for f in ("index_shift", "table_frac_bits", "stim_bits", "threshold", "coding", "timesteps"):
        assert getattr(a.encoder, f) == getattr(b.encoder, f)
    assert len(a.layers) == len(b.layers)
    for la, lb in zip(a.layers, b.layers):
        for f in ("weights", "bias", "threshold", "scale"):
            assert_same_arrays(getattr(la, f), getattr(lb, f))
        for f in ("reset_decrement", "lateral_weights"):
            x, y = getattr(la, f), getattr(lb, f)
            assert (x is None) == (y is None)
            if x is not None:
                assert_same_arrays(x, y)
        for f in ("name", "current_decay", "voltage_decay", "reset", "input_shift", "weight_shift",
                  "lateral_topology", "lateral_k", "exact_dtype"):
            assert getattr(la, f) == getattr(lb, f)
    for f in ("weights", "bias", "index_mult", "table", "scale"):
        assert_same_arrays(getattr(a.decoder, f), getattr(b.decoder, f))
    for f in ("index_shift", "table_frac_bits", "act_limit"):
        assert getattr(a.decoder, f) == getattr(b.decoder, f)
    assert a.weight_bits == b.weight_bits
    assert (a.provenance, a.bounds, a.stats) == (b.provenance, b.bounds, b.stats)


# -- arrays ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("dtype", ["int8", "uint8", "int16", "int32", "int64", "float32", "float64"])
def test_array_encoding_round_trip(dtype):
    a = (np.arange(24).reshape(2, 3, 4) - 11).astype(dtype)
    d = encode_array(a)
    assert d["shape"] == [2, 3, 4] and d["dtype"] == dtype
    assert base64.b64decode(d["data"]) == a.astype(np.dtype(dtype).newbyteorder("<")).tobytes()
    assert_same_arrays(decode_array(d), a)
    assert_same_arrays(decode_array(encode_array(np.zeros((0, 5), dtype))), np.zeros((0, 5), dtype))


# -- round trip and schema ------------------------------------------------------------------------
@pytest.mark.parametrize("preset,bits,kw", [("lisan", 8, {}), ("popsan", 4, {}), ("popsan-sr", 8, {"coding": "pop"}),
                                            ("lisan", 6, {"lateral": "band", "lateral_k": 4})])
def test_round_trip(tmp_path, preset, bits, kw):
    net = make_netlist(preset, bits, **kw)
    doc = net.to_dict()
    back = Netlist.from_dict(json.loads(json.dumps(doc)))
    assert_same_netlist(net, back)
    assert back.to_dict() == doc
    saved = save_netlist(net, tmp_path / "n.json")
    assert saved == doc
    loaded = load_netlist(tmp_path / "n.json")
    assert_same_netlist(net, loaded)
    obs = np.random.default_rng(0).normal(0, 3, (64, 4)).astype(np.float32)
    a, b = Engine(net).run(obs, record=True), Engine(str(tmp_path / "n.json")).run(obs, record=True)
    np.testing.assert_array_equal(a.action, b.action)
    for x, y in zip(a.volts, b.volts):
        np.testing.assert_array_equal(x, y)


def test_schema_accepts_a_valid_document(doc):
    errors = list(jsonschema.Draft202012Validator(schema()).iter_errors(doc))
    assert errors == []
    validate_document(doc)
    assert doc["content_hash"].startswith("sha256:") and len(doc["content_hash"]) == 7 + 64
    assert doc["fixed_point"]["weight_bits"] == 8 and doc["provenance"]["env_id"] == "Hopper-v5"


def test_content_hash_is_sha256_of_canonical_json(doc):
    import hashlib

    body = {k: v for k, v in doc.items() if k != "content_hash"}
    canon = json.dumps(body, sort_keys=True, separators=(",", ":")).encode()
    assert doc["content_hash"] == "sha256:" + hashlib.sha256(canon).hexdigest()


# -- invalid documents ----------------------------------------------------------------------------
def set_array(holder, key, array):
    holder[key] = encode_array(array)


def _edit_fan_in(d):
    d["layers"][1]["fan_in"] += 1


def _edit_size(d):
    d["layers"][0]["size"] = 99


def _edit_layer_shape(d):
    w = decode_array(d["layers"][1]["weights"])
    set_array(d["layers"][1], "weights", np.zeros((w.shape[0], w.shape[1] + 1), np.int8))
    d["layers"][1]["fan_in"] += 1


def _edit_decoder_shape(d):
    w = decode_array(d["decoder"]["weights"])
    set_array(d["decoder"], "weights", np.zeros((w.shape[0], w.shape[1] - 1), np.int32))


def clip_to_4_bits(d, first_weight):
    """Declare 4-bit weights and clip every weight to +-7, then set layer 0's first weight."""
    d["fixed_point"]["weight_bits"] = 4
    holders = [(layer, "weights") for layer in d["layers"]] + [(d["decoder"], "weights")]
    holders += [(layer["lateral"], "weights") for layer in d["layers"] if "weights" in layer["lateral"]]
    for holder, key in holders:
        set_array(holder, key, np.clip(decode_array(holder[key]), -7, 7))
    w = decode_array(d["layers"][0]["weights"]).copy()
    w[0, 0] = first_weight
    set_array(d["layers"][0], "weights", w)


def _edit_weight_range(d):
    clip_to_4_bits(d, 8)  # beyond 4 bits (+-7)


def _edit_lateral_range(d):
    clip_to_4_bits(d, 7)
    lat = decode_array(d["layers"][0]["lateral"]["weights"]).copy()
    lat[0, 1] = -8
    set_array(d["layers"][0]["lateral"], "weights", lat)


def _edit_decoder_range(d):
    clip_to_4_bits(d, 7)
    w = decode_array(d["decoder"]["weights"]).copy()
    w[1, 3] = 9
    set_array(d["decoder"], "weights", w)


INVALID = {
    "wrong format": (lambda d: d.update(format="onnx"), "not a lisan-netlist"),
    "no format": (lambda d: d.pop("format"), "not a lisan-netlist"),
    "wrong version": (lambda d: d.update(version=2), "version 2"),
    "missing top-level field": (lambda d: d.pop("decoder"), "schema"),
    "missing layer field": (lambda d: d["layers"][0].pop("threshold"), "schema"),
    "missing array data": (lambda d: d["encoder"]["table"].pop("data"), "schema"),
    "extra field": (lambda d: d["observation"].update(extra=1), "schema"),
    "wrong dtype": (lambda d: d["layers"][0]["weights"].update(dtype="int32"), "schema"),
    "unknown dtype": (lambda d: d["decoder"]["bias"].update(dtype="complex64"), "schema"),
    "wrong neuron": (lambda d: d["layers"][0].update(neuron="izhikevich"), "schema"),
    "decay out of range": (lambda d: d["layers"][0].update(current_decay=5000), "schema"),
    "weight_bits out of range": (lambda d: d["fixed_point"].update(weight_bits=9), "schema"),
    "bad base64": (lambda d: d["layers"][0]["bias"].update(data="!!not base64!!"), "malformed array"),
    "shape/data mismatch": (lambda d: d["layers"][0]["bias"].update(shape=[13]), "bytes of data"),
    "lateral weights missing": (lambda d: d["layers"][0]["lateral"].pop("weights"), "missing"),
    "declared fan_in mismatch": (_edit_fan_in, "fan_in"),
    "declared size mismatch": (_edit_size, "size 99"),
    "layer fan_in mismatch": (_edit_layer_shape, "inputs but receives"),
    "decoder shape mismatch": (_edit_decoder_shape, "decoder reads"),
    "weight beyond weight_bits": (_edit_weight_range, "hidden1: weights exceed 4-bit range"),
    "lateral weight beyond weight_bits": (_edit_lateral_range, "lateral weights exceed 4-bit range"),
    "decoder weight beyond weight_bits": (_edit_decoder_range, "decoder weights exceed 4-bit range"),
    "negative threshold": (lambda d: set_array(d["layers"][2], "threshold",
                                               -np.ones(decode_array(d["layers"][2]["threshold"]).shape, np.int32)),
                           "thresholds must be positive"),
    "not an object": (lambda d: d.clear(), "not a lisan-netlist"),
}


@pytest.mark.parametrize("case", list(INVALID))
def test_invalid_document_is_refused(doc, tmp_path, case):
    edit, message = INVALID[case]
    edit(doc)
    with pytest.raises(LisanError, match=message):
        Netlist.from_dict(doc)
    # the same through a file (hash recomputed, so that the document itself is what fails)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(rehash(doc) if doc else doc))
    with pytest.raises(LisanError, match=message) as info:
        load_netlist(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_weight_range_edit_is_otherwise_valid(doc):
    """The 4-bit edits above fail only because of their one weight beyond +-7: at 7 the document loads."""
    clip_to_4_bits(doc, 7)
    net = Netlist.from_dict(doc)
    assert net.weight_bits == 4 and net.layers[0].weights[0, 0] == 7


def test_non_json_and_missing_files(tmp_path):
    with pytest.raises(LisanError, match="not found"):
        load_netlist(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\x00\xff{ not json")
    with pytest.raises(LisanError, match="not a JSON document"):
        load_netlist(bad)
    bad.write_text("[1, 2, 3]")
    with pytest.raises(LisanError, match="not a lisan-netlist"):
        load_netlist(bad)


def test_edited_file_fails_its_content_hash(netlist, tmp_path):
    path = tmp_path / "n.json"
    save_netlist(netlist, path)
    load_netlist(path)
    doc = json.loads(path.read_text())
    doc["provenance"]["env_id"] = "Walker2d-v5"  # still a valid document, but not the one hashed
    path.write_text(json.dumps(doc))
    with pytest.raises(LisanError, match="content hash"):
        load_netlist(path)
    doc = json.loads(path.read_text())
    b = decode_array(doc["layers"][0]["bias"]).copy()
    b[0] += 1
    doc["provenance"]["env_id"] = "Hopper-v5"
    set_array(doc["layers"][0], "bias", b)
    path.write_text(json.dumps(doc))
    with pytest.raises(LisanError, match="content hash"):
        load_netlist(path)
    path.write_text(json.dumps(rehash(doc)))  # re-hashed: accepted, with the edit
    assert load_netlist(path).layers[0].bias[0] == b[0]


# -- atomic save ----------------------------------------------------------------------------------
def test_save_leaves_no_temporary_file(netlist, tmp_path):
    path = tmp_path / "out" / "n.json"
    save_netlist(netlist, path)
    save_netlist(netlist, path)  # overwrite
    assert os.listdir(path.parent) == ["n.json"]
    assert json.loads(path.read_text())["content_hash"] == netlist.to_dict()["content_hash"]


def test_failed_write_keeps_the_old_file(netlist, tmp_path, monkeypatch):
    path = tmp_path / "n.json"
    save_netlist(netlist, path)
    old = path.read_bytes()
    other = make_netlist("popsan", 4)

    real_write = Path.write_bytes

    def half_then_fail(self, data):
        real_write(self, data[: len(data) // 2])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", half_then_fail)
    with pytest.raises(OSError):
        save_netlist(other, path)
    monkeypatch.undo()
    assert path.read_bytes() == old
    assert os.listdir(tmp_path) == ["n.json"]
    load_netlist(path)


def test_failed_serialisation_keeps_the_old_file(netlist, tmp_path, monkeypatch):
    path = tmp_path / "n.json"
    save_netlist(netlist, path)
    old = path.read_bytes()
    import lisan_deploy.netlist as nl

    def boom(*a, **k):
        raise ValueError("Out of range float values are not JSON compliant")

    monkeypatch.setattr(nl.json, "dumps", boom)
    with pytest.raises(ValueError):
        save_netlist(make_netlist("popsan", 4), path)
    monkeypatch.undo()
    assert path.read_bytes() == old and os.listdir(tmp_path) == ["n.json"]


def test_the_schema_names_what_the_code_names():
    """Resets, deployable codings, topologies, exact dtypes and the weight width are defined once in
    code; the JSON Schema lists the same."""
    import json
    from importlib import resources

    from lisan_deploy.fixedpoint.arith import MAX_WEIGHT_BITS, MIN_WEIGHT_BITS
    from lisan_deploy.fixedpoint.encoder import Coding
    from lisan_deploy.fixedpoint.lif import ExactDtype, LateralTopology
    from lisan_deploy.fixedpoint.reset import Reset

    schema = json.loads(resources.files("lisan_deploy").joinpath("schemas/netlist.schema.json").read_text())
    text = json.dumps(schema)
    deployable = [c.value for c in Coding if c.deploys]
    assert f'"reset": {{"enum": {json.dumps(list(Reset.values()))}}}' in text
    assert f'"coding": {{"enum": {json.dumps(deployable)}}}' in text
    assert f'"topology": {{"enum": {json.dumps(list(LateralTopology.values()))}}}' in text
    assert f'"exact_dtype": {{"enum": {json.dumps(list(ExactDtype.values()))}}}' in text
    width = {"type": "integer", "minimum": MIN_WEIGHT_BITS, "maximum": MAX_WEIGHT_BITS}
    assert f'"weight_bits": {json.dumps(width)}' in text and f'"bits": {json.dumps(width)}' in text
