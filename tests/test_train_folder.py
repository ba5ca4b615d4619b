"""A run folder has one writer; resuming a finished run says it is complete; td3 fine-tuning that ends in
the critic warm-up says so. Each as a user meets it: the command, its exit code, its one line."""

import subprocess
import sys
import time

import pytest

TINY = ["--env", "Pendulum-v1", "--start-steps", "200", "--eval-every", "300", "--eval-episodes", "1",
        "--hidden", "16", "16", "--buffer-size", "2000", "--threads", "1", "--quiet"]


def train(*argv, **kw):
    return subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", *argv], capture_output=True, text=True,
                          **kw)


def test_a_second_writer_of_a_training_folder_is_refused(tmp_path):
    """While one lisan-train trains runs/dup, neither a new run there nor --resume of it may start."""
    run = tmp_path / "dup"
    first = subprocess.Popen([sys.executable, "-m", "lisan_deploy.cli.train", *TINY, "--steps", "100000",
                              "--out", str(run)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (run / "run.json").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert (run / "run.json").exists(), "the first run did not start"
        for argv in (["--resume", str(run)], [*TINY, "--steps", "600", "--out", str(run)]):
            out = train(*argv)
            assert out.returncode == 2, out.stderr
            assert out.stderr.strip() == f"lisan-train: error: {run} is being trained by another process: let it " \
                                         "finish, or stop it, first", out.stderr
    finally:
        first.kill()
        first.wait()
    # The kernel dropped the killed process's lock: the folder can be opened again.
    from lisan_deploy.atomic import lock_folder

    lock_folder(run).close()


def test_resuming_a_finished_run_says_it_is_complete(tmp_path):
    """300 steps, one evaluation at the end: the run finished without a resume point after it."""
    run = tmp_path / "done"
    assert train(*TINY, "--steps", "300", "--out", str(run)).returncode == 0
    before = (run / "curve.csv").read_text()
    out = train("--resume", str(run))
    assert out.returncode == 0
    assert out.stderr.strip().splitlines() == [f"{run} is complete: it has trained all 300 steps; nothing to resume "
                                               "(give --steps with a larger total to train it further)"]
    assert (run / "curve.csv").read_text() == before


@pytest.mark.parametrize("seeds", [["--seeds", "0-1"]])
def test_resuming_a_finished_group_says_it_is_complete(tmp_path, seeds):
    run = tmp_path / "group"
    assert train(*TINY, "--steps", "600", *seeds, "--out", str(run)).returncode == 0  # resume point at 300
    out = train("--resume", str(run))
    assert out.returncode == 0 and "is complete: it has trained all 600 steps" in out.stderr, out.stderr
    assert "resuming the group" not in out.stderr


def test_td3_fine_tuning_inside_the_critic_warmup_warns(tmp_path):
    out = train("--fixed-point", "8", "--init", "examples/hopper-lisan/actor.pt", "--fine-tune", "td3",
                "--critic-warmup", "10000", "--steps", "5", "--eval-episodes", "1", "--eval-max-steps", "5",
                "--quiet", "--out", str(tmp_path / "ft"))
    assert out.returncode == 0, out.stderr
    assert "lisan-train: warning: --steps 5 is within the critic warm-up (--critic-warmup 10000): only the critics " \
           "learn, the actor stays as it was given" in out.stderr
