"""The spike raster of a /spikes message (docs/mcap-log.md), written and read in one place.

A layer's (T, N) 0/1 raster travels flattened in C order (bit t*N + n), packed eight to a byte with the
least significant bit first (np.packbits(..., bitorder="little")), padded with zeros at the end only,
base64-encoded in the message's `bits` field beside `timesteps` T and `neurons` N.
"""

from __future__ import annotations

import base64

import numpy as np


def pack_spikes(raster: np.ndarray) -> bytes:
    """A (T, N) 0/1 raster as bits: flattened, C order, least significant bit first."""
    return np.packbits(raster.astype(np.uint8, copy=False).ravel(), bitorder="little").tobytes()


def encode_spikes(raster: np.ndarray) -> str:
    """The `bits` field of a /spikes layer entry."""
    return base64.b64encode(pack_spikes(raster)).decode("ascii")


def unpack_layer(entry: dict) -> np.ndarray:
    """A /spikes layer entry ({"timesteps": T, "neurons": N, "bits": ...}) as its (T, N) uint8 raster."""
    T, N = entry["timesteps"], entry["neurons"]
    bits = np.frombuffer(base64.b64decode(entry["bits"]), np.uint8)
    return np.unpackbits(bits, bitorder="little")[: T * N].reshape(T, N)
