"""Shared by tests/test_run_*.py and tests/test_inspect_verify.py: one small exported actor per pytest
process, one closed-loop log of it, and subprocess helpers for the command-line tools.

Every artifact is built once per pytest process (cached here, in a temporary folder of the whole run),
whichever of those files asks first.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MODULES = {"lisan-run": "lisan_deploy.cli.run", "lisan-inspect": "lisan_deploy.cli.inspect",
           "lisan-verify": "lisan_deploy.cli.verify",
           "lisan-export": "lisan_deploy.cli.export", "lisan-train": "lisan_deploy.cli.train",
           "lisan-energy": "lisan_deploy.cli.energy",
           "lisan-import": "lisan_deploy.cli.import_", "lisan-netlist": "lisan_deploy.cli.netlist",
           "lisan-sweep": "lisan_deploy.cli.sweep", "lisan-report": "lisan_deploy.cli.report"}
_CACHE: dict = {}


def env_vars() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def start(prog: str, *args, cwd) -> subprocess.Popen:
    """The command-line tool `prog` as a user runs it (`python -m ...`), in `cwd`."""
    return subprocess.Popen([sys.executable, "-m", MODULES[prog], *map(str, args)], cwd=cwd, env=env_vars(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(p: subprocess.Popen, timeout: float = 180) -> SimpleNamespace:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()  # this test's own child, by its handle
        p.communicate()
        raise
    return SimpleNamespace(returncode=p.returncode, stdout=out, stderr=err)


def run(prog: str, *args, cwd, timeout: float = 180) -> SimpleNamespace:
    return finish(start(prog, *args, cwd=cwd), timeout)


def run_all(cases: dict, cwd, timeout: float = 240) -> dict:
    """Start every case {name: (prog, *args)} at once (their imports overlap), then collect them."""
    import time

    procs = {name: start(prog, *args, cwd=cwd) for name, (prog, *args) in cases.items()}
    deadline = time.monotonic() + timeout
    try:
        return {name: finish(p, max(1.0, deadline - time.monotonic())) for name, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


def error_lines(stderr: str) -> list[str]:
    # MuJoCo itself warns about a deprecated attribute when it compiles HalfCheetah: not ours to judge.
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith("WARNING: compiler attribute")]


def assert_one_line_error(res, prog: str, *fragments: str) -> str:
    assert res.returncode not in (0, None), (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr and "Traceback" not in res.stdout, res.stderr
    lines = error_lines(res.stderr)
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"{prog}: error: "), lines[0]
    for f in fragments:
        assert f.lower() in lines[0].lower(), (f, lines[0])
    return lines[0]


def exported(tmp_path_factory) -> SimpleNamespace:
    """A small `lisan` actor for Hopper-v5 (11 -> 32, 32 -> 3), its checkpoint, int8 netlist and integer ONNX."""
    if "exported" in _CACHE:
        return _CACHE["exported"]
    import torch

    from lisan_deploy.config import preset_config
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic

    d = tmp_path_factory.mktemp("lisan_run")
    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", obs_dim=11, act_dim=3, act_limit=1.0, hidden=(32, 32)))
    actor.obs_norm.update(np.random.default_rng(0).normal(0, 1, (200, 11)))
    ckpt = d / "hopper.pt"
    save_torch_atomic(actor_checkpoint(actor, "Hopper-v5", 0, 0), ckpt)
    res = run("lisan-export", ckpt, "--int8", "--calibration-episodes", 1, "--max-steps", 30, "--out-dir", d / "out",
              "--quiet", cwd=d)
    assert res.returncode == 0, res.stderr
    netlist, onnx = d / "out" / "hopper.int8.netlist.json", d / "out" / "hopper.int8.onnx"
    assert netlist.is_file() and onnx.is_file(), res.stdout
    _CACHE["exported"] = SimpleNamespace(dir=d, ckpt=ckpt, netlist=netlist, onnx=onnx)
    return _CACHE["exported"]


def logged_runs(tmp_path_factory) -> SimpleNamespace:
    """`lisan-run --env hopper --episodes 2 --max-steps 60 --json`, once with each backend."""
    if "runs" in _CACHE:
        return _CACHE["runs"]
    ex = exported(tmp_path_factory)
    common = (ex.netlist, "--env", "hopper", "--episodes", 2, "--max-steps", 60, "--json")
    res = run_all({"numpy": ("lisan-run", *common, "--log", ex.dir / "numpy.mcap"),
                   "onnx": ("lisan-run", *common, "--backend", "onnx", "--log", ex.dir / "onnx.mcap")}, cwd=ex.dir)
    for name, r in res.items():
        assert r.returncode == 0, (name, r.stderr)
    _CACHE["runs"] = SimpleNamespace(ex=ex, numpy=ex.dir / "numpy.mcap", onnx=ex.dir / "onnx.mcap",
                                     report=json.loads(res["numpy"].stdout),
                                     onnx_report=json.loads(res["onnx"].stdout))
    return _CACHE["runs"]


def read_mcap(path) -> SimpleNamespace:
    """Everything in an MCAP file through the mcap library's own indexed reader (CRCs checked)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        messages = [(channel.topic, schema.name if schema else None, m.log_time, m.publish_time, m.sequence,
                     bytes(m.data)) for schema, channel, m in reader.iter_messages(log_time_order=False)]
        attachments = [(a.name, a.media_type, a.log_time, a.create_time, bytes(a.data))
                       for a in reader.iter_attachments()]
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return SimpleNamespace(header=header, summary=summary, messages=messages, attachments=attachments,
                           metadata=metadata)


def perturbed_onnx(tmp_path_factory):
    """(netlist, path): the exported netlist with the first layer's weights negated, as an integer ONNX model."""
    if "perturbed" in _CACHE:
        return _CACHE["perturbed"]
    from dataclasses import replace

    from lisan_deploy.exporters.onnx_int import build_integer_onnx
    from lisan_deploy.netlist import load_netlist

    ex = exported(tmp_path_factory)
    netlist = load_netlist(ex.netlist)
    first = netlist.layers[0]
    weights = np.clip(-first.weights.astype(np.int16), -127, 127).astype(np.int8)
    assert np.any(weights != first.weights)
    perturbed = replace(netlist, layers=(replace(first, weights=weights), *netlist.layers[1:]))
    path = ex.dir / "perturbed.int8.onnx"
    path.write_bytes(build_integer_onnx(perturbed).SerializeToString())
    _CACHE["perturbed"] = (perturbed, path)
    return _CACHE["perturbed"]


def copy_log(src, dst, *, attachment=True, metadata_changes=None, attachment_data=None) -> None:
    """Rewrite a log record by record with the mcap library, optionally without its attachment or altered."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header, summary = reader.get_header(), reader.get_summary()
        attachments, metadata = list(reader.iter_attachments()), list(reader.iter_metadata())
        messages = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile=header.profile, library=header.library)
        sids = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        cids = {c.id: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id])
                for c in summary.channels.values()}
        for m in metadata:
            w.add_metadata(m.name, dict(m.metadata, **(metadata_changes or {})))
        if attachment:
            for a in attachments:
                w.add_attachment(a.log_time, a.create_time, a.name, a.media_type,
                                 a.data if attachment_data is None else attachment_data)
        for _, channel, m in messages:
            w.add_message(cids[channel.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()


def export_untrained(tmp_path: Path, env_id: str, obs_dim: int, act_dim: int, act_limit: float, name: str):
    """An untrained lisan actor (hidden 8-8) of `env_id`'s sizes as name.pt, exported by lisan-export
    (--int8, one calibration episode of 10 steps, no ONNX) to name.int8.netlist.json; the export's result."""
    import torch

    from lisan_deploy.config import preset_config
    from lisan_deploy.training.actor import build_actor
    from lisan_deploy.training.checkpoint import actor_checkpoint, save_torch_atomic

    torch.manual_seed(0)
    actor = build_actor(preset_config("lisan", obs_dim=obs_dim, act_dim=act_dim, act_limit=act_limit, hidden=(8, 8)))
    save_torch_atomic(actor_checkpoint(actor, env_id, 0, 0), tmp_path / f"{name}.pt")
    return run("lisan-export", tmp_path / f"{name}.pt", "--int8", "--calibration-episodes", 1, "--max-steps", 10,
               "--no-onnx", "--quiet", cwd=tmp_path)
