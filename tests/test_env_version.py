"""`lisan-run` refuses another version of the netlist's environment unless --any-env-version, and no
command leaves MuJoCo's MUJOCO_LOG.TXT in the user's working directory."""

from _lisan_run_common import assert_one_line_error, exported, run_all


def test_another_version_of_the_env_is_refused_unless_asked_and_mujoco_writes_no_log(tmp_path_factory):
    ex = exported(tmp_path_factory)  # made for Hopper-v5
    cwd = tmp_path_factory.mktemp("env_version")
    short = ("--episodes", 1, "--max-steps", 5, "--no-log", "--quiet")
    res = run_all({
        "v4": ("lisan-run", ex.netlist, "--env", "Hopper-v4", *short),
        "v4 asked": ("lisan-run", ex.netlist, "--env", "Hopper-v4", "--any-env-version", *short, "--json"),
        "v5": ("lisan-run", ex.netlist, "--env", "Hopper-v5", *short),
        # HalfCheetah's model makes MuJoCo warn as it compiles (silenced: lisan_deploy/envs.py), and MuJoCo's
        # default handler would write MUJOCO_LOG.TXT
        "cheetah": ("lisan-run", ex.netlist, "--env", "halfcheetah", *short),
    }, cwd=cwd)
    line = assert_one_line_error(res["v4"], "lisan-run", "Hopper-v5", "Hopper-v4", "--any-env-version")
    assert res["v4"].stdout == "", line
    assert res["v4 asked"].returncode == 0, res["v4 asked"].stderr
    assert '"env_id": "Hopper-v4"' in res["v4 asked"].stdout
    assert res["v5"].returncode == 0, res["v5"].stderr
    assert_one_line_error(res["cheetah"], "lisan-run", "17 and 6")  # another env entirely: its shapes decide
    assert "settotalmass" not in res["cheetah"].stderr  # its warning about Gymnasium's model is silenced
    assert not (cwd / "MUJOCO_LOG.TXT").exists(), sorted(p.name for p in cwd.iterdir())


def test_the_mujoco_log_file_is_off_in_process():
    import mujoco

    from lisan_deploy.cli import quiet_mujoco_log

    quiet_mujoco_log()
    assert mujoco.MjLogConfig.get().logto_file is False
