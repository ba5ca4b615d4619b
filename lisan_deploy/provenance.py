"""Provenance: the versions a figure was measured under (written into every netlist's provenance, every
MCAP log's metadata and the top of every benchmarks/results file, so that a figure says what produced
it), and the content hash of a file a netlist came from.

Read from the installed distributions' metadata (importlib.metadata), so that nothing is imported:
the runtime records torch's version without importing torch.
"""

from __future__ import annotations

import hashlib
import platform
from importlib import metadata
from pathlib import Path

PACKAGES = ("numpy", "torch", "mujoco", "gymnasium", "onnxruntime")


def environment_versions(extra: tuple[str, ...] = ()) -> dict[str, str]:
    """{"python": "3.11.7", "numpy": "2.4.6", ...}, and the `extra` packages a figure also depends on
    (e.g. xylosim); a package that is not installed is "absent"."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES + tuple(extra):
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


def versions_line(extra: tuple[str, ...] = ()) -> str:
    """One line for the top of a results file: `# versions: python 3.11.7, numpy 2.4.6, ...`."""
    return "# versions: " + ", ".join(f"{k} {v}" for k, v in environment_versions(extra).items())


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, hex (read in 1 MiB chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
