"""What the netlist export adds to the netlist itself (lisan_deploy/netlist.py builds it): the hash that
names the checkpoint it came from."""

from __future__ import annotations

import hashlib
from pathlib import Path

# Re-exported for lisan_deploy/cli/export.py, which imports it from here; its home is lisan_deploy.netlist.
from lisan_deploy.netlist import build_netlist  # noqa: F401


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
