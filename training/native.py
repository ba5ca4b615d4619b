"""The native (C++) spiking recurrence: built once on first use, with the Python loop as the fallback.

`native_recurrence()` returns the compiled module of `csrc/spiking_recurrence.cpp` (functions `forward`
and `backward`, the same contract as `neurons.run_dynamics` and `SpikingRecurrence.backward`), or None
when it cannot be had: no C++ compiler, a failed build, or `LISAN_NATIVE=0` in the environment. The
build goes through `torch.utils.cpp_extension.load` and is cached by torch (under
$TORCH_EXTENSIONS_DIR, default ~/.cache/torch_extensions) keyed by the source, so it costs about a
minute once per machine and source version.
"""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

SOURCE = Path(__file__).with_name("csrc") / "spiking_recurrence.cpp"
_module = None
_tried = False


def native_disabled() -> bool:
    return os.environ.get("LISAN_NATIVE", "1").strip().lower() in ("0", "false", "no", "off")


STALE_LOCK_S = 600  # a build takes about a minute; a lock this old was left by a killed process


def _remove_stale_lock(root: Path) -> None:
    """torch waits forever on the build lock of a build that was killed: remove it when stale."""
    import time

    for lock in root.glob("*/lisan_spiking_recurrence/lock"):
        try:
            if time.time() - lock.stat().st_mtime > STALE_LOCK_S:
                lock.unlink()
        except OSError:
            pass


def native_recurrence():
    """The compiled module, or None (see the module docstring). Builds at most once per process."""
    global _module, _tried
    if native_disabled():
        return None
    if not _tried:
        _tried = True
        try:
            from torch.utils import cpp_extension

            # ninja may be installed into this interpreter's environment without being on PATH
            bindir = str(Path(sys.executable).parent)
            if bindir not in os.environ.get("PATH", "").split(os.pathsep):
                os.environ["PATH"] = bindir + os.pathsep + os.environ.get("PATH", "")

            root = os.environ.get("TORCH_EXTENSIONS_DIR") or cpp_extension.get_default_build_root()
            _remove_stale_lock(Path(root))
            if not any(Path(root).glob("**/lisan_spiking_recurrence*.so")):
                print("lisan-deploy: building the native spiking kernel (once per machine, about a minute)",
                      file=sys.stderr, flush=True)
            _module = cpp_extension.load(
                name="lisan_spiking_recurrence", sources=[str(SOURCE)],
                extra_cflags=["-O3", "-march=native", "-ffp-contract=off"], verbose=False)
        except Exception as exc:  # no compiler, headers or ninja: the Python loop does the same work
            warnings.warn(f"native spiking kernel unavailable ({type(exc).__name__}: {exc}); "
                          "using the Python implementation", RuntimeWarning, stacklevel=2)
            _module = None
    return _module
