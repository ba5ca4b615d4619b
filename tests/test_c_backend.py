"""The generated C engine (runtime/c_codegen.py, runtime/c_backend.py) is bit-exact with the numpy engine.

For every export configuration that the integer ONNX tests cover (presets, codings, T = 1, 5, 8, 8 and 4
bits, saturating layers) and 2 and 6 bits, every observation integer, encoder output, spike, count,
pre-activation, action_int and action bit of the compiled C at batch 1 equals Engine.run(record=True)
on thousands of observations (the ONNX tests tie the engine to the integer ONNX model, so the C equals
that too). The source compiles warning-free (-Wall -Wextra -pedantic -Werror) with gcc, clang and the
Arm embedded toolchain where installed; `lisan-run --backend c` writes the numpy backend's log.
"""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from _lisan_run_common import assert_one_line_error, exported, read_mcap, run_all
from lisan_deploy.errors import LisanError
from lisan_deploy.exporters import build_netlist, spec_from_actor
from lisan_deploy.fixedpoint import STATE_MAX
from lisan_deploy.runtime import Engine
from lisan_deploy.runtime.c_backend import CFLAGS, CBackend, compile_c
from lisan_deploy.runtime.c_codegen import generate_c
from _actors import CASES, make_actor, observations, saturating

pytestmark = [pytest.mark.filterwarnings("ignore:overflow encountered in multiply:RuntimeWarning"),
              pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")]


@pytest.fixture(autouse=True)
def private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LISAN_C_CACHE", str(tmp_path_factory.getbasetemp() / "c-cache"))


def assert_c_equals_engine(net, obs):
    chash = net.to_dict()["content_hash"]
    got = CBackend(net, chash).run(obs)
    want = Engine(net).run(obs, record=True)
    pairs = {"action": (got.action, want.action), "action_int": (got.action_int, want.action_int),
             "obs_int": (got.obs_int, want.obs_int), "counts": (got.counts, want.counts),
             "pre_activation": (got.pre_activation, want.pre_activation), "encoder": (got.encoder, want.encoder)}
    pairs.update({f"spikes_{i}": (g, w) for i, (g, w) in enumerate(zip(got.spikes, want.spikes))})
    for name, (g, w) in pairs.items():
        assert g.shape == w.shape, (name, g.shape, w.shape)
        if not np.array_equal(g, w):
            bad = np.argwhere(g != w)
            pytest.fail(f"{name} differs at {len(bad)} places, first {bad[0].tolist()}: c {g[tuple(bad[0])]} "
                        f"engine {w[tuple(bad[0])]}")
    assert got.action.dtype == np.float32 and got.action_int.dtype == np.int32
    return want


@pytest.mark.parametrize("bits", [8, 4])
@pytest.mark.parametrize("preset,kw", CASES, ids=[f"{p}-{'-'.join(f'{k}={v}' for k, v in kw.items())}"
                                                  for p, kw in CASES])
def test_c_equals_the_engine(hopper_obs, preset, kw, bits):
    net = build_netlist(spec_from_actor(make_actor(preset, **kw)), bits, {"preset": preset, "env_id": "Hopper-v5"})
    obs = observations(net, hopper_obs, seed=bits)
    assert obs.shape[0] > 2500
    want = assert_c_equals_engine(net, obs)
    assert 0 < want.spikes[0].mean() < 1 and len(np.unique(want.action_int)) > 20


@pytest.mark.parametrize("bits", [2, 6])
def test_c_equals_the_engine_at_other_widths(hopper_obs, bits):
    net = build_netlist(spec_from_actor(make_actor("lisan", hot=True)), bits,
                        {"preset": "lisan", "env_id": "Hopper-v5"})
    assert_c_equals_engine(net, observations(net, hopper_obs, seed=bits))


@pytest.mark.parametrize("preset,changes", [("popsan-sr", {}), ("lisan", {}), ("popsan", {"voltage_decay": 0})])
def test_c_equals_the_engine_when_states_saturate(hopper_obs, preset, changes):
    net = build_netlist(spec_from_actor(make_actor(preset)), 8, {"preset": preset, "env_id": "Hopper-v5"})
    sat = saturating(net, 7, **changes)
    want = assert_c_equals_engine(sat, observations(sat, hopper_obs, n_random=1000))
    assert (np.abs(want.currents[0]) == STATE_MAX).any() and (want.volts[0] == STATE_MAX).any()


COMPILERS = {
    "gcc": ["gcc"],
    "clang": ["clang"],
    "arm-none-eabi-gcc (Cortex-M7)": ["arm-none-eabi-gcc", "-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16",
                                      "-mfloat-abi=hard"],
}


@pytest.mark.parametrize("compiler", list(COMPILERS))
def test_the_source_compiles_warning_free(tmp_path, compiler):
    cmd = COMPILERS[compiler]
    if shutil.which(cmd[0]) is None:
        pytest.skip(f"{cmd[0]} is not installed")
    for preset, kw in (("lisan", {}), ("popsan", {"coding": "pop"}), ("popsan-sr", {"timesteps": 1})):
        net = build_netlist(spec_from_actor(make_actor(preset, **kw)), 8, {"preset": preset, "env_id": "Hopper-v5"})
        code = generate_c(net, net.to_dict()["content_hash"])
        (tmp_path / "lisan_actor.c").write_text(code.source)
        (tmp_path / "lisan_actor.h").write_text(code.header)
        res = subprocess.run([*cmd, *CFLAGS, "-c", "-o", str(tmp_path / "a.o"), str(tmp_path / "lisan_actor.c")],
                             capture_output=True, text=True)
        assert res.returncode == 0 and res.stderr == "", (preset, res.stderr[:2000])
        assert "float" not in code.source.split("int lisan_infer")[1].split("round_half_even(u)")[1].split(
            "action[i] =")[0], "no floating point between the quantized observation and action_int"


def test_generated_code_carries_its_netlist_and_no_injected_text(tmp_path):
    net = build_netlist(spec_from_actor(make_actor("lisan")), 8,
                        {"preset": "lisan */ int evil; /*", "env_id": "Hopper-v5\n#include <x>"})
    chash = net.to_dict()["content_hash"]
    code = generate_c(net, chash)
    assert code.source.count("*/") == code.source.count("/*") and "#include <x>" not in code.source
    assert "int evil;" not in code.source and chash.split(":")[1] in code.header  # reduced to a harmless comment
    assert f'lisan_netlist_sha256[65] = "{chash.split(":")[1]}"' in code.source
    with pytest.raises(LisanError, match="header name"):
        generate_c(net, chash, "x.h\"\n#include <evil.h")


def test_a_compiler_failure_is_one_line(tmp_path):
    net = build_netlist(spec_from_actor(make_actor("popsan")), 8, {"preset": "popsan", "env_id": "Hopper-v5"})
    code = generate_c(net, net.to_dict()["content_hash"])
    broken = type(code)(code.source + "\nthis is not C;\n", code.header, code.content_hash)
    with pytest.raises(LisanError, match=r"^the C compiler failed: .*error") as e:
        compile_c(broken, shutil.which("cc") or shutil.which("gcc"), tmp_path / "lib.so")
    assert "\n" not in str(e.value) and not (tmp_path / "lib.so").exists()


def test_lisan_run_backend_c_writes_the_numpy_backends_log(tmp_path_factory):
    ex = exported(tmp_path_factory)
    common = ("lisan-run", ex.netlist, "--env", "hopper", "--episodes", 2, "--max-steps", 120, "--json", "--force")
    res = run_all({"numpy": (*common, "--log", ex.dir / "cmp-numpy.mcap"),
                   "c": (*common, "--backend", "c", "--log", ex.dir / "cmp-c.mcap")}, cwd=ex.dir)
    assert res["numpy"].returncode == 0 and res["c"].returncode == 0, res["c"].stderr
    a, b = read_mcap(ex.dir / "cmp-numpy.mcap"), read_mcap(ex.dir / "cmp-c.mcap")
    assert a.metadata["lisan-run"]["backend"] == "numpy" and b.metadata["lisan-run"]["backend"] == "c"
    strip = lambda m: {k: v for k, v in m.items() if k != "backend"}  # noqa: E731
    assert strip(a.metadata["lisan-run"]) == strip(b.metadata["lisan-run"])
    assert [(t, d) for t, *_, d in a.messages] == [(t, d) for t, *_, d in b.messages]


def test_no_compiler_is_one_line(tmp_path_factory, tmp_path):
    ex = exported(tmp_path_factory)
    empty = tmp_path / "bin"
    empty.mkdir()  # a PATH with no compiler on it
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.run", str(ex.netlist), "--backend", "c",
                          "--no-log", "--max-steps", "5"], capture_output=True, text=True, cwd=tmp_path,
                         env={"PATH": str(empty), "HOME": str(tmp_path), "CC": ""})
    line = assert_one_line_error(res, "lisan-run")
    assert line == ("lisan-run: error: the c backend needs a C compiler: none found (set CC, or install gcc or clang), "
                    f"and no cached build of this netlist for this CPU in {tmp_path / '.cache' / 'lisan-deploy' / 'c'}")


def test_no_code_for_a_netlist_whose_bounds_do_not_prove_int32(tmp_path):
    import dataclasses

    net = build_netlist(spec_from_actor(make_actor("popsan")), 8, {"preset": "popsan", "env_id": "Hopper-v5"})
    bad = dataclasses.replace(net, bounds=dict(net.bounds, ok=False))
    with pytest.raises(LisanError, match="bound analysis"):
        generate_c(bad, net.to_dict()["content_hash"])


def test_lisan_export_c_writes_a_source_that_includes_its_header(tmp_path_factory, tmp_path):
    ex = exported(tmp_path_factory)
    res = subprocess.run([sys.executable, "-m", "lisan_deploy.cli.export", str(ex.ckpt), "--int8", "--c", "--no-onnx",
                          "--out-dir", str(tmp_path), "--quiet", "--calibration-episodes", "1", "--max-steps", "20"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    src, hdr = tmp_path / "hopper.int8.c", tmp_path / "hopper.int8.h"
    assert '#include "hopper.int8.h"' in src.read_text() and "LISAN_NETLIST_SHA256" in hdr.read_text()
    cc = shutil.which("cc") or shutil.which("gcc")
    ok = subprocess.run([cc, *CFLAGS, "-c", "-o", str(tmp_path / "a.o"), str(src)], capture_output=True, text=True)
    assert ok.returncode == 0 and ok.stderr == "", ok.stderr


def test_cc_naming_no_compiler_is_refused_and_no_compiler_uses_the_cached_build(tmp_path_factory, tmp_path):
    ex = exported(tmp_path_factory)
    empty = tmp_path / "bin"
    empty.mkdir()  # a PATH with no compiler on it
    cache = tmp_path / "cache"

    def lisan_run(path, cc, log=None):
        env = {"PATH": path, "HOME": str(tmp_path), "CC": cc, "LISAN_C_CACHE": str(cache)}
        out = ["--log", str(log), "--json"] if log else ["--no-log"]
        return subprocess.run([sys.executable, "-m", "lisan_deploy.cli.run", str(ex.netlist), "--env", "hopper",
                               "--backend", "c", "--max-steps", "20", *out], capture_output=True, text=True,
                              cwd=tmp_path, env=env)

    import os

    path = os.environ["PATH"]
    line = assert_one_line_error(lisan_run(path, "/nonexistent"), "lisan-run", "CC=/nonexistent", "no such C compiler")
    assert "unset CC" in line
    assert not cache.exists()  # refused before anything was built
    assert_one_line_error(lisan_run(str(empty), ""), "lisan-run", "needs a C compiler", "no cached build")
    built = lisan_run(path, "", tmp_path / "built.mcap")  # builds into the cache, recording what it was built from
    assert built.returncode == 0, built.stderr
    assert len(list(cache.glob("*/build.json"))) == 1
    cached = lisan_run(str(empty), "", tmp_path / "cached.mcap")  # no compiler at all: the cached build runs
    assert cached.returncode == 0, cached.stderr
    assert json.loads(cached.stdout)["episodes"] == json.loads(built.stdout)["episodes"]
    record = next(cache.glob("*/build.json"))
    record.write_text(record.read_text().replace('"cpu": "', '"cpu": "another '))  # built for another CPU
    assert_one_line_error(lisan_run(str(empty), ""), "lisan-run", "needs a C compiler", "no cached build")
