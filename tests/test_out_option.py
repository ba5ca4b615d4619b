"""`--out` names where a command writes, in every command that writes files (lisan-export's and
lisan-run's `--out-dir` is its alias): the same value lands in the same place under either spelling."""

import pytest

from lisan_deploy.cli import export, import_, netlist, report, run, train


@pytest.mark.parametrize("module, argv", [
    (export, ["actor.pt", "--int8"]),
    (run, ["actor.int8.netlist.json"]),
    (train, []),
    (report, ["runs/sweep"]),
    (import_, ["popsan", "actor.pt", "--stats", "obs.json", "--env", "hopper"]),
    (netlist, ["rehash", "edited.netlist.json"]),
])
def test_every_writing_command_takes_out(module, argv):
    assert module.build_parser().parse_args([*argv, "--out", "where"]).out == "where"


@pytest.mark.parametrize("module, argv", [(export, ["actor.pt", "--int8"]), (run, ["actor.int8.netlist.json"])])
def test_out_dir_is_an_alias_of_out(module, argv):
    parser = module.build_parser()
    assert parser.parse_args([*argv, "--out-dir", "where"]).out == "where"
    assert parser.parse_args(argv).out is None


def test_export_writes_into_out(tmp_path):
    """The files go where --out says, not beside the checkpoint."""
    from pathlib import Path

    import numpy as np

    obs = tmp_path / "obs.npy"
    np.save(obs, np.zeros((20, 11), np.float32))
    actor = Path(__file__).resolve().parents[1] / "examples" / "hopper-lisan" / "actor.pt"
    assert export.main([str(actor), "--int8", "--no-onnx", "--calibration-obs", str(obs), "--quiet",
                        "--out", str(tmp_path / "out")]) == 0
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["actor.int8.netlist.json"]
