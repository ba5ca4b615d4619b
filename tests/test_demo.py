"""The README's main job (examples/demo.py) end to end on a tiny actor trained for a few hundred steps."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_demo_pipeline_on_a_tiny_actor(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "demo.py"), "--checkpoint", "", "--steps", "300",
                        "--hidden", "16", "16", "--episodes", "1", "--max-steps", "40", "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = r.stdout.split("== summary")[-1]
    for row in ("float actor return", "fixed-point return", "output-layer spike agreement", "SynOps per action",
                "energy per action"):
        assert row in summary
    for name in ("actor.int8.netlist.json", "actor.int8.onnx", "run.mcap", "verify.png", "energy.png", "inspect.png"):
        assert (out / name).stat().st_size > 0, name
