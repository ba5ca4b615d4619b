"""MuJoCo's warning that Gymnasium's HalfCheetah model uses the deprecated `settotalmass` is not printed by
the commands (lisan_deploy/envs.py silences exactly it where an environment is made); other MuJoCo warnings
still are."""

import pytest

from _lisan_run_common import export_untrained, run


def test_a_halfcheetah_command_prints_no_settotalmass_warning(tmp_path):
    res = export_untrained(tmp_path, "HalfCheetah-v5", 17, 6, 1.0, "cheetah")
    assert res.returncode == 0, res.stderr
    assert "settotalmass" not in res.stderr and "WARNING" not in res.stderr, res.stderr
    res = run("lisan-run", tmp_path / "cheetah.int8.netlist.json", "--max-steps", 5, "--no-log", "--quiet",
              cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == "", res.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_other_mujoco_warnings_are_still_reported(capsys, tmp_path, monkeypatch):
    pytest.importorskip("mujoco")
    from lisan_deploy.envs import _mujoco_warning, make_env

    monkeypatch.chdir(tmp_path)  # MuJoCo's log file is written in the working folder
    _mujoco_warning("compiler attribute 'settotalmass' is deprecated and will be removed in a future release")
    assert capsys.readouterr().err == ""
    _mujoco_warning("Nan, Inf or huge value in QACC at DOF 0")
    import mujoco

    config = mujoco.MjLogConfig.get()
    assert capsys.readouterr().err == ("WARNING: Nan, Inf or huge value in QACC at DOF 0\n\n" if config.logto_console
                                       else "")
    assert (tmp_path / "MUJOCO_LOG.TXT").exists() == config.logto_file  # as MuJoCo's configuration says

    make_env("HalfCheetah-v5").close()
    assert mujoco.get_mju_user_warning() is None  # MuJoCo's own handler again once the environment is made
