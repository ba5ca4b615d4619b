"""`lisan-train` as a user runs it: a subprocess, one-line errors, no tracebacks, and --help."""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def lisan_train(*args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "lisan_deploy.cli.train", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=240)


def assert_one_line_error(proc, *needles):
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("lisan-train: error: "), lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_unknown_preset(tmp_path):
    proc = lisan_train("--preset", "lisa", "--env", "Pendulum-v1", "--out", "r", cwd=tmp_path)
    assert_one_line_error(proc, "unknown preset 'lisa'", "popsan-ref")
    assert not (tmp_path / "r").exists()


def test_unknown_env(tmp_path):
    proc = lisan_train("--env", "hoper", "--preset", "dan", "--out", "r", cwd=tmp_path)
    assert_one_line_error(proc, "unknown environment 'hoper'", "hopper")


def test_bad_actor_value(tmp_path):
    proc = lisan_train("--env", "Pendulum-v1", "--reset", "sideways", "--out", "r", cwd=tmp_path)
    assert_one_line_error(proc, "reset must be one of hard, soft")


def test_resume_corrupt_dirs(tmp_path):
    """Every way a --resume directory can be broken: one line each, in a single interpreter per case."""
    cases = {}
    (tmp_path / "empty").mkdir()
    cases["empty"] = "holds no run"
    (tmp_path / "badjson").mkdir()
    (tmp_path / "badjson" / "run.json").write_text("{not json")
    cases["badjson"] = "run.json: not a readable run configuration"
    (tmp_path / "nokeys").mkdir()
    (tmp_path / "nokeys" / "run.json").write_text(json.dumps({"actor": {}}))
    cases["nokeys"] = "run.json: not a readable run configuration"
    for name, needle in cases.items():
        assert_one_line_error(lisan_train("--resume", name, "--quiet", cwd=tmp_path), needle)


def test_resume_corrupt_state(tmp_path):
    """A real run whose resume.pt is then overwritten with garbage; and --steps=N on resume is honoured."""
    common = ["--env", "Pendulum-v1", "--preset", "dan", "--hidden", "16", "16", "--start-steps", "100",
              "--batch-size", "32", "--buffer-size", "2000", "--eval-every", "200", "--eval-episodes", "1",
              "--eval-max-steps", "200", "--threads", "1", "--quiet"]
    proc = lisan_train(*common, "--steps", "400", "--out", "run", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    run = tmp_path / "run"
    assert {"run.json", "latest.pt", "best.pt", "resume.pt", "curve.csv", "curve.png"} <= set(os.listdir(run))
    assert "done: 400 steps" in proc.stdout

    # --steps=N (with "=") on resume must extend the run
    proc = lisan_train("--resume", "run", "--steps=600", "--quiet", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "resuming run at step 400" in proc.stderr and "done: 600 steps" in proc.stdout
    with open(run / "curve.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == [200, 400, 600]
    assert json.loads((run / "run.json").read_text())["loop"]["total_steps"] == 600

    (run / "resume.pt").write_bytes(os.urandom(2000))
    assert_one_line_error(lisan_train("--resume", "run", "--quiet", cwd=tmp_path), "resume.pt", "not a readable")

    # a new run into a directory that holds one is refused (not silently overwritten)
    assert_one_line_error(lisan_train(*common, "--steps", "400", "--out", "run", cwd=tmp_path),
                          "lisan-train: error: run already holds a run: resume it instead of starting one there: "
                          "lisan-train --resume run")


# Every flag lisan-train documents, written out by hand.
FLAGS = [
    "--env", "--preset", "--out", "--resume", "--steps", "--seed", "--eval-every", "--eval-episodes",
    "--eval-max-steps", "--threads", "--no-obs-norm", "--quiet",
    # actor overrides
    "--hidden", "--coding", "--encoder-pop", "--decoder-pop", "--timesteps", "--threshold", "--current-decay",
    "--voltage-decay", "--reset", "--lateral", "--lateral-k", "--lateral-init-std", "--surrogate", "--surrogate-window",
    "--neuron-model", "--encoder-threshold", "--std-init", "--obs-clip",
    # TD3
    "--actor-lr", "--critic-lr", "--batch-size", "--gamma", "--tau", "--policy-delay", "--buffer-size",
    "--expl-noise", "--target-noise", "--noise-clip", "--start-steps", "--update-after", "--update-every",
    "--actor-lr-warmup", "--actor-delay", "--drive-penalty", "--poisson-anneal", "--recipe", "--seeds",
    # fixed-point fine-tuning
    "--fixed-point", "--init", "--fine-tune", "--critic-warmup", "--target",
]


def test_help(tmp_path):
    proc = lisan_train("--help", cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr == ""
    out = proc.stdout
    assert out.startswith("usage: lisan-train")
    documented = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", out))
    missing = [f for f in FLAGS if f not in documented]
    assert not missing, missing
    # and nothing the parser accepts is undocumented in this list
    assert documented - {"--help", "--version"} == set(FLAGS), documented.symmetric_difference(FLAGS)
    for preset in ("dan", "popsan", "popsan-sr", "popsan-li", "lisan", "popsan-ref"):
        assert preset in out
    for coding in ("pop-det", "pop-poisson", "pop-uniform"):
        assert coding in out


def test_in_process_matches_flags():
    """The parser maps each actor flag to the ActorConfig field of the same name."""
    import dataclasses

    from lisan_deploy.config import ActorConfig
    from lisan_deploy.cli.train import ACTOR_FLAGS, build_parser

    fields = {f.name for f in dataclasses.fields(ActorConfig)}
    assert set(ACTOR_FLAGS) <= fields
    args = build_parser().parse_args(["--voltage-decay", "0.75", "--hidden", "64", "32", "--lateral", "band"])
    assert (args.voltage_decay, args.hidden, args.lateral) == (0.75, [64, 32], "band")
    assert build_parser().parse_args([]).steps is None  # not given: the library's default (training/configure.py)


def test_lisan_train_offers_a_flag_for_every_actor_field_a_request_takes():
    from lisan_deploy.cli.train import ACTOR_FLAGS
    from lisan_deploy.training.configure import ACTOR_FIELDS

    assert sorted(ACTOR_FLAGS) == sorted(ACTOR_FIELDS)
