"""Bad flag values and bad paths across the command-line tools: refused in one line, never a traceback.

Out-of-range numbers are refused by argparse (one `prog: error: argument --flag: ...` line, exit 2);
everything else by the tools' own one-line errors (exit 2).
"""

import json

import numpy as np
import pytest

from _lisan_run_common import assert_one_line_error, logged_runs, run_all
from lisan_deploy.atomic import write_text_atomic
from lisan_deploy.config import preset_config
from lisan_deploy.errors import LisanError


def assert_argparse_error(res, prog: str, flag: str, fragment: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{prog}: error: argument {flag}: "), res.stderr
    assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    import torch

    from lisan_deploy.exporters.onnx_float import build_float_onnx
    from lisan_deploy.training.actor_spec import spec_from_actor
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic
    from lisan_deploy.training.td3 import TD3Config
    from lisan_deploy.training.train import LoopConfig, RunConfig

    runs = logged_runs(tmp_path_factory)
    ex = runs.ex
    d = tmp_path_factory.mktemp("bad_flags")
    (d / "a-folder").mkdir()
    (d / "a-file").write_text("not a folder")
    np.save(d / "flat.npy", np.zeros(11, np.float32))
    (d / "garbage.npy").write_bytes(b"\x00\x01garbage")
    # a run that finished (latest.pt at its last step) without writing a resume point
    (d / "no-resume").mkdir()
    cfg = RunConfig(preset_config("dan"), TD3Config(), LoopConfig(env="Pendulum-v1", total_steps=10))
    (d / "no-resume" / "run.json").write_text(json.dumps(cfg.to_dict()))
    # a checkpoint whose observation statistics are NaN
    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", obs_dim=11, act_dim=3, hidden=(8, 8)))
    save_torch_atomic(actor_checkpoint(actor, "Pendulum-v1", 10, 0), d / "no-resume" / "latest.pt")
    # killed after its first checkpoint but before its first resume point: it starts again from step 0
    (d / "killed-early").mkdir()
    (d / "killed-early" / "run.json").write_text(json.dumps(cfg.to_dict()))
    save_torch_atomic(actor_checkpoint(actor, "Pendulum-v1", 5, 0), d / "killed-early" / "latest.pt")
    actor.obs_norm.var.fill_(float("nan"))
    save_torch_atomic(actor_checkpoint(actor, "Hopper-v5", 0, 0), d / "nan-stats.pt")
    # a float ONNX model of other layer sizes
    actor.obs_norm.var.fill_(1.0)
    (d / "small.float.onnx").write_bytes(build_float_onnx(spec_from_actor(actor)).SerializeToString())

    ckpt, net, log = ex.ckpt, ex.netlist, runs.numpy
    train = ("lisan-train", "--quiet", "--threads", 1)
    cases = {
        "train seed": (*train, "--seed", -1),
        "train steps": (*train, "--steps", 0),
        "train tau": (*train, "--tau", 5, "--env", "Pendulum-v1", "--out", d / "r1"),
        "train discrete": (*train, "--env", "CartPole-v1", "--out", d / "r2"),
        "resume with env": ("lisan-train", "--resume", d / "no-resume", "--env", "halfcheetah"),
        "resume no point": ("lisan-train", "--resume", d / "no-resume", "--steps", 20),  # to extend it: no state
        "resume killed early": ("lisan-train", "--resume", d / "killed-early", "--quiet"),
        "run seed": ("lisan-run", net, "--no-log", "--seed", -1),
        "run log folder": ("lisan-run", net, "--max-steps", 5, "--log", d / "a-folder"),
        "run out-dir file": ("lisan-run", net, "--max-steps", 5, "--out-dir", d / "a-file"),
        "export max-steps": ("lisan-export", ckpt, "--int8", "--max-steps", 0),
        "export name": ("lisan-export", ckpt, "--int8", "--name", "../elsewhere", "--out-dir", d),
        "export obs shape": ("lisan-export", ckpt, "--int8", "--calibration-episodes", 0,
                             "--calibration-obs", d / "flat.npy", "--out-dir", d),
        "export obs garbage": ("lisan-export", ckpt, "--int8", "--calibration-episodes", 0,
                               "--calibration-obs", d / "garbage.npy", "--out-dir", d),
        "export nan stats": ("lisan-export", d / "nan-stats.pt", "--int8", "--out-dir", d),
        "verify fraction": ("lisan-verify", log, "--against", ckpt, "--min-spike-agreement", 150),
        "verify onnx sizes": ("lisan-verify", log, "--against", d / "small.float.onnx"),
        "energy rate": ("lisan-energy", net, "--control-rate", 0),
        "inspect plot folder": ("lisan-inspect", log, "--plot", d / "a-folder"),
        "energy plot under a file": ("lisan-energy", net, "--plot", d / "a-file" / "energy.png"),
        "verify plot folder": ("lisan-verify", log, "--against", ckpt, "--plot", d / "a-folder"),
    }
    return d, run_all(cases, cwd=d, timeout=400)


ARGPARSE = {
    "train seed": ("lisan-train", "--seed", "[0, 2^63)"),
    "train steps": ("lisan-train", "--steps", "at least 1"),
    "run seed": ("lisan-run", "--seed", "[0, 2^63)"),
    "export max-steps": ("lisan-export", "--max-steps", "at least 1"),
    "verify fraction": ("lisan-verify", "--min-spike-agreement", "a percent is at most 100"),
    "energy rate": ("lisan-energy", "--control-rate", "above 0"),
}
ONE_LINE = {
    "train tau": ("lisan-train", "tau must lie in (0, 1]"),
    "train discrete": ("lisan-train", "Discrete action space"),
    "resume with env": ("lisan-train", "--env cannot be changed"),
    "resume no point": ("lisan-train", "finished at step 10 without a resume point"),
    "run log folder": ("lisan-run", "is a folder"),
    "run out-dir file": ("lisan-run", "a file of that name is in the way"),
    "export name": ("lisan-export", "plain file name"),
    "export obs shape": ("lisan-export", "shape (N >= 1, 11), found [11]"),
    "export obs garbage": ("lisan-export", "not a numpy .npy array"),
    "export nan stats": ("lisan-export", "obs_norm.var holds NaN"),
    "verify onnx sizes": ("lisan-verify", "does not match the log's netlist", "spikes_0"),
    "inspect plot folder": ("lisan-inspect", "is a folder"),
    "energy plot under a file": ("lisan-energy", "a file of that name is in the way"),
    "verify plot folder": ("lisan-verify", "is a folder"),
}


@pytest.mark.parametrize("case", list(ARGPARSE))
def test_out_of_range_flags_are_refused_by_argparse(results, case):
    prog, flag, fragment = ARGPARSE[case]
    assert_argparse_error(results[1][case], prog, flag, fragment)


@pytest.mark.parametrize("case", list(ONE_LINE))
def test_bad_values_and_paths_are_one_line_errors(results, case):
    prog, *fragments = ONE_LINE[case]
    assert_one_line_error(results[1][case], prog, *fragments)
    assert results[1][case].returncode == 2
    if "plot" in case:  # refused before the work, not after printing a report
        assert results[1][case].stdout == ""


def test_nothing_written_where_refused(results):
    d, _ = results
    assert not (d / "r1").exists() and not (d / "r2").exists()
    assert not list(d.glob("*elsewhere*")) and not list(d.parent.glob("*elsewhere*"))
    assert not (d / "no-resume" / "curve.csv").exists()  # the refused resume did not start over
    assert list((d / "a-folder").iterdir()) == []


def test_a_run_killed_before_its_first_resume_point_starts_again(results):
    import torch

    d, res = results
    assert res["resume killed early"].returncode == 0, res["resume killed early"].stderr
    assert "at step 0" in res["resume killed early"].stderr
    latest = torch.load(d / "killed-early" / "latest.pt", weights_only=True)
    assert latest["step"] == 10 and latest["config"]["preset"] == "dan"


def test_atomic_writes_name_the_users_path(tmp_path):
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(LisanError, match="folder is a folder"):
        write_text_atomic(tmp_path / "folder", "data")
    with pytest.raises(LisanError, match="a file of that name is in the way"):
        write_text_atomic(tmp_path / "file" / "inside.json", "data")
    assert (tmp_path / "file").read_text() == "x" and list((tmp_path / "folder").iterdir()) == []


def test_import_statistics_must_be_finite(tmp_path):
    from lisan_deploy.cli.import_ import load_stats

    path = tmp_path / "stats.json"
    path.write_text(json.dumps({"mean": [0.0, float("nan")], "var": [1.0, 1.0]}))
    with pytest.raises(LisanError, match="must be finite"):
        load_stats(path)


def test_long_load_errors_are_cut_at_a_word():
    from lisan_deploy.errors import shorten

    text = "one two three " * 20
    cut = shorten(text, 30)
    assert cut.endswith(" ...") and len(cut) <= 34 and text.startswith(cut[:-4])
    assert shorten("short", 30) == "short"
