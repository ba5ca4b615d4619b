"""Every shipped actor exports to the same files as the recorded golden (tests/golden/exports.json).

The exports are computed from the checkpoints' float weights by integer rules (numpy), so the
golden holds on any CPU: calibration reads a fixed observation file (not a rollout of the float
actor, whose last bits depend on the CPU's kernels), and the one float comparison in a netlist,
its agreement with the torch actor (`fidelity_on_calibration`), is left out of the digest, as is
the content hash that digests it (in the netlist, the C header's string and the ONNX metadata),
and the versions of the toolkit and its dependencies in the provenance.

Record the golden again only for an intended change of an export:
    LISAN_RECORD_GOLDEN=1 python -m pytest tests/test_exports_pinned.py
"""

import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np
import onnx
import pytest

from lisan_deploy.cli.export import main as export_main

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "golden" / "exports.json"

# (shipped folder, lisan-export flags, observation width)
CASES = {
    "hopper-lisan-int8": ("hopper-lisan", ["--int8", "--c"], 11),
    "hopper-lisan-int4": ("hopper-lisan", ["--bits", "4"], 11),
    "hopper-popsan-int8": ("hopper-popsan", ["--int8", "--c"], 11),
    "hopper-lisan-fine-tuned-int8": ("hopper-lisan-int8", ["--c"], 11),
    "hopper-lisan-fine-tuned-int4": ("hopper-lisan-int4", [], 11),
    "popsan-halfcheetah-int8": ("popsan-halfcheetah-int8", ["--c"], 17),
    "hopper-dan-float": ("hopper-dan", [], 11),
    "hopper-lisan-float": ("hopper-lisan", [], 11),
    "hopper-lisan-xylo": ("hopper-lisan-xylo", ["--target", "xylo"], 11),
    "hopper-lisan-xylo-fine-tuned": ("hopper-lisan-xylo-int8", ["--target", "xylo"], 11),
}
HEX64 = re.compile(rb"[0-9a-f]{64}")


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def netlist_digest(path: Path) -> str:
    doc = json.loads(path.read_text())
    doc.pop("content_hash")
    doc["stats"].pop("fidelity_on_calibration")
    for key in ("toolkit_version", "versions"):  # provenance, not behaviour
        doc["provenance"].pop(key)
    return sha(json.dumps(doc, sort_keys=True, separators=(",", ":")).encode())


def onnx_digest(path: Path) -> str:
    model = onnx.load(str(path))
    del model.metadata_props[:]
    return sha(model.SerializeToString(deterministic=True))


def export_digests(tmp_path: Path, folder: str, flags: list[str], obs_dim: int) -> dict[str, str]:
    obs = tmp_path / "obs.npy"
    np.save(obs, np.random.default_rng(0).normal(size=(200, obs_dim)).astype(np.float32))
    out = tmp_path / "out"
    assert export_main([str(ROOT / "examples" / folder / "actor.pt"), *flags, "--out-dir", str(out),
                        "--calibration-obs", str(obs), "--quiet"]) == 0
    digests = {}
    for path in sorted(out.iterdir()):
        if path.name.endswith(".netlist.json"):
            digests[path.name] = netlist_digest(path)
        elif path.suffix == ".onnx":
            digests[path.name] = onnx_digest(path)
        else:  # C source and header: the netlist's content hash is a string in them
            digests[path.name] = sha(HEX64.sub(b"#", path.read_bytes()))
    return digests


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_shipped_actor_exports_as_recorded(case, tmp_path):
    digests = export_digests(tmp_path, *CASES[case])
    if os.environ.get("LISAN_RECORD_GOLDEN"):
        golden = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
        golden[case] = digests
        GOLDEN.parent.mkdir(exist_ok=True)
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    assert digests == json.loads(GOLDEN.read_text())[case]
