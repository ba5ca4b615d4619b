"""The environment is the lock's: every figure is measured under constraints.txt, which `make setup`
(and so CI) installs with. A version that drifted (an install without the lock) fails here, before a
figure measured under it is mistaken for the project's."""

from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

LOCK = Path(__file__).resolve().parents[1] / "constraints.txt"


def locked() -> dict[str, str]:
    pins = {}
    for line in LOCK.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            req = Requirement(line)
            (spec,) = req.specifier
            assert spec.operator == "==", line
            pins[req.name] = spec.version
    return pins


def test_lock_pins_the_figures_dependencies():
    pins = {k.lower(): v for k, v in locked().items()}
    for name in ("numpy", "torch", "mujoco", "gymnasium", "onnxruntime", "onnx", "mcap"):
        assert name in pins, name


def test_installed_versions_are_the_locked_ones():
    drift = []
    for name, version in locked().items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue  # an optional extra not installed here
        if installed.split("+")[0] != version:
            drift.append(f"{name} {installed} (lock {version})")
    assert not drift, "installed without the lock (make setup uses it): " + ", ".join(drift)
