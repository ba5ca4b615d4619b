"""The deployment side (lisan_deploy/, runtime/) imports and runs with torch unavailable."""

from __future__ import annotations

import json
import subprocess
import sys

import torch

from lisan_deploy.training.actor_spec import spec_from_actor
from lisan_deploy.config import preset_config
from lisan_deploy.netlist import build_netlist, save_netlist
from lisan_deploy.training.actor import build_actor

BLOCK_TORCH = "import sys; sys.modules['torch'] = None\n"


def test_lisan_run_without_torch(tmp_path):
    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", obs_dim=11, act_dim=3, hidden=(16, 16)))
    path = tmp_path / "a.int8.netlist.json"
    save_netlist(build_netlist(spec_from_actor(actor), 8, {"preset": "lisan", "env_id": "Hopper-v5"}), path)
    code = BLOCK_TORCH + (
        "from lisan_deploy.cli.run import main\n"
        f"raise SystemExit(main([{str(path)!r}, '--max-steps', '20', '--json', "
        f"'--log', {str(tmp_path / 'r.mcap')!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["episodes"][0]["length"] >= 1
    code = BLOCK_TORCH + (
        "import torch\n")  # the block itself works: importing torch fails
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode != 0
    code = BLOCK_TORCH + (
        "from lisan_deploy.cli.inspect import main as inspect\n"
        "from lisan_deploy.cli.energy import main as energy\n"
        f"assert inspect([{str(tmp_path / 'r.mcap')!r}, '--json']) == 0\n"
        f"assert energy([{str(path)!r}, '--log', {str(tmp_path / 'r.mcap')!r}, "
        "'--control-rate', '125', '--json']) == 0\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_lisan_report_without_torch(tmp_path):
    code = BLOCK_TORCH + (
        "from lisan_deploy.cli.report import main\n"
        f"raise SystemExit(main(['--neurons', {str(tmp_path / 'fig2.png')!r}]))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig2.png").stat().st_size > 0


def test_train_and_export_answer_help_version_and_bad_flags_without_torch_or_onnx():
    # Their parsers are plain data (lisan_deploy/config.py); the packages' APIs load on first use.
    block = "import sys; sys.modules['torch'] = None; sys.modules['onnx'] = None\n"
    for module, argv, code in [("lisan_deploy.cli.train", ["--version"], 0),
                               ("lisan_deploy.cli.train", ["--help"], 0),
                               ("lisan_deploy.cli.train", ["--seed", "-1"], 2),
                               ("lisan_deploy.cli.train", ["--fine-tune", "sideways"], 2),
                               ("lisan_deploy.cli.export", ["--version"], 0),
                               ("lisan_deploy.cli.export", ["x.pt", "--max-steps", "0"], 2)]:
        script = block + (f"import runpy, sys; sys.argv = ['x', *{argv!r}]; "
                          f"runpy.run_module({module!r}, run_name='__main__')")
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
        assert r.returncode == code, (module, argv, r.stderr)
        assert "Traceback" not in r.stderr and ("usage:" in r.stdout) == (argv == ["--help"]), (module, argv, r.stderr)
        if code == 2:  # argparse's refusal: one line naming the flag
            assert len(r.stderr.splitlines()) == 1 and " error: argument " in r.stderr, (module, argv, r.stderr)
    import lisan_deploy.training as training  # the API itself still loads, on first use
    assert training.build_actor is build_actor
