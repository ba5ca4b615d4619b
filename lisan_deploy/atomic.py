"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every file the project writes (checkpoints, netlists, ONNX models, CSVs, plots) goes through
`atomic_path`: the writer fills a temporary file in the same directory, which is fsync'ed and
renamed over the target only once complete.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import LisanError


def make_folder(path: str | os.PathLike) -> Path:
    """Create a folder (and its parents) if missing; a one-line error if a file is in the way."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise LisanError(f"cannot create the folder {path}: a file of that name is in the way") from None
    except PermissionError:
        raise LisanError(f"cannot create the folder {path}: permission denied") from None
    return path


def prepare_file_target(target: str | os.PathLike) -> Path:
    """Check that `target` can become a file (it is not a folder) and create its folder."""
    target = Path(target)
    if target.is_dir():
        raise LisanError(f"{target} is a folder: give a file path")
    make_folder(target.parent)
    return target


def check_writable(target: str | os.PathLike) -> Path:
    """Fail now, in one line, if `target` cannot be written: before the work that produces it, not after.
    Creates its folder; probes with a temporary file that is removed at once."""
    target = prepare_file_target(target)
    try:
        with tempfile.NamedTemporaryFile(prefix=f".{target.name}.", suffix=".probe", dir=target.parent):
            pass
    except OSError as exc:
        raise LisanError(f"cannot write {target}: {exc.strerror or exc}") from None
    return target


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `target`; on success it replaces `target` atomically."""
    target = prepare_file_target(target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:  # name the user's path, not the temporary one
        raise LisanError(f"cannot write {target}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp creates 0600; give the file the mode open() would
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(tmp_path, target)
    finally:
        tmp_path.unlink(missing_ok=True)


def write_bytes_atomic(target: str | os.PathLike, data: bytes) -> None:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(target: str | os.PathLike, text: str) -> None:
    write_bytes_atomic(target, text.encode("utf-8"))


def _lock_now(fd: int) -> bool:
    """Take an exclusive OS lock on `fd` without waiting; False if another process holds one. The kernel
    drops the lock when its holder closes the file or dies."""
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


FOLDER_LOCK = ".lock"


def lock_folder(folder: str | os.PathLike, what: str = "trained"):
    """Hold an exclusive OS lock on `folder` (its file .lock, created if missing) for as long as the
    returned file stays open: the one process that may write the folder. The kernel drops the lock
    when the holder closes it or dies, so a killed process never leaves the folder locked. A second
    holder is refused in one line."""
    folder = make_folder(folder)
    try:
        fd = os.open(folder / FOLDER_LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise LisanError(f"cannot write {folder}: {exc.strerror or exc}") from None
    if not _lock_now(fd):
        os.close(fd)
        raise LisanError(f"{folder} is being {what} by another process: let it finish, or stop it, first")
    return os.fdopen(fd, "rb+")


def being_written(target: str | os.PathLike) -> bool:
    """True if another process holds the lock of `open_exclusive` on the existing file `target`."""
    try:
        fd = os.open(target, os.O_RDONLY)
    except OSError:
        return False
    try:
        return not _lock_now(fd)
    finally:
        os.close(fd)


def refuse_existing(target: str | os.PathLike, flag: str = "--force") -> None:
    """A one-line error if `target` exists (naming `flag`), or another process is writing it."""
    target = Path(target)
    if target.is_dir():
        raise LisanError(f"{target} is a folder: give a file path")
    if being_written(target):
        raise LisanError(f"{target} is being written by another process: give another path")
    if target.exists() or target.is_symlink():
        raise LisanError(f"{target} exists: give {flag} to overwrite it, or another path")


def open_exclusive(target: str | os.PathLike, overwrite: bool = False, flag: str = "--force"):
    """Open `target` for writing as its one writer, for files that must be readable while written (a log
    that a killed process leaves behind). Without `overwrite`, the file is created exclusively (O_EXCL):
    an existing file is never replaced. Either way the writer holds an OS lock on it until it closes
    the file or dies, and a second writer of the same path is refused in one line, never interleaved."""
    target = prepare_file_target(target)
    flags = os.O_WRONLY | os.O_CREAT | (0 if overwrite else os.O_EXCL)
    try:
        fd = os.open(target, flags, 0o666)
    except FileExistsError:
        refuse_existing(target, flag)
        raise
    except OSError as exc:
        raise LisanError(f"cannot write {target}: {exc.strerror or exc}") from None
    if not _lock_now(fd):
        os.close(fd)
        raise LisanError(f"{target} is being written by another process: give another path")
    os.ftruncate(fd, 0)  # only now, as its one writer (overwrite=True: the user asked)
    return os.fdopen(fd, "wb")
