"""The files a case reads, by content: ``{path: sha256}`` of every string of the
resolved case that names an existing regular file (meshes, start waves, data tables,
a sweep's base; for a mesh file, the files it includes).  A resume, a checkpoint and
the sweep's point cache compare these digests, so that a file replaced by another
(even of the same size and name) is seen as the change it is.  Included case files
need no digest: their contents are merged into the case itself."""

from __future__ import annotations

import hashlib
import os
import re
import stat
from pathlib import Path

__all__ = ["file_digests", "input_digests", "MAX_NAME"]

MAX_NAME = 4096  # longer strings are not file names


#: mesh formats whose file names other files that hold part of the mesh, and how:
#: Abaqus ``*INCLUDE, INPUT=name``, XDMF's heavy data ``name.h5:/path``, the pieces of a
#: parallel VTK file ``Source="name"``
_REFERENCES = {
    ".inp": re.compile(rb"^\*include\s*,.*?input\s*=\s*\"?([^,\"\r\n]+)",
                       re.IGNORECASE | re.MULTILINE),
    ".xdmf": re.compile(rb">\s*([^<>:\s]+\.(?:h5|hdf5|hdf))\s*:"),
    ".xmf": re.compile(rb">\s*([^<>:\s]+\.(?:h5|hdf5|hdf))\s*:"),
    ".pvtu": re.compile(rb"Source\s*=\s*\"([^\"]+)\""),
}
_MAX_REFERENCES = 64
_MAX_DEPTH = 32  # includes nested deeper are followed no further (a cycle stops at once)


def _digest(p: Path, depth: int = 0, seen=None) -> str | None:
    """sha256 of the file ``p`` and, for a mesh format that names other files holding
    part of it (:data:`_REFERENCES`), of those files too (a changed included file is a
    changed mesh); ``None`` for what is not a regular file."""
    try:
        if not stat.S_ISREG(p.stat().st_mode):  # never a device, a FIFO or a folder
            return None
        h = hashlib.sha256()
        with open(p, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        pattern = _REFERENCES.get(p.suffix.lower())
        seen = set() if seen is None else seen
        key = os.path.realpath(p)
        if pattern is not None and depth < _MAX_DEPTH and key not in seen:
            seen.add(key)
            with open(p, "rb") as fh:
                names = pattern.findall(fh.read(16 << 20))[:_MAX_REFERENCES]
            for name in names:
                name = name.strip()
                # meshio's Abaqus reader looks in the working folder first, then beside
                # the file: both enter the digest
                for ref in (Path(os.fsdecode(name)), p.parent / os.fsdecode(name)):
                    d = _digest(ref, depth + 1, seen) or "-"
                    h.update(b"\0" + name + b"\0" + d.encode())
        return h.hexdigest()
    except (OSError, ValueError):
        return None


def file_digests(value, base_dir=None, out=None) -> dict:
    """``{path string: sha256 of the file}`` of the strings in ``value`` (nested dicts
    and lists) that name regular files; relative names are taken from ``base_dir``."""
    out = {} if out is None else out
    if isinstance(value, dict):
        for v in value.values():
            file_digests(v, base_dir, out)
    elif isinstance(value, list):
        for v in value:
            file_digests(v, base_dir, out)
    elif isinstance(value, str) and value and len(value) < MAX_NAME and value not in out:
        p = Path(value)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        d = _digest(p)
        if d is not None:
            out[value] = d
    return out


def input_digests(case) -> dict:
    """The digests of the files a :class:`~pft_fem.app.schema.Case` names (relative
    names from the case file's folder, as the kinds read them)."""
    return file_digests(case.resolved(), case.path.parent if case.path is not None else None)
