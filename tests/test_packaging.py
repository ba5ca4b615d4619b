"""The wheel holds every package of the repository under its installed name, with the C++ sources and
the JSON schema, and neither it nor an editable install (`make setup`) prints a warning.

Both build from a copy of the files git tracks or would track, with this environment's setuptools
(no build isolation, no index), so that they take seconds. .ci/wheel-check.sh installs the wheel
into a fresh environment and runs the commands from it.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The repository's folders and the names they install as (pyproject.toml's package-dir).
MAPPING = {"lisan_deploy": "lisan_deploy", "training": "lisan_deploy/training",
           "exporters": "lisan_deploy/exporters", "runtime": "lisan_deploy/runtime"}


def source_copy(dest: Path) -> Path:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs the git checkout")
    import setuptools

    if int(setuptools.__version__.split(".")[0]) < 77:  # pyproject.toml's build-system requirement
        pytest.skip(f"builds with this environment's setuptools, {setuptools.__version__}: pyproject.toml needs >= 77")
    listed = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                            check=True, capture_output=True).stdout.decode()
    for name in filter(None, listed.split("\0")):
        if (ROOT / name).is_file() and not name.startswith(("examples/", "benchmarks/", "docs/", "tests/")):
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def expected_files() -> list[str]:
    """Every module, C++ source and JSON file of the installed folders, as the wheel names it."""
    return sorted(f"{installed}/{f.relative_to(ROOT / folder).as_posix()}"
                  for folder, installed in MAPPING.items() for f in (ROOT / folder).rglob("*")
                  if f.suffix in (".py", ".cpp", ".json") and "__pycache__" not in f.parts)


def test_every_package_folder_is_found():
    """Every folder holding an __init__.py is a package of the wheel (the check is against the file list)."""
    folders = {p.parent.relative_to(ROOT).as_posix()
               for folder in MAPPING for p in (ROOT / folder).rglob("__init__.py")}
    assert {"lisan_deploy/report", "lisan_deploy/fixedpoint", "training", "exporters", "runtime"} <= folders
    files = expected_files()
    for data in ("lisan_deploy/training/csrc/spiking_recurrence.cpp", "lisan_deploy/schemas/netlist.schema.json"):
        assert data in files


def test_wheel_holds_every_package_and_data_file_and_builds_quietly(tmp_path):
    src = source_copy(tmp_path / "src")
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                          "-w", str(tmp_path / "dist"), str(src)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout + out.stderr == "", out.stdout + out.stderr  # no warning, nothing at all
    (wheel,) = (tmp_path / "dist").glob("lisan_deploy-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    missing = [f for f in expected_files() if f not in names]
    assert not missing, f"not in the wheel: {missing}"
    assert not [n for n in names if n.split("/")[0] in ("training", "exporters", "runtime", "tests")]


def test_editable_build_raises_no_warning(tmp_path):
    """What `pip install -e` runs, with every warning an error (setup.py leaves out one notice only)."""
    src = source_copy(tmp_path / "src")
    code = "from setuptools import build_meta; build_meta.build_editable(%r)" % str(tmp_path / "dist")
    out = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=src, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Warning" not in out.stderr, out.stderr
    assert list((tmp_path / "dist").glob("lisan_deploy-*.whl"))
