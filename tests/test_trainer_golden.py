"""The trainer against a golden trace: the final weights of small seeded Pendulum-v1 runs (a single
lisan and dan run, and a two-seed lisan group) hashed, against the hashes recorded in
tests/golden/trainer-pendulum.json for this CPU's kernel family and torch version. Float training
rounds differently on other instruction sets, so elsewhere the comparison is skipped (a trace for
another machine is recorded there, from code whose results were checked otherwise)."""

import hashlib
import json
from pathlib import Path

import pytest
import torch

from _pendulum import pendulum_run
from lisan_deploy.training.checkpoint import load_torch_file
from lisan_deploy.training.run_folder import start_group, start_run

GOLDEN = Path(__file__).parent / "golden" / "trainer-pendulum.json"
KEY = f"{torch.backends.cpu.get_cpu_capability()} torch {torch.__version__}"


def digest(path: Path) -> str:
    h = hashlib.sha256()
    for name, tensor in sorted(load_torch_file(path)["state_dict"].items()):
        h.update(name.encode())
        h.update(tensor.contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def run(preset: str):
    # the surrogate the trace was recorded with (the deployed spikes are the same under either)
    surrogate = "fast-sigmoid" if preset == "lisan" else None
    return pendulum_run(preset=preset, total=1200, start=300, eval_every=400, hidden=(16, 16), critic=(16, 16),
                        surrogate=surrogate)


def test_the_trainer_reproduces_its_golden_weights(tmp_path):
    golden = json.loads(GOLDEN.read_text())
    if KEY not in golden:
        pytest.skip(f"no golden trace for {KEY} in {GOLDEN.name}")
    got = {}
    for preset in ("lisan", "dan"):
        start_run(tmp_path / preset, run(preset)).train(progress=False)
        got[f"{preset}/single"] = digest(tmp_path / preset / "latest.pt")
    start_group(tmp_path / "group", run("lisan"), [0, 1]).train(progress=False)
    got["lisan/g2-s0"], got["lisan/g2-s1"] = (digest(tmp_path / "group" / s / "latest.pt") for s in ("s0", "s1"))
    assert got == golden[KEY]
