"""The native (C++) spiking recurrence: built once on first use, with the Python loop as the fallback.

`native_recurrence()` returns the compiled module of `csrc/spiking_recurrence.cpp` (functions `forward`
and `backward`, the same contract as `neurons.run_dynamics` and `SpikingRecurrence.backward`), or None
when it cannot be had: no C++ compiler, a failed build, or `LISAN_NATIVE=0` in the environment.

The build goes through `torch.utils.cpp_extension.load` into $TORCH_EXTENSIONS_DIR (default
~/.cache/torch_extensions), in a folder of its own keyed by the source and the toolchain (see
`build_key`), so that every checkout and environment sharing that cache builds each version once.

No process ever waits on a dead builder:

- builders of one key serialise on an OS file lock (`fcntl.flock` on `<folder>.lock`), which the kernel
  releases when its holder dies, however it dies (kill -9 included);
- each build runs in a private temporary folder (`<folder>.tmp-<pid>`), so torch's own lock file (which
  torch waits on forever) is only ever seen by its creator; the finished folder is renamed into place
  in one step, so a folder at the final name always holds a complete build;
- a temporary folder left by a killed builder is removed by the next one, under the lock.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Iterator

SOURCE = Path(__file__).with_name("csrc") / "spiking_recurrence.cpp"
NAME = "lisan_spiking_recurrence"
CFLAGS = ("-O3", "-march=native", "-ffp-contract=off")
_module = None
_tried = False


def native_disabled() -> bool:
    return os.environ.get("LISAN_NATIVE", "1").strip().lower() in ("0", "false", "no", "off")


def build_root() -> Path:
    """Where torch keeps JIT extensions: $TORCH_EXTENSIONS_DIR or its default (~/.cache/torch_extensions)."""
    from torch.utils import cpp_extension

    return Path(os.environ.get("TORCH_EXTENSIONS_DIR") or cpp_extension.get_default_build_root())


@contextlib.contextmanager
def build_lock(path: Path) -> Iterator[None]:
    """An exclusive OS lock on `path` (created if missing), held for the block. The kernel drops it when
    the holding process exits or is killed, so a waiter never waits on a dead holder."""
    import fcntl

    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # a live process is building this very kernel: wait for it, saying so
            print(f"lisan-deploy: waiting for another process building the native spiking kernel ({path})",
                  file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _import_extension(name: str, path: Path):
    import importlib.util

    import torch  # noqa: F401  (the extension links against libtorch: load it first)

    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compiler_version(compiler: str) -> str:
    """The first line of `compiler --version` ('' if it cannot be run: the build will say why)."""
    try:
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return ""
    return out.strip().splitlines()[0] if out.strip() else ""


def _cpu_model() -> str:
    # -march=native compiles for this CPU: a cache shared across machines must not mix them
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def toolchain(cflags=CFLAGS) -> dict:
    """Everything besides the source that decides the built library: compiler, torch, Python, CPU, flags."""
    import torch
    from torch.utils import cpp_extension

    compiler = os.environ.get("CXX", "c++")
    return {"compiler": compiler_version(compiler), "torch": torch.__version__,
            "torch_cuda": str(torch.version.cuda), "torch_cxx11_abi": str(torch._C._GLIBCXX_USE_CXX11_ABI),
            "python": sys.version, "abiflags": getattr(sys, "abiflags", ""), "machine": platform.machine(),
            "cpu": _cpu_model(), "cflags": list(cflags),
            "cpp_extension": hashlib.sha256(Path(cpp_extension.__file__).read_bytes()).hexdigest()[:16]}


def build_key(source_bytes: bytes, tools: dict) -> str:
    """The build folder's key: a hash of the source and the toolchain (`toolchain()`)."""
    h = hashlib.sha256(source_bytes)
    h.update(json.dumps(tools, sort_keys=True).encode())
    return h.hexdigest()[:16]


def load_extension(source: Path | None = None, name: str = NAME, cflags=CFLAGS):
    """Build (once per key) and import the extension `name` from `source` (default: SOURCE); raises if it
    cannot be built."""
    from torch.utils import cpp_extension

    # ninja may be installed into this interpreter's environment without being on PATH
    bindir = str(Path(sys.executable).parent)
    if bindir not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = bindir + os.pathsep + os.environ.get("PATH", "")

    source = Path(source if source is not None else SOURCE).resolve()
    root = build_root()
    root.mkdir(parents=True, exist_ok=True)
    tools = toolchain(cflags)
    final = root / f"{name}-{build_key(source.read_bytes(), tools)}"
    library = final / f"{name}.so"
    if library.is_file():  # complete by construction: folders reach this name only by rename
        return _import_extension(name, library)
    with build_lock(root / f"{final.name}.lock"):
        if library.is_file():  # built by the process we waited for
            return _import_extension(name, library)
        for stale in root.glob(f"{final.name}.tmp-*"):  # left by a killed builder (we hold the lock)
            shutil.rmtree(stale, ignore_errors=True)
        # tqdm.write: on a line of its own above any progress bar being drawn (and the bar redrawn below it)
        import time

        from tqdm import tqdm

        tqdm.write("lisan-deploy: building the native spiking kernel (once per source and toolchain, about a minute)",
                   file=sys.stderr)
        started = time.monotonic()
        private = root / f"{final.name}.tmp-{os.getpid()}"
        private.mkdir()
        try:
            (private / "toolchain.json").write_text(json.dumps(dict(tools, source=str(source)), indent=2) + "\n")
            module = cpp_extension.load(name=name, sources=[str(source)], extra_cflags=list(cflags),
                                        build_directory=str(private), verbose=False)
            if final.exists():  # an empty or foreign leftover at the final name
                shutil.rmtree(final)
            os.rename(private, final)
            tqdm.write(f"lisan-deploy: native spiking kernel built: done in {time.monotonic() - started:.0f} s",
                       file=sys.stderr)
        finally:
            shutil.rmtree(private, ignore_errors=True)
    return module


def native_recurrence():
    """The compiled module, or None (see the module docstring). Builds at most once per process."""
    global _module, _tried
    if native_disabled():
        return None
    if not _tried:
        _tried = True
        try:
            _module = load_extension()
        except Exception as exc:  # no compiler, headers or ninja: the Python loop does the same work
            warnings.warn(f"native spiking kernel unavailable ({type(exc).__name__}: {exc}); "
                          "using the Python implementation", RuntimeWarning, stacklevel=2)
            _module = None
    return _module
