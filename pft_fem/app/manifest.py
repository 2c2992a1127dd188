"""The figure manifest of ``pft reproduce`` (``cases/paper/manifest.toml``).

A light module (TOML only), so that ``pft reproduce --help`` can list the
figure ids without loading the solvers.
"""

from __future__ import annotations

from pathlib import Path

from .schema import CaseError

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

__all__ = ["DEFAULT_MANIFEST", "default_manifest", "read_manifest"]

DEFAULT_MANIFEST = Path(__file__).resolve().parents[2] / "cases" / "paper" / "manifest.toml"


def default_manifest() -> Path:
    """The manifest of the clone the package runs from (an editable install), else
    ``cases/paper/manifest.toml`` under the working folder (the clone's root)."""
    if DEFAULT_MANIFEST.exists():
        return DEFAULT_MANIFEST
    return Path.cwd() / "cases" / "paper" / "manifest.toml"


def read_manifest(path=None):
    """The ``[[figure]]`` entries, each with ``case_path`` resolved."""
    path = Path(path) if path is not None else default_manifest()
    if not path.exists():
        raise CaseError(f"manifest not found: {path} (run pft reproduce in the clone's root "
                        "folder, or give --manifest)")
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    figs = data.get("figure", [])
    for f in figs:
        for k in ("id", "case"):
            if k not in f:
                raise CaseError(f"{path}: a [[figure]] lacks {k!r}")
        f["case_path"] = (path.parent / f["case"]).resolve()
    return figs
