"""Every console script as a user runs it: `--version` prints `prog <version>`; `--help` ends with examples
of that very command, and states each default once (no `(default: None)`, no doubled default)."""

import re

import pytest

from _lisan_run_common import MODULES, run_all
from lisan_deploy import __version__


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    cwd = tmp_path_factory.mktemp("help")
    cases = {}
    for prog in MODULES:
        cases[(prog, "--version")] = (prog, "--version")
        cases[(prog, "--help")] = (prog, "--help")
    cases[("lisan-import", "popsan --help")] = ("lisan-import", "popsan", "--help")
    return run_all(cases, cwd=cwd)


def test_every_command_has_a_version(outputs):
    for prog in MODULES:
        res = outputs[(prog, "--version")]
        assert res.returncode == 0 and res.stdout == f"{prog} {__version__}\n", (prog, res.stdout, res.stderr)


@pytest.mark.parametrize("prog", sorted(MODULES))
def test_help_shows_examples_and_each_default_once(outputs, prog):
    res = outputs[(prog, "--help")]
    assert res.returncode == 0 and res.stderr == "", res.stderr
    out = res.stdout
    assert "--version" in out
    assert "\nexamples:\n" in out, out
    examples = out.split("\nexamples:\n", 1)[1].splitlines()
    assert examples and all(line.startswith(f"  {prog} ") for line in examples if line.strip()), examples
    flat = re.sub(r"\s+", " ", out)
    assert "(default: None)" not in flat and "(default: False)" not in flat, flat
    for help_text in re.split(r" (?=-{1,2}[a-z])", flat):  # one flag's help: at most one stated default
        assert len(re.findall(r"\(default", help_text)) <= 1, help_text


def test_train_actor_flags_state_their_default_once(outputs):
    flat = re.sub(r"\s+", " ", outputs[("lisan-train", "--help")].stdout)
    assert "hidden layer sizes (default: 256 256)" in flat
    assert "(default 256 256) (default" not in flat and "256 256) (default: None)" not in flat


def test_subcommand_help_has_examples(outputs):
    res = outputs[("lisan-import", "popsan --help")]
    assert res.returncode == 0 and "examples:\n  lisan-import popsan " in res.stdout, res.stdout
