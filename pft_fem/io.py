"""Whole-file output: write to a temporary file in the same folder, then rename.

A run killed while writing leaves the previous version (or nothing), never a
truncated file; the temporary files such a kill leaves are named
``.pft-tmp.*`` (:data:`TMP_PREFIX`) so that the next run can remove them.
Written files get the permissions of an ordinary file (``0666`` less the
umask), not the ``0600`` of a temporary file.

A failed write (a full disk, a read-only folder) raises :class:`OutputError`
naming the file; the file's previous version is left as it was.

``add_recorder(f)`` registers ``f(path)``, called with every path just before
it is renamed into place (the run folder keeps its list of written files
with it, see :mod:`pft_fem.app.folder`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from pathlib import Path

__all__ = ["atomic_write", "atomic_path", "save_npz", "OutputError", "TMP_PREFIX", "add_recorder",
           "remove_recorder", "record", "file_mode", "describe_os_error", "read_text_file",
           "read_bytes_file", "regular_file"]

TMP_PREFIX = ".pft-tmp."
_RECORDERS: list = []


class OutputError(OSError):
    """An output that could not be written (the message names the file and why)."""

    def __init__(self, message: str, code: int | None = None):
        super().__init__(code, message)
        self.message = message

    def __str__(self):
        return self.message


def add_recorder(f):
    _RECORDERS.append(f)


def record(path):
    """Tell the recorders (the run folder's file list) about ``path``, a file written
    in place rather than by :func:`atomic_path` (e.g. a log appended line by line)."""
    for f in list(_RECORDERS):
        f(Path(path))


def remove_recorder(f):
    with contextlib.suppress(ValueError):
        _RECORDERS.remove(f)


def file_mode() -> int:
    """``0666`` less the process's umask (what ``open(path, "w")`` would give)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def describe_os_error(e: OSError, path) -> str:
    """One line for an operating-system error on ``path``."""
    if e.errno == errno.ENOSPC:
        return f"disk full: cannot write {path}"
    if e.errno == errno.EDQUOT:
        return f"disk quota exceeded: cannot write {path}"
    if e.errno in (errno.EROFS,):
        return f"cannot write {path}: read-only file system"
    if e.errno in (errno.EACCES, errno.EPERM):
        return f"cannot write {path}: permission denied"
    return f"cannot write {path}: {e.strerror or e}"


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; rename it over ``path`` on success."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f"{TMP_PREFIX}{path.name[:60]}.", suffix=path.suffix,
                                   dir=path.parent)
        os.close(fd)
        yield Path(tmp)
        os.chmod(tmp, file_mode())
        for f in list(_RECORDERS):
            f(path)
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        if isinstance(e, OSError) and not isinstance(e, OutputError):
            raise OutputError(describe_os_error(e, path), e.errno) from e
        raise


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **kwargs):
    """Open a temporary file for writing; rename it to ``path`` when closed cleanly."""
    with atomic_path(path) as tmp, open(tmp, mode, **kwargs) as fh:
        yield fh
        fh.flush()
        os.fsync(fh.fileno())


def regular_file(path, what: str = "file", exc=ValueError) -> os.stat_result:
    """The ``os.stat`` of ``path`` if it is a regular file; else one clear ``exc`` naming
    ``what`` and the file: not found, unreadable, a folder, a pipe, device or socket
    (looked at without opening it: opening a FIFO would block)."""

    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise exc(f"{what} not found: {path}") from None
    except OSError as e:
        raise exc(f"cannot read {what} {path}: {e.strerror or e}") from None
    if stat.S_ISDIR(st.st_mode):
        raise exc(f"{what} {path} is a folder, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise exc(f"{what} {path} is not a regular file (a pipe, device or socket)")
    return st


def read_bytes_file(path, what: str = "file", limit: int = 4_000_000, exc=ValueError) -> bytes:
    """The bytes of ``path``, read with a bound; or one clear ``exc`` (``ValueError``
    unless given) naming ``what`` and the file.

    Only a regular file is read: a folder, a FIFO, a device or a socket is refused
    without opening it (a FIFO would block), and at most ``limit + 1`` bytes are read,
    so a file larger than ``limit`` is refused even when its size is not known in
    advance (``st_size`` 0)."""
    path = Path(path)
    st = regular_file(path, what, exc)
    if st.st_size > limit:
        raise exc(f"{what} {path} is {st.st_size} bytes, more than the limit of {limit} "
                  f"for a {what}")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            regular = stat.S_ISREG(os.fstat(fh.fileno()).st_mode)  # replaced since the stat?
            data = fh.read(limit + 1) if regular else b""
    except OSError as e:
        raise exc(f"cannot read {what} {path}: {e.strerror or e}") from None
    if not regular:
        raise exc(f"{what} {path} is not a regular file (a pipe, device or socket)")
    if len(data) > limit:
        raise exc(f"{what} {path} is more than {limit} bytes, the limit for a {what}")
    return data


def read_text_file(path, what: str = "file", limit: int = 4_000_000, exc=ValueError) -> str:
    """The text of ``path`` (UTF-8, a byte-order mark accepted), read with a bound; or
    one clear ``exc`` (``ValueError`` unless given) naming ``what`` and the file.

    The bytes are those of :func:`read_bytes_file` (a regular file only, at most
    ``limit`` bytes); text that is not UTF-8 is refused naming its line."""
    path = Path(path)
    data = read_bytes_file(path, what, limit, exc)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise exc(f"{what} {path}, line {line}: not UTF-8 text (byte 0x{data[e.start]:02x} at "
                  f"offset {e.start}); save it as UTF-8") from None


def save_npz(path, **arrays) -> Path:
    """``np.savez`` of ``arrays`` written whole (temporary file, then rename)."""
    import numpy as np

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)
