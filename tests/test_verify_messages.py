"""What `lisan-verify` says about what it compares: a checkpoint other than the netlist's named by both paths
(two files of one name told apart), the report's columns named after the reference (a float or a bit-true
actor, an integer or float ONNX model), --min-spike-agreement as a fraction or a percent, and a progress bar
on a terminal."""

import json
import shutil

import pytest
import torch

from _lisan_run_common import assert_one_line_error, logged_runs, run_all
from lisan_deploy.training.checkpoint import save_torch_atomic


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


def test_another_checkpoint_of_the_same_name_is_named_by_both_paths(runs, tmp_path_factory):
    ex = runs.ex
    other = tmp_path_factory.mktemp("other") / ex.ckpt.name  # the same file name in another folder
    ckpt = torch.load(ex.ckpt, weights_only=True)
    ckpt["state_dict"]["layers.0.ff.weight"] = -ckpt["state_dict"]["layers.0.ff.weight"]
    ckpt["step"] = 1234
    save_torch_atomic(ckpt, other)
    moved = tmp_path_factory.mktemp("moved")
    shutil.copy(runs.numpy, moved / "run.mcap")  # a log away from its netlist: the original is not found
    res = run_all({"beside": ("lisan-verify", runs.numpy, "--against", other),
                   "moved": ("lisan-verify", moved / "run.mcap", "--against", other)}, cwd=other.parent)
    line = assert_one_line_error(res["beside"], "lisan-verify", "is not the checkpoint", "--any-checkpoint")
    assert str(other.resolve()) in line and str(ex.ckpt.resolve()) in line, line
    assert "train step 1234" in line and "train step 0" in line, line
    line = assert_one_line_error(res["moved"], "lisan-verify", "is not the checkpoint")
    assert str(other.resolve()) in line and f"a file named {ex.ckpt.name} (not found" in line, line
