"""Arrays inside JSON documents: {"dtype": "int8", "shape": [256, 170], "data": "<base64>"}.

`data` is the base64 of the array's bytes in C order, little-endian. Only the dtypes below are used.
"""

from __future__ import annotations

import base64

import numpy as np

DTYPES = ("int8", "uint8", "int16", "int32", "int64", "float32", "float64")


def encode_array(a: np.ndarray) -> dict:
    a = np.asarray(a)
    if a.dtype.name not in DTYPES:
        raise ValueError(f"unsupported array dtype {a.dtype}")
    data = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder("<")).tobytes()
    return {"dtype": a.dtype.name, "shape": list(a.shape), "data": base64.b64encode(data).decode("ascii")}


def decode_array(d: dict, where: str = "array") -> np.ndarray:
    try:
        dtype = np.dtype(d["dtype"]).newbyteorder("<")
        shape = tuple(int(s) for s in d["shape"])
        raw = base64.b64decode(d["data"], validate=True)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{where}: malformed array ({exc})") from None
    expected = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if len(raw) != expected:
        raise ValueError(f"{where}: {len(raw)} bytes of data for shape {list(shape)} {dtype.name} "
                         f"({expected} expected)")
    return np.frombuffer(raw, dtype=dtype).reshape(shape).astype(dtype.newbyteorder("="))
