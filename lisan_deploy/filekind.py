"""What a file is, from its name and first bytes: for errors that name what was given in place of a
netlist or a checkpoint ("x.onnx is an ONNX model, not a netlist") rather than a decoder's complaint."""

from __future__ import annotations

from pathlib import Path

HEAD = 4096  # bytes read to tell

_MAGIC = (
    (b"PK\x03\x04", "torch"),   # the zip archive torch.save writes
    (b"\x89MCAP", "mcap"),
    (b"\x93NUMPY", "npy"),
    (b"\x89PNG", "png"),
    (b"\x89HDF", "hdf5"),       # a NIR graph is one
)
_DESCRIPTIONS = {
    "torch": "a torch file (an actor checkpoint?)", "pickle": "a pickle", "mcap": "an MCAP log",
    "npy": "a numpy .npy array", "png": "a PNG image", "hdf5": "an HDF5 file (a NIR graph?)",
    "onnx": "an ONNX model", "netlist": "a lisan netlist", "json": "a JSON document", "text": "a text file",
    "binary": "a binary file", "empty": "an empty file",
}


def read_head(path: str | Path) -> bytes:
    with open(path, "rb") as f:
        return f.read(HEAD)


def file_kind(path: str | Path, head: bytes | None = None) -> str:
    """One of: torch, pickle, mcap, npy, png, hdf5, onnx, netlist, json, text, binary, empty. `head`: the
    file's first bytes (read here if not given)."""
    if head is None:
        head = read_head(path)
    if not head:
        return "empty"
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return kind
    if Path(path).suffix.lower() == ".onnx":
        return "onnx"
    # a pickle's PROTO opcode (torch's legacy format too)
    if head[:1] == b"\x80" and len(head) > 1 and 2 <= head[1] <= 5:
        return "pickle"
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:
        if exc.start < len(head) - 3:  # a character cut at the end of the sample is still text
            return "binary"
    if head.lstrip()[:1] in (b"{", b"["):
        return "netlist" if b"lisan-netlist" in head else "json"
    return "text"


def describe(kind: str) -> str:
    """`kind` (from file_kind) as a phrase: "an ONNX model"."""
    return _DESCRIPTIONS[kind]
