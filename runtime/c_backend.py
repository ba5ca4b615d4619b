"""`lisan-run --backend c`: the generated C (c_codegen.py) compiled into a shared library and run by ctypes.

The library is cached under $LISAN_C_CACHE (default ~/.cache/lisan-deploy/c), one folder per netlist
content hash and compiler (its path and `--version` line), so a netlist compiles once per compiler. Each
folder's build.json records the CPU, flags and source hash it was built for: where no compiler is
installed, a cached build that matches them is used. $CC, where set, must name a compiler (never replaced
by another).
A build runs in a fresh temporary folder of its own and is renamed into place when complete: two
builders never wait on each other (the second rename replaces an identical file), and a killed build
leaves only its temporary folder, which nothing waits on.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from lisan_deploy.errors import LisanError
from lisan_deploy.netlist import Netlist

from .c_codegen import HEADER_NAME, generate_c
from .engine import Engine, EngineResult

CFLAGS = ("-std=c99", "-O3", "-ffp-contract=off", "-Wall", "-Wextra", "-pedantic", "-Werror")
# The host library is built for the CPU it runs on (vector widths); the cache key names that CPU.
HOST_FLAGS = ("-march=native",)


def cpu_identity() -> str:
    import platform

    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags")):
                model += line
    except OSError:
        pass
    return f"{platform.machine()} {hashlib.sha256(model.encode()).hexdigest()[:16]}"


class NoCompiler(LisanError):
    """No C compiler on the PATH (and none named by $CC)."""


def find_compiler() -> str:
    """$CC where it is set (a one-line error if it names no program: never another compiler in its place),
    else cc, gcc or clang on the PATH; NoCompiler where none is found."""
    named = os.environ.get("CC", "").strip()
    if named:
        found = shutil.which(named)
        if not found:
            raise LisanError(f"CC={named}: no such C compiler (not an executable file, nor a program on the PATH); "
                             "unset CC to use cc, gcc or clang from the PATH")
        return found
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return shutil.which(name)
    raise NoCompiler("the c backend needs a C compiler: none found (set CC, or install gcc or clang)")


def compiler_identity(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise LisanError(f"C compiler {cc} does not run ({exc})") from None
    return f"{cc} {(out.splitlines() or ['?'])[0]}"


def cache_root() -> Path:
    return Path(os.environ.get("LISAN_C_CACHE", Path.home() / ".cache" / "lisan-deploy" / "c"))


def compile_c(code, cc: str, out: Path, extra: tuple[str, ...] = ("-shared", "-fPIC", *HOST_FLAGS)) -> None:
    """Compile generated code into `out` (atomically); a compiler error is one line with its first error."""
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="build-", dir=out.parent))
    try:
        (work / "lisan_actor.c").write_text(code.source)
        (work / HEADER_NAME).write_text(code.header)
        target = work / out.name
        res = subprocess.run([cc, *CFLAGS, *extra, "-o", str(target), str(work / "lisan_actor.c")],
                             capture_output=True, text=True, timeout=600)
        if res.returncode != 0:
            lines = [line for line in res.stderr.splitlines() if "error" in line] or res.stderr.splitlines() or ["?"]
            raise LisanError(f"the C compiler failed: {lines[0].strip()[:200]}")
        os.replace(target, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)


BUILD_RECORD = "build.json"  # beside each cached library: what it was built from, for use without a compiler


def build_record(code, cc_identity: str) -> dict:
    return {"cpu": cpu_identity(), "flags": " ".join(CFLAGS + HOST_FLAGS),
            "source_sha256": hashlib.sha256(code.source.encode()).hexdigest(), "compiler": cc_identity}


def cached_build(code) -> Path | None:
    """A cached library of this very source, flags and CPU, by whichever compiler built it (None if none):
    what runs where no compiler is installed. Only builds that recorded what they were built from count."""
    want = build_record(code, "")
    for record in sorted(cache_root().glob(f"{code.content_hash[:16]}-*/{BUILD_RECORD}")):
        lib = record.parent / "liblisan_actor.so"
        try:
            got = json.loads(record.read_text())
        except (OSError, ValueError):
            continue
        if lib.is_file() and isinstance(got, dict) and all(got.get(k) == v for k, v in want.items() if k != "compiler"):
            return lib
    return None


def shared_library(netlist: Netlist, content_hash: str, cc: str | None = None) -> Path:
    """The compiled library of `netlist`, built once per content hash and compiler; with no compiler
    installed, a cached build of the same source and flags for this CPU."""
    code = generate_c(netlist, content_hash)
    if cc is None:
        try:
            cc = find_compiler()
        except NoCompiler as exc:
            lib = cached_build(code)
            if lib is None:
                raise LisanError(f"{exc}, and no cached build of this netlist for this CPU in {cache_root()}") from None
            return lib
    identity = compiler_identity(cc)
    key = hashlib.sha256("\n".join([identity, cpu_identity(), " ".join(CFLAGS + HOST_FLAGS),
                                     code.source]).encode()).hexdigest()
    lib = cache_root() / f"{code.content_hash[:16]}-{key[:16]}" / "liblisan_actor.so"
    if not lib.is_file():
        compile_c(code, cc, lib)
    record = lib.parent / BUILD_RECORD
    if not record.is_file():  # also for a library cached before builds recorded themselves
        from lisan_deploy.atomic import write_text_atomic

        write_text_atomic(record, json.dumps(build_record(code, identity), indent=2) + "\n")
    return lib


class CBackend:
    """The compiled netlist at batch size one per call; `run` loops over a batch and returns what the
    numpy engine returns (every integer), so logging and verification are the same."""

    def __init__(self, netlist: Netlist, content_hash: str, cc: str | None = None):
        self.netlist = netlist
        self.engine = Engine(netlist)  # input checks only
        self.lib = ctypes.CDLL(str(shared_library(netlist, content_hash, cc)))
        i32, u8, f32 = (np.ctypeslib.ndpointer(t, flags="C_CONTIGUOUS") for t in (np.int32, np.uint8, np.float32))
        self.lib.lisan_infer.argtypes = [f32, i32, i32, u8, i32, i32, i32, f32]
        self.lib.lisan_infer.restype = ctypes.c_int
        n = netlist
        self.T, self.sizes = n.timesteps, [layer.size for layer in n.layers]
        self.m0, self.act, self.counts = n.encoder.size, n.act_dim, n.decoder.weights.size
        chash = ctypes.string_at(ctypes.addressof(ctypes.c_char.in_dll(self.lib, "lisan_netlist_sha256")), 64)
        if chash.decode() != content_hash.split(":")[-1]:
            raise LisanError("the compiled library was not generated from this netlist (content hash differs)")

    def run(self, obs) -> EngineResult:
        obs = self.engine.check_observation(obs)
        B, T = obs.shape[0], self.T
        q = np.empty((B, self.netlist.obs_dim), np.int32)
        enc = np.empty((B, T, self.m0), np.int32)
        spikes = np.empty((B, T * sum(self.sizes)), np.uint8)
        counts = np.empty((B, self.counts), np.int32)
        pre = np.empty((B, self.act), np.int32)
        y = np.empty((B, self.act), np.int32)
        action = np.empty((B, self.act), np.float32)
        infer = self.lib.lisan_infer
        for b in range(B):
            infer(obs[b], q[b], enc[b], spikes[b], counts[b], pre[b], y[b], action[b])
        layers, start = [], 0
        for N in self.sizes:
            layers.append(spikes[:, start:start + T * N].reshape(B, T, N).transpose(1, 0, 2).astype(np.float32))
            start += T * N
        return EngineResult(action, y, q, pre, counts, enc.transpose(1, 0, 2), layers)

    def act(self, obs) -> np.ndarray:
        return self.run(obs).action[0]
