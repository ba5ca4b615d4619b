"""The versions a figure was measured under: written into every netlist's provenance, every MCAP log's
metadata and the top of every benchmarks/results file, so that a figure says what produced it.

Read from the installed distributions' metadata (importlib.metadata), so that nothing is imported:
the runtime records torch's version without importing torch.
"""

from __future__ import annotations

import platform
from importlib import metadata

PACKAGES = ("numpy", "torch", "mujoco", "gymnasium", "onnxruntime")


def environment_versions() -> dict[str, str]:
    """{"python": "3.11.7", "numpy": "2.4.6", ...}; a package that is not installed is "absent"."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


def versions_line() -> str:
    """One line for the top of a results file: `# versions: python 3.11.7, numpy 2.4.6, ...`."""
    return "# versions: " + ", ".join(f"{k} {v}" for k, v in environment_versions().items())
