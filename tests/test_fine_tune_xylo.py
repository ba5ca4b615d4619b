"""Fixed-point fine-tuning for the xylo target (lisan-train --fixed-point 8 --target xylo --init ...):
what it records, that lisan-export --target xylo of its checkpoint is the integer actor it trained
bit for bit, that both methods run, and the bad input refused in one line with nothing written.

The source is a small lisan-xylo actor (count coding, bursting hidden neurons, 16 + 16 hidden) trained
briefly on Pendulum-v1 (3 observations, the last split by sign: 4 input channels). About 30 s."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from _lisan_run_common import assert_one_line_error
from _pendulum import assert_same_weights, pendulum_run
from lisan_deploy.cli.export import main as export_main
from lisan_deploy.cli.train import main as train_main
from lisan_deploy.config import FineTuneConfig
from lisan_deploy.fixedpoint.profile import Target
from lisan_deploy.netlist import load_netlist
from lisan_deploy.runtime.engine import Engine
from lisan_deploy.training.bit_true import BitTrueActor
from lisan_deploy.training.checkpoint import checkpoint_fixed_point, load_actor, load_torch_file
from lisan_deploy.training.run_folder import start_run
from lisan_deploy.training.train import RunConfig


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    root = tmp_path_factory.mktemp("xylo-source")
    start_run(root / "run", pendulum_run("lisan-xylo", total=400, start=200, eval_every=400, hidden=(16, 16),
                                         critic=(32, 32), count_split=1)).train(progress=False)
    start_run(root / "popdet", pendulum_run("lisan", total=200, start=200, eval_every=200, hidden=(16, 16),
                                            critic=(32, 32))).train(progress=False)
    return {"actor": root / "run" / "latest.pt", "popdet": root / "popdet" / "latest.pt"}


def fine_tune(out, init, *flags):
    argv = ["--init", str(init), "--out", str(out), "--eval-episodes", "1", "--eval-every", "200",
            "--eval-max-steps", "50", "--threads", "1", "--quiet", "--batch-size", "32", "--fixed-point", "8",
            "--target", "xylo", *flags]
    assert train_main(argv) == 0
    return out


def test_distillation_for_xylo_and_the_export_of_its_checkpoint(source, tmp_path):
    out = fine_tune(tmp_path / "ft", source["actor"], "--steps", "200", "--actor-lr", "1e-3")
    run = json.loads((out / "run.json").read_text())
    assert run["fine_tune"]["target"] == "xylo" and len(run["fine_tune"]["weight_shifts"]) == 3
    assert RunConfig.from_dict(run).fine_tune.fixed_point.target is Target.XYLO  # as a resumed run reads it
    ckpt = load_torch_file(out / "latest.pt")
    assert ckpt["fixed_point"] == {"bits": 8, "weight_shifts": run["fine_tune"]["weight_shifts"], "target": "xylo"}
    actor, ckpt = load_actor(out / "latest.pt")
    teacher, _ = load_actor(out / "teacher.pt")
    assert any(not torch.equal(a, b) for a, b in zip(actor.state_dict().values(), teacher.state_dict().values()))
    assert export_main([str(out / "latest.pt"), "--target", "xylo", "--quiet", "--calibration-episodes", "1",
                        "--max-steps", "50"]) == 0
    net = load_netlist(out / "latest.xylo.netlist.json")
    fp = checkpoint_fixed_point(ckpt, out / "latest.pt")
    assert net.provenance["fine_tuned"] == fp.to_dict()
    assert [net.layers[0].weight_shift, net.layers[1].weight_shift, net.layers[2].weight_shift] == \
        [fp.weight_shifts[0], fp.weight_shifts[1], fp.weight_shifts[2]]
    fidelity = net.stats["fidelity_on_calibration"]  # against the trained integer actor: exact
    assert all(r["agreement"] == 1.0 for r in fidelity["layers"]) and fidelity["action_error_max"] == 0.0
    # the netlist is the bit-true actor, integer for integer, on observations it was not calibrated on
    obs = np.random.default_rng(0).normal(0, 2, (400, 3)).astype(np.float32)
    want = Engine(net).run(obs, record=True)
    tr = BitTrueActor(actor, fp).trace(torch.as_tensor(obs))
    for k in range(len(net.layers)):
        for key, theirs in (("spikes", want.spikes), ("volts", want.volts), ("i1", want.currents)):
            assert np.array_equal(tr[key][k].numpy(), theirs[k]), (key, k)
    assert np.array_equal(tr["action"].numpy(), want.action)
    # lisan-verify against it compares every logged step of every block (the bit-true forward has Xylo's
    # delays, as the engine): all agree, and the actions are the same floats
    from lisan_deploy.cli.run import main as run_cli
    from lisan_deploy.exporters.verify import verify_run
    from lisan_deploy.runtime.mcap_read import read_run_log

    assert run_cli([str(out / "latest.xylo.netlist.json"), "--max-steps", "20", "--log", str(out / "run.mcap"),
                    "--quiet"]) == 0
    report, _, _ = verify_run(read_run_log(out / "run.mcap"), out / "latest.pt")
    assert report["reference"] == "bit-true" and report["action_error_max"] == 0.0
    assert [r["agreement"] for r in report["layers"]] == [1.0] * 3
    assert [len(r["agreement_per_timestep"]) for r in report["layers"]] == [net.timesteps + 2] * 3
    # the lisan-int32 export refuses it; so does a width other than its own: one line, nothing written
    for flags, fragment in (([], "fine-tuned bit-true for Xylo"), (["--target", "xylo", "--bits", "6"],
                                                                   "fine-tuned for Xylo at 8 bits")):
        res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.export", str(out / "latest.pt"), *flags,
                              "--out-dir", str(tmp_path / "export")], capture_output=True, text=True, timeout=120)
        assert_one_line_error(res, "lisan-export", fragment)
        assert not (tmp_path / "export").exists()


def test_td3_for_xylo_warms_the_critics_then_trains_the_actor(source, tmp_path):
    out = fine_tune(tmp_path / "td3", source["actor"], "--fine-tune", "td3", "--critic-warmup", "100", "--steps",
                    "200", "--actor-lr", "1e-3")
    run = json.loads((out / "run.json").read_text())
    assert run["fine_tune"]["method"] == "td3" and run["fine_tune"]["target"] == "xylo"
    steps = [int(r.split(",")[0]) for r in (out / "curve.csv").read_text().splitlines()[1:]]
    assert steps == [0, 200]
    teacher = load_actor(out / "teacher.pt")[0].state_dict()
    with pytest.raises(AssertionError):  # the actor moved once its updates began
        assert_same_weights(load_actor(out / "latest.pt")[0].state_dict(), teacher)


def test_the_lisan_target_records_as_before():
    assert "target" not in FineTuneConfig(bits=8).to_dict()
    assert FineTuneConfig(bits=8, weight_shifts=(3, 4, 5)).fixed_point.to_dict() == {"bits": 8,
                                                                                     "weight_shifts": [3, 4, 5]}


def test_bad_xylo_fine_tuning_input_is_one_line_and_writes_nothing(source, tmp_path):
    cases = {
        "does-not-fit": (["--fixed-point", "8", "--target", "xylo", "--init", str(source["popdet"])],
                         "30 input channels (observation 3 x encoder population 10): Xylo Audio 2 has 16"),
        "no-fixed-point": (["--target", "xylo", "--init", str(source["actor"])], "--target names the integer actor"),
        "no-fixed-point-new-run": (["--target", "xylo"], "--fixed-point BITS"),
    }
    procs = {name: subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", *argv, "--out", str(tmp_path / name),
                                   "--steps", "200"], capture_output=True, text=True, timeout=120)
             for name, (argv, _) in cases.items()}
    for name, (_, fragment) in cases.items():
        assert_one_line_error(procs[name], "lisan-train", fragment)
        assert not (tmp_path / name).exists(), name
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", "--fixed-point", "8", "--target", "loihi",
                          "--init", str(source["actor"]), "--out", str(tmp_path / "unknown")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--target" in res.stderr and "'loihi'" in res.stderr, res.stderr
    assert not (tmp_path / "unknown").exists()
