"""Template case files (``pft new KIND [FILE]``).

A template lists every key of its kind with its default and a comment (type,
range or options, what it does).  Where a key has no default (the slope of a
chute, the base of a sweep), the kind's module gives an example value in its
optional ``TEMPLATE`` (``{section: {key: value}}``, and ``"notes"``: comment
lines for the header).
"""

from __future__ import annotations

import contextlib
import copy
import os
from pathlib import Path

from ..io import describe_os_error
from .schema import CaseError
from .tomlout import case_text

__all__ = ["template_data", "template_text", "write_template"]


def template_data(module, schema) -> dict:
    """The defaults of every section, overlaid with the module's ``TEMPLATE`` values."""
    data = {sec: {k: (None if spec.required else copy.deepcopy(spec.default))
                  for k, spec in keys.items()} for sec, keys in schema.items()}
    for sec, values in getattr(module, "TEMPLATE", {}).items():
        if sec == "notes":
            continue
        if isinstance(values, dict) and sec in data:
            data[sec].update(copy.deepcopy(values))
        else:
            data[sec] = values
    return data


def template_text(kind: str, module, schema, filename="case.toml") -> str:
    data = template_data(module, schema)
    header = [f"A template case of kind {kind!r}, written by `pft new {kind}`.",
              "Every key is listed with its default; a commented key is not set (one of",
              "its alternatives is, or its value is derived).  Edit, then run:",
              f"  pft run {filename}",
              "`pft keys " + kind + "` lists the same keys."]
    notes = getattr(module, "TEMPLATE", {}).get("notes", [])
    if notes:
        header += [""] + list(notes)
    return case_text(kind, data, schema, header)


def _make_parents(path: Path):
    """The folders above ``path``, made where missing; a :class:`CaseError` when one of
    them is a file or cannot be made."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise CaseError(f"cannot write {path}: {parent} is a file, not a folder")
            break
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CaseError(describe_os_error(e, path.parent)) from None


def write_template(path, text: str) -> Path:
    """Write ``text`` into the new file ``path`` (its folders made where missing); never
    over an existing file.  Every failure is one :class:`CaseError` naming the file: it
    exists, a folder above it is a file, the folder cannot be written."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        raise CaseError(f"{path} exists: pft new does not overwrite a file; give a new name")
    _make_parents(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    except FileExistsError:
        raise CaseError(f"{path} exists: pft new does not overwrite a file; give a new "
                        "name") from None
    except OSError as e:
        raise CaseError(describe_os_error(e, path)) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
    except OSError as e:
        with contextlib.suppress(OSError):
            path.unlink()  # no half-written template
        raise CaseError(describe_os_error(e, path)) from None
    return path
