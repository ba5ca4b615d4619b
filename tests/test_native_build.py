"""Building the native kernel (training/native.py): no process ever waits on a dead builder, and the shared
cache (~/.cache/torch_extensions) builds each source and toolchain once.

The builds here compile a tiny Python extension (Python.h only, about a second) through the same code path
as the spiking kernel, into a private $TORCH_EXTENSIONS_DIR; the builder that is killed is made to hang
in its compiler (a `c++` wrapper that sleeps), so the kill always lands inside the build.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

from _lisan_run_common import ROOT
from _processes import kill_family

pytestmark = pytest.mark.skipif(shutil.which(os.environ.get("CXX", "c++")) is None, reason="no C++ compiler")

TINY = textwrap.dedent("""\
    #include <Python.h>
    static struct PyModuleDef def = {PyModuleDef_HEAD_INIT, "lisan_spiking_recurrence", nullptr, -1, nullptr};
    PyMODINIT_FUNC PyInit_lisan_spiking_recurrence(void) {
        PyObject *m = PyModule_Create(&def);
        PyModule_AddIntConstant(m, "VARIANT", %d);
        return m;
    }
    """)

DRIVER = textwrap.dedent("""\
    import sys
    from pathlib import Path
    import lisan_deploy.training.native as native
    native.SOURCE = Path(sys.argv[1])  # the tiny extension in place of the kernel, through the same path
    print("loaded", getattr(native.native_recurrence(), "VARIANT", None))
    """)


def tiny_source(folder, variant: int):
    path = folder / f"tiny{variant}.cpp"
    path.write_text(TINY % variant)
    return path


def environment(cache, **extra):
    return dict(os.environ, PYTHONPATH=str(ROOT), TORCH_EXTENSIONS_DIR=str(cache), **extra)


def build(source, cache, timeout=120, **extra):
    return subprocess.run([sys.executable, "-c", DRIVER, str(source)], env=environment(cache, **extra),
                          capture_output=True, text=True, timeout=timeout)


def test_a_builder_killed_mid_build_leaves_nothing_to_wait_on(tmp_path):
    cache = tmp_path / "cache"
    source = tiny_source(tmp_path, 1)
    # A compiler that answers version queries and hangs on compiling: the build is stuck in it.
    real = shutil.which(os.environ.get("CXX", "c++"))
    hang = tmp_path / "hanging-c++"
    hang.write_text(f'#!/bin/sh\nfor a in "$@"; do [ "$a" = "-c" ] && exec sleep 600; done\nexec {real} "$@"\n')
    hang.chmod(0o755)
    builder = subprocess.Popen([sys.executable, "-c", DRIVER, str(source)], env=environment(cache, CXX=str(hang)),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not list(cache.glob("**/*.ninja")):  # torch has taken its lock and written its build file
            assert builder.poll() is None, builder.communicate()
            assert time.monotonic() < deadline, "the build did not start"
            time.sleep(0.05)
        time.sleep(0.5)
        assert list(cache.glob("**/lock")), "torch's build lock should be held by the hanging build"
    finally:
        kill_family(builder.pid)  # this test's own builder, ninja and the hanging compiler: kill -9
        builder.communicate()

    # The next build neither waits on the dead one's lock nor finds a half-built folder.
    res = build(source, cache, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["loaded", "1"]
    assert not list(cache.glob("*.tmp-*")), "the dead builder's private folder is cleared"
    assert not list(cache.glob("**/lock"))


def test_a_live_builder_is_waited_for_and_its_build_reused(tmp_path):
    cache = tmp_path / "cache"
    source = tiny_source(tmp_path, 2)
    first = build(source, cache)
    assert first.returncode == 0, first.stderr
    assert "building the native spiking kernel" in first.stderr
    again = build(source, cache)
    assert again.returncode == 0, again.stderr
    assert again.stdout.split() == ["loaded", "2"]
    assert "building" not in again.stderr  # built once, then imported


def test_each_source_and_toolchain_builds_once_in_a_shared_cache(tmp_path):
    """Two checkouts (two versions of the source) and two compilers share one cache: each combination
    builds once, in a folder of its own, says so, and is reused afterwards (not rebuilt in turn)."""
    cache = tmp_path / "cache"
    a, b = tiny_source(tmp_path, 3), tiny_source(tmp_path, 4)
    real = shutil.which(os.environ.get("CXX", "c++"))
    other = tmp_path / "other-c++"  # another compiler version (the same binary underneath)
    other.write_text('#!/bin/sh\n[ "$1" = "--version" ] && { echo "c++ (other) 99.0.0"; exit 0; }\n'
                     f'exec {real} "$@"\n')
    other.chmod(0o755)
    first = {}
    for label, source, extra in [("a", a, {}), ("b", b, {}), ("a-other", a, {"CXX": str(other)})]:
        res = build(source, cache, **extra)
        assert res.returncode == 0, res.stderr
        assert res.stdout.split() == ["loaded", "4" if label == "b" else "3"], res.stderr
        assert res.stderr.count("building the native spiking kernel (once per source and toolchain") == 1, \
            (label, res.stderr)
        first[label] = res
    folders = sorted(p for p in cache.iterdir() if p.is_dir())
    assert len(folders) == 3 and all(p.name.startswith("lisan_spiking_recurrence-") for p in folders)
    libraries = {p: p.joinpath("lisan_spiking_recurrence.so").stat().st_mtime_ns for p in folders}
    for source, extra in [(a, {}), (b, {}), (a, {"CXX": str(other)})]:
        res = build(source, cache, **extra)
        assert res.returncode == 0 and "building" not in res.stderr, res.stderr
    assert {p: p.joinpath("lisan_spiking_recurrence.so").stat().st_mtime_ns for p in folders} == libraries


def test_the_build_key_covers_source_and_toolchain():
    from lisan_deploy.training.native import build_key, toolchain

    tools = toolchain()
    assert {"compiler", "torch", "python", "cflags", "cpu"} <= set(tools)
    assert tools["compiler"]  # the compiler's own version line
    key = build_key(b"source", tools)
    assert key == build_key(b"source", dict(tools))
    assert key != build_key(b"source 2", tools)
    for field in ("compiler", "torch", "python"):
        assert key != build_key(b"source", dict(tools, **{field: tools[field] + "x"})), field


def test_a_build_under_a_progress_bar_says_so_on_lines_of_its_own_and_says_when_it_is_done(tmp_path):
    """The first build happens under lisan-train's progress bar: the message is not glued to the bar, and a
    line says when the build is done and how long it took."""
    driver = DRIVER.replace("print(\"loaded\"", "from tqdm import tqdm\nbar = tqdm(total=10, file=sys.stderr)\n"
                                                "bar.update(3)\nprint(\"loaded\"") + "bar.close()\n"
    res = subprocess.run([sys.executable, "-c", driver, str(tiny_source(tmp_path, 5))],
                         env=environment(tmp_path / "cache"), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.split() == ["loaded", "5"], res.stderr
    lines = [line.split("\r")[-1].rstrip() for line in res.stderr.split("\n")]  # what a terminal shows per line
    building = [i for i, line in enumerate(lines) if "building the native spiking kernel" in line]
    assert len(building) == 1, res.stderr
    assert lines[building[0]].startswith("lisan-deploy: building"), lines[building[0]]  # not after a bar
    done = [line for line in lines[building[0] + 1:] if line.startswith("lisan-deploy: native spiking kernel built")]
    assert len(done) == 1 and done[0].endswith(" s") and "done in " in done[0], res.stderr
