"""The figure manifest of ``pft reproduce`` (``cases/paper/manifest.toml``) and the
short settings of the shipped cases (``cases/short.toml``).

A light module (TOML only), so that ``pft reproduce --help`` can list the
figure ids without loading the solvers.

``cases/short.toml`` is the one place of the short (smoke-test) settings: a table per
case file, keyed by its path under ``cases/``, whose ``set`` is a list of ``--set``
overrides.  ``pft reproduce --quick`` runs each figure on the short settings of its
case (:func:`read_manifest` gives them as the figure's ``quick``), the documentation's
gallery and ``tests/test_cli.py`` run every case on them.
"""

from __future__ import annotations

import re
from pathlib import Path

from ..io import read_text_file
from .schema import CaseError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

__all__ = ["DEFAULT_MANIFEST", "DEFAULT_SHORT", "default_manifest", "read_manifest",
           "read_short_settings", "short_settings"]

#: a figure id: the name of its run's folder ``OUT/<id>``, so a plain name (letters, digits,
#: ``_ - .``, not starting with a dot: not ``.``, ``..`` or a hidden name), at most 100
#: characters
FIGURE_ID = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")
#: what ``pft reproduce`` writes into ``OUT`` itself (no figure's folder may take it)
RESERVED_IDS = ("reproduction_summary.md", "findings_check.csv")
_CASES = Path(__file__).resolve().parents[2] / "cases"
DEFAULT_MANIFEST = _CASES / "paper" / "manifest.toml"
DEFAULT_SHORT = _CASES / "short.toml"


def default_manifest() -> Path:
    """The manifest of the clone the package runs from (an editable install), else
    ``cases/paper/manifest.toml`` under the working folder (the clone's root)."""
    if DEFAULT_MANIFEST.exists():
        return DEFAULT_MANIFEST
    return Path.cwd() / "cases" / "paper" / "manifest.toml"


def _read_toml(path: Path, what: str) -> dict:
    """The TOML table of ``path``, or one :class:`CaseError` naming ``what`` and the file
    (not a file, unreadable, not UTF-8, not valid TOML)."""
    text = read_text_file(path, what, exc=CaseError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"{what} {path}: not valid TOML: {e}") from None


def _default_short() -> Path:
    if DEFAULT_SHORT.exists():
        return DEFAULT_SHORT
    return Path.cwd() / "cases" / "short.toml"


def read_short_settings(path=None) -> dict:
    """``{case path under cases/: [--set overrides]}`` of ``cases/short.toml`` (or of
    ``path``); ``{}`` when there is no such file."""
    path = Path(path) if path is not None else _default_short()
    if not path.exists():
        return {}
    data = _read_toml(path, "short settings file")
    out = {}
    for rel, entry in data.items():
        if not isinstance(entry, dict) or set(entry) - {"set"}:
            raise CaseError(f"{path}: [{rel!r}] must be a table with only the key 'set' "
                            "(a list of section.key=value overrides)")
        sets = entry.get("set", [])
        if not isinstance(sets, list) or not all(isinstance(s, str) for s in sets):
            raise CaseError(f"{path}: [{rel!r}] set must be a list of section.key=value "
                            "strings")
        out[rel] = list(sets)
    return out


def short_settings(case_path, short=None, path=None):
    """The short settings (a list of ``--set`` overrides) of the case file
    ``case_path``, or ``None`` when ``cases/short.toml`` has no entry for it.
    ``short`` is the dict of :func:`read_short_settings` (read from ``path`` if not
    given)."""
    file = Path(path) if path is not None else _default_short()
    short = read_short_settings(file) if short is None else short
    try:
        rel = Path(case_path).resolve().relative_to(file.resolve().parent)
    except ValueError:  # not a case under cases/
        return None
    got = short.get(rel.as_posix())
    return None if got is None else list(got)


def _check_ids(path, figs):
    """Every figure id a plain name (:data:`FIGURE_ID`), none reserved, none twice (not
    even in another case: a case-insensitive file system would give them one folder)."""
    seen = {}
    for f in figs:
        fid = f["id"]
        if not FIGURE_ID.fullmatch(fid):
            raise CaseError(f"{path}: figure id {fid!r} is not a plain name: it names the "
                            "folder OUT/<id> of the figure's run, so it takes letters, digits, "
                            "'_', '-' and '.', does not start with '.' (not '.' or '..') and "
                            "has at most 100 characters")
        if fid in RESERVED_IDS:
            raise CaseError(f"{path}: figure id {fid!r} is the name of a file pft reproduce "
                            f"writes into its output folder ({', '.join(RESERVED_IDS)}); "
                            "choose another id")
        other = seen.get(fid.lower())
        if other is not None:
            same = (f"figure id {fid!r} appears twice" if other == fid else
                    f"figure ids {other!r} and {fid!r} differ only in case")
            raise CaseError(f"{path}: {same}: each figure runs into the folder OUT/<id>, so "
                            "the second would replace the first's outputs; give each figure "
                            "its own id")
        seen[fid.lower()] = fid


def read_manifest(path=None, short=None):
    """The ``[[figure]]`` entries, each with ``case_path`` resolved and ``quick``: the
    short settings of its case (``cases/short.toml``, or the file ``short``) followed
    by the figure's own ``quick`` overrides, if it has any."""
    path = Path(path) if path is not None else default_manifest()
    if not path.exists():
        raise CaseError(f"manifest not found: {path} (run pft reproduce in the clone's root "
                        "folder, or give --manifest)")
    data = _read_toml(path, "manifest")
    figs = data.get("figure", [])
    if not isinstance(figs, list) or not all(isinstance(f, dict) for f in figs):
        raise CaseError(f"{path}: 'figure' must be a list of [[figure]] tables")
    short_file = Path(short) if short is not None else _default_short()
    settings = read_short_settings(short_file)
    for f in figs:
        for k in ("id", "case"):
            if k not in f:
                raise CaseError(f"{path}: a [[figure]] lacks {k!r}")
            if not isinstance(f[k], str) or not f[k]:
                raise CaseError(f"{path}: a [[figure]]'s {k!r} must be a non-empty string, "
                                f"got {f[k]!r}")
        f["case_path"] = (path.parent / f["case"]).resolve()
        own = f.get("quick", [])
        if not isinstance(own, list) or not all(isinstance(s, str) for s in own):
            raise CaseError(f"{path}: figure {f['id']!r}: quick must be a list of "
                            "section.key=value strings")
        f["quick"] = (short_settings(f["case_path"], settings, short_file) or []) + own
    _check_ids(path, figs)
    return figs
