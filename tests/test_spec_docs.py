"""The specification as written reproduces the code: the content hash from docs/netlist.md's serialisation
rules (written here without json.dumps), the raster packing of docs/mcap-log.md, and the layout of encoder
and decoder populations of docs/fixed-point.md."""

import hashlib
import json
import math

import numpy as np

from lisan_deploy.netlist import content_hash


def float_text(x: float) -> str:
    """docs/netlist.md: shortest round-trip digits, positional when -4 <= e < 16, else d.ddde+XX."""
    assert math.isfinite(x)
    if x == 0:
        return "-0.0" if math.copysign(1, x) < 0 else "0.0"
    digits, e = None, None
    for precision in range(1, 18):  # the shortest that reads back
        s = f"{abs(x):.{precision - 1}e}"
        if float(s) == abs(x):
            mantissa, exp = s.split("e")
            digits, e = mantissa.replace(".", "").rstrip("0") or "0", int(exp)
            break
    sign = "-" if x < 0 else ""
    if -4 <= e < 16:
        if e >= 0:
            whole, frac = digits[:e + 1].ljust(e + 1, "0"), digits[e + 1:]
        else:
            whole, frac = "0", "0" * (-e - 1) + digits
        return f"{sign}{whole}.{frac or '0'}"
    mant = digits[0] + ("." + digits[1:] if len(digits) > 1 else "")
    return f"{sign}{mant}e{'+' if e > 0 else '-'}{abs(e):02d}"


def string_text(s: str) -> str:
    out = ['"']
    short = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\f": "\\f", "\n": "\\n", "\r": "\\r", "\t": "\\t"}
    for ch in s:
        if ch in short:
            out.append(short[ch])
        elif 0x20 <= ord(ch) <= 0x7E:
            out.append(ch)
        elif ord(ch) > 0xFFFF:
            v = ord(ch) - 0x10000
            out.append(f"\\u{0xD800 + (v >> 10):04x}\\u{0xDC00 + (v & 0x3FF):04x}")
        else:
            out.append(f"\\u{ord(ch):04x}")
    return "".join(out) + '"'


def canonical(v) -> str:
    if v is True:
        return "true"
    if v is False:
        return "false"
    if v is None:
        return "null"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return float_text(v)
    if isinstance(v, str):
        return string_text(v)
    if isinstance(v, list):
        return "[" + ",".join(canonical(x) for x in v) + "]"
    return "{" + ",".join(string_text(k) + ":" + canonical(v[k]) for k in sorted(v)) + "}"


def documented_hash(doc: dict) -> str:
    body = {k: v for k, v in doc.items() if k != "content_hash"}
    return "sha256:" + hashlib.sha256(canonical(body).encode("utf-8")).hexdigest()


def test_float_rule_matches_on_edge_cases():
    for x in (1.0, 0.1, 1e16, 1e15, 0.0001, 1e-05, 2.5e-07, -0.0, 123456.789, 1 / 3, 5e-324, 1.7976931348623157e308):
        assert float_text(x) == json.dumps(x), x


def test_the_documented_serialisation_gives_the_content_hash(tmp_path_factory):
    from _lisan_run_common import exported

    doc = json.loads(exported(tmp_path_factory).netlist.read_text())
    assert documented_hash(doc) == doc["content_hash"] == content_hash(doc)
    odd = dict(doc, provenance=dict(doc["provenance"], note='caf\u00e9 \U0001F600 "q" \\ /\n\x01\x7f', x=1e-7))
    assert documented_hash(odd) == content_hash(odd)


def test_raster_packing_is_flattened_lsb_first():
    from lisan_deploy.runtime.raster import pack_spikes

    rng = np.random.default_rng(0)
    raster = (rng.random((5, 13)) < 0.4).astype(np.uint8)  # N = 13: rows do not start on a byte boundary
    packed = pack_spikes(raster)
    assert len(packed) == math.ceil(5 * 13 / 8)
    flat = raster.ravel()
    for b in range(flat.size):
        assert (packed[b // 8] >> (b % 8)) & 1 == flat[b]
    assert all((packed[-1] >> i) & 1 == 0 for i in range(flat.size % 8 or 8, 8))


def test_population_layouts(tmp_path_factory):
    from _lisan_run_common import exported
    from lisan_deploy.netlist import load_netlist

    net = load_netlist(exported(tmp_path_factory).netlist)
    enc, dec = net.encoder, net.decoder
    q = np.zeros((1, net.obs_dim), np.int32)
    q[0, 2] = 3000  # one dimension moved: only its P_in fields, inputs 2*P_in .. 3*P_in - 1, change
    base, moved = enc.table_index(np.zeros_like(q)), enc.table_index(q)
    pop_in = enc.centers.shape[1]
    assert set(np.flatnonzero(base != moved)) <= set(range(2 * pop_in, 3 * pop_in))
    pop = dec.weights.shape[1]
    counts = np.zeros((1, net.act_dim * pop), np.int32)
    counts[0, 1 * pop:2 * pop] = 3  # action 1's neurons j*P + k
    p = dec.pre_activation(counts)
    assert np.array_equal(p[0] - dec.bias, [0, 3 * dec.weights[1].sum(), 0][:net.act_dim])
