"""The benchmarks run, check what they claim to check, and the matmul floor has TD3's schedule.

Nothing here is timed: speed is what the benchmarks measure, not what tests assert.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import pytest
import torch
from torch.overrides import TorchFunctionMode

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bench_recurrence
import bench_training


class CountCalls(TorchFunctionMode):
    def __init__(self):
        super().__init__()
        self.calls = Counter()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        self.calls[getattr(func, "__name__", str(func))] += 1
        return func(*args, **(kwargs or {}))


def test_matmul_floor_runs_the_products_of_td3s_schedule():
    floor = bench_training.MatmulFloor(obs_dim=11, act_dim=3, batch=4)
    with CountCalls() as counter:
        floor.update()
        floor.update()
    # two updates: 3 actor forwards (two target policies, one live), 3 layers each
    assert counter.calls["addmm"] == 3 * 3
    # critic forwards: 2 x (target + live) + one Q1 forward for the actor loss, 3 layers each
    assert counter.calls["baddbmm"] == 5 * 3
    # critic backward: 3 weight + 2 input gradients per update, and 3 input gradients for the actor loss
    assert counter.calls["bmm"] == 2 * 5 + 3
    # actor backward: weight and input gradient of each of its 3 layers
    assert counter.calls["matmul"] == 6


def test_bench_training_reports_every_variant_against_the_reference():
    res = bench_training.run(argparse.Namespace(threads=1, env="hopper", buffer=300, seed=0, batch_size=8,
                                                warmup=1, repeats=1, updates=2, quiet=True))
    rows = {r["variant"]: r for r in res["results"]}
    assert set(rows) == {*bench_training.PRESETS, *bench_training.REFERENCES.values(), bench_training.FLOOR}
    assert rows[bench_training.REFERENCE]["ratio_to_reference"] == 1.0
    assert rows["lisan"]["ratio_to_own_reference"] == rows["lisan"]["updates_per_s"] / rows["lisan (reference)"][
        "updates_per_s"]
    assert all(r["updates_per_s"] > 0 for r in rows.values())
    assert (res["obs_dim"], res["act_dim"]) == (11, 3)


needs_native = pytest.mark.skipif(bench_training.native_recurrence() is None, reason="no native kernel here")


@needs_native
def test_bench_recurrence_times_every_case(tmp_path):
    out = tmp_path / "rec.json"
    assert bench_recurrence.main(["--repeats", "1", "--calls", "1", "--batch", "3", "--in-update", "3",
                                  "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["in_update_us_per_call"]) == {"forward", "backward"}
    assert all(v > 0 for v in res["in_update_us_per_call"].values())  # the proxy saw the update's calls
    assert [r["case"] for r in res["rows"]] == list(bench_recurrence.CASES)
    assert all(set(r["us"]) == {"python forward", "python backward", "native forward", "native backward"}
               for r in res["rows"])


class ShiftedThreshold:
    """A stand-in for another kernel build whose forward fires at a different threshold."""

    def __init__(self, native):
        self.native = native

    def forward(self, ff, lat, a, beta, vth, hard):
        return self.native.forward(ff, lat, a, beta, vth + 0.05, hard)

    def backward(self, *args):
        return self.native.backward(*args)


@needs_native
def test_bench_recurrence_refuses_a_kernel_that_computes_something_else(tmp_path, monkeypatch):
    """--against a kernel whose spikes differ stops with an error instead of timing it."""
    other = tmp_path / "other.cpp"
    other.write_text("// not compiled: build_other is replaced below\n")
    monkeypatch.setattr(bench_recurrence, "build_other", lambda _: ShiftedThreshold(bench_training.native_recurrence()))
    with pytest.raises(SystemExit, match="against forward differs"):
        bench_recurrence.main(["--repeats", "1", "--calls", "1", "--batch", "3", "--against", str(other)])


def test_bench_denormals_counts_the_denormal_moments_of_a_resume_point(tmp_path):
    import bench_denormals
    from lisan_deploy.config import preset_config
    from lisan_deploy.training.td3 import TD3Config
    from lisan_deploy.training.run_folder import start_run
    from lisan_deploy.training.train import LoopConfig, RunConfig

    run = RunConfig(preset_config("popsan", hidden=(16, 16)),
                    TD3Config(start_steps=100, critic_hidden=(16, 16), buffer_size=1000),
                    LoopConfig(env="Pendulum-v1", total_steps=600, eval_every=200, eval_episodes=1, threads=1))
    start_run(tmp_path / "run", run).train(progress=False)
    path = tmp_path / "run" / "resume.pt"
    state = torch.load(path, weights_only=True)
    moments = [t for k, t in state["tensors"].items() if k.startswith("actor_opt/") and not k.endswith("/step")]
    moments.sort(key=lambda t: -t.numel())  # the first large enough for the six values below
    total = sum(t.numel() for t in moments)
    moments[0].view(-1)[:5] = torch.tensor([1], dtype=torch.int32).view(torch.float32)  # 2^-149
    moments[0].view(-1)[5] = 2.0 ** -126  # the smallest normal number: not counted
    torch.save(state, path)
    result = bench_denormals.measure(tmp_path / "run", updates=2, repeats=1)
    assert result["denormal_share"]["actor"] == 5 / total
    assert result["ieee_ms"] > 0 and result["flushed_ms"] > 0 and result["step"] >= 400


def test_output_voltages_of_a_saturated_output_layer(tmp_path):
    """Output weights 0 and bias +10: every output voltage is 10 at t = 1 and above it after (far outside
    the window around Vth 0.5, w 0.5), and every output neuron fires at every step whatever the state."""
    import output_voltages
    from lisan_deploy.config import preset_config
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic

    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", hidden=(8, 8), obs_dim=3, act_dim=1, act_limit=2.0))
    with torch.no_grad():
        actor.layers[-1].ff.weight.zero_()
        actor.layers[-1].ff.bias.fill_(10.0)
        if actor.layers[-1].lateral_weight is not None:
            actor.layers[-1].lateral_weight.zero_()
    save_torch_atomic(actor_checkpoint(actor, "Pendulum-v1", 0, 0), tmp_path / "a.pt")
    row = output_voltages.output_voltages(str(tmp_path / "a.pt"), steps=20, seed=0)
    assert (row["in_window"], row["constant_share"], row["dead_actions"]) == (0.0, 1.0, 1)
    assert row["volt_abs_p95"] >= 10.0 and len(row["hidden_volt_std"]) == 2
