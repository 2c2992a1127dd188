"""How an output folder was made: ``case.toml`` and ``provenance.toml``.

:func:`record` is used by :func:`pft_fem.app.runner.run_case` around every run,
whatever its kind:

* ``case.toml``: the resolved case, every default filled in and every key listed
  (those not set, and those that have no effect on the case, as comments that say
  so), paths absolute, overrides applied; ``pft run
  OUT/case.toml`` runs the same case again and gives the same numbers;
* ``provenance.toml``: the command line, the working folder, the case file and its
  overrides, start and end time (local time with its offset), wall time, the
  outcome, the host, Python, the platform, the versions of ``pft_fem`` (and its
  git commit, with where it was read: the clone it runs from, or the record written
  when it was installed from a clone; :func:`package_commit`) and of its
  dependencies, and the
  environment variables that change how it runs.  It is written when the run
  starts (``status = "running"``) and again when it ends.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import shlex
import socket
import sys
import time
from pathlib import Path

from ..io import atomic_write
from .tomlout import case_text, escape_undecodable, toml_value, undecodable

__all__ = ["record", "resolved_case_text", "check_recordable", "versions", "package_commit",
           "DEPENDENCIES"]

DEPENDENCIES = ("numpy", "scipy", "scikit-fem", "meshio", "matplotlib", "pyvista", "vtk",
                "tqdm", "tomli-w", "threadpoolctl", "dask", "distributed")
ENVIRONMENT = ("PFT_BLAS_THREADS", "PFT_MALLOC_TUNE", "PFT_DEBUG", "OMP_NUM_THREADS",
               "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _absolute_paths(case, schema, data):
    """Paths of the case made absolute, so that the written case runs from anywhere."""
    base = case.path.parent if case.path is not None else Path.cwd()
    for sec, keys in schema.items():
        for k, spec in keys.items():
            v = data.get(sec, {}).get(k)
            if spec.type == "path" and v:
                data[sec][k] = str(Path(v).resolve())
    for d in data.get("calibrate", {}).get("data", []) or []:
        if isinstance(d, dict) and isinstance(d.get("file"), str):
            p = Path(d["file"])
            d["file"] = str((p if p.is_absolute() else base / p).resolve())
    return data


def _undecodable_value(data, where=""):
    """``(where, text, byte)`` of the first string in ``data`` (a case's values) that
    holds bytes that are not UTF-8, or ``None``."""
    if isinstance(data, str):
        byte = undecodable(data)
        return None if byte is None else (where, data, byte)
    items = data.items() if isinstance(data, dict) else enumerate(data) \
        if isinstance(data, (list, tuple)) else ()
    for k, v in items:
        name = (f"{where} #{k + 1}" if isinstance(k, int) else f"{where} {k}" if "[" in where
                else f"[{where}] {k}" if where else k)
        got = _undecodable_value(v, name)
        if got is not None:
            return got
    return None


def _resolved_data(case, schema) -> dict:
    """The case's values with its paths absolute, or a :class:`CaseError` naming the
    key whose value (a path under a folder whose name is not UTF-8, say) case.toml
    could not hold: a TOML file is UTF-8, and a name written with escapes would be
    another file when the case runs again."""
    import copy

    from .schema import CaseError

    data = _absolute_paths(case, schema, copy.deepcopy(case.data))
    bad = _undecodable_value(data)
    if bad is not None:
        where, text, byte = bad
        raise CaseError(f"{escape_undecodable(str(case.path or 'the case'))}: {where} = "
                        f"'{escape_undecodable(text)}' holds the byte {byte}, which is not "
                        "UTF-8 text: case.toml (TOML, UTF-8) cannot record it, so the run could "
                        "not be repeated; rename the file or folder with UTF-8 characters")
    return data


def check_recordable(case, schema):
    """A :class:`CaseError` if case.toml could not record ``case`` (see
    :func:`resolved_case_text`): asked before a run claims its folder."""
    _resolved_data(case, schema)


def resolved_case_text(case, schema, header=(), unused=None) -> str:
    """The commented TOML of the validated ``case`` (see the module docstring);
    ``unused``: ``{"section.key": why}`` of keys that have no effect (written as
    comments that say why).  A value holding bytes that are not UTF-8 (a path under
    such a folder) is a :class:`CaseError` naming its key; the header's names are
    written with ``\\xNN`` escapes."""
    data = _resolved_data(case, schema)
    header = [escape_undecodable(h) for h in header]
    return case_text(case.kind, data, schema, header, unused=unused)


def _git_commit(folder: Path):
    """``(commit, dirty)`` of the clone at ``folder``, or ``(None, None)``."""
    from ..buildinfo import commit_of

    return commit_of(folder)


def package_commit(package_dir: Path | None = None) -> dict:
    """The git commit of the running ``pft_fem`` and where it was read:
    ``{"pft_fem_git_commit", "pft_fem_git_dirty", "pft_fem_git_commit_source"}``, or
    ``{}`` if it is not known.

    The clone the package runs from (an editable install, or a run from the source
    folder) is read at run time; a package installed from a clone (``pip install .``)
    carries the commit it was built from in ``pft_fem/_build_info.py`` (written by
    ``setup.py``)."""
    package_dir = Path(package_dir) if package_dir else Path(__file__).resolve().parents[1]
    commit, dirty = _git_commit(package_dir.parent)
    if commit:
        return {"pft_fem_git_commit": commit, "pft_fem_git_dirty": dirty,
                "pft_fem_git_commit_source": f"the clone the package runs from "
                                             f"({package_dir.parent})"}
    info = _build_info(package_dir)
    if info.get("GIT_COMMIT"):
        return {"pft_fem_git_commit": info["GIT_COMMIT"],
                "pft_fem_git_dirty": bool(info.get("GIT_DIRTY")),
                "pft_fem_git_commit_source": "recorded when the installed package was built "
                                             f"from the clone {info.get('BUILT_FROM', '?')}"}
    return {}


def _build_info(package_dir: Path) -> dict:
    """The values assigned in ``package_dir/_build_info.py`` (``{}`` if there is none),
    read without running it."""
    import ast

    from ..buildinfo import BUILD_INFO

    path = package_dir / BUILD_INFO
    try:
        tree = ast.parse(path.read_text())
    except (OSError, SyntaxError, ValueError):
        return {}
    names = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
                node.targets[0], ast.Name):
            with contextlib.suppress(ValueError, TypeError, SyntaxError):
                names[node.targets[0].id] = ast.literal_eval(node.value)
    return names


def versions() -> dict:
    """Versions of pft_fem (and its git commit: :func:`package_commit`) and of its
    dependencies."""
    from importlib import metadata

    from .. import __version__

    out = {"pft_fem": __version__, **package_commit()}
    out["python"] = platform.python_version()
    for name in DEPENDENCIES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            out[name] = metadata.version(name)
    return out


def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def _escaped(v):
    """``v`` with the bytes that are not UTF-8 in its strings written ``\\xNN``."""
    if isinstance(v, str):
        return escape_undecodable(v)
    if isinstance(v, (list, tuple)):
        return [_escaped(x) for x in v]
    if isinstance(v, dict):
        return {escape_undecodable(str(k)): _escaped(x) for k, x in v.items()}
    return v


def _section(name, d, empty="") -> list:
    rows = [f"{k} = {toml_value(_escaped(v))}" for k, v in d.items() if v is not None]
    return ["", f"[{name}]"] + (rows or [f"# {empty}"])


class _Record:
    """The provenance of one run, rewritten whole at its start and at its end."""

    def __init__(self, case, out: Path, command, resume=False):
        self.out = out
        self.t0 = time.perf_counter()
        if command is None:
            command = shlex.join([Path(sys.argv[0]).name] + sys.argv[1:]) if sys.argv else ""
        self.run = {"command": command, "cwd": os.getcwd(),
                    "case_file": str(case.path.resolve()) if case.path else None,
                    "overrides": [str(o) if isinstance(o, str) else ".".join(o[0]) + "="
                                  + toml_value(o[1]) for o in case.overrides],
                    "kind": case.kind, "output_folder": str(out.resolve()),
                    "resume": bool(resume),  # continue from a checkpoint if there is one
                    "started": _now(), "finished": None, "wall_seconds": None,
                    "status": "running"}
        self.machine = {"host": socket.gethostname(), "platform": platform.platform(),
                        "cores": os.cpu_count(), "python_executable": sys.executable}
        self.versions = versions()
        self.env = {k: os.environ[k] for k in ENVIRONMENT if k in os.environ}
        self.earlier = _earlier_segments(out / "provenance.toml") if resume else []

    def write(self):
        lines = ["# How this folder was made (pft_fem). case.toml beside it is the resolved",
                 "# case: `pft run case.toml` runs it again."]
        if _undecodable_value([self.run, self.machine, self.env]) is not None:
            lines.append("# Bytes of names and arguments that are not UTF-8 are written \\xNN.")
        if self.earlier:
            lines.append(f"# [run] is the last of {len(self.earlier) + 1} segments (a resumed "
                         "run); [[earlier_segment]] below are the ones before it, oldest first.")
        lines += _section("run", self.run) + _section("machine", self.machine)
        lines += _section("versions", self.versions) + _section(
            "environment", self.env, f"none of {', '.join(ENVIRONMENT)} is set")
        for seg in self.earlier:
            lines += ["", "[[earlier_segment]]"] + [f"{k} = {toml_value(_escaped(v))}"
                                                   for k, v in seg.items() if v is not None]
        with atomic_write(self.out / "provenance.toml", "w") as fh:
            fh.write("\n".join(lines) + "\n")

    def finish(self, status: str):
        self.run.update(finished=_now(), wall_seconds=round(time.perf_counter() - self.t0, 3),
                        status=status)
        self.write()


#: what each earlier segment of a resumed run keeps of its provenance
SEGMENT_KEYS = {"run": ("command", "cwd", "started", "finished", "wall_seconds", "status"),
                "machine": ("host",), "versions": ("pft_fem", "commit", "python")}


def _earlier_segments(path: Path) -> list:
    """The segments recorded in the ``provenance.toml`` of the run being resumed: its
    earlier segments and its own last one (an unreadable file: none)."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    try:
        old = tomllib.loads(path.read_text())
    except (OSError, ValueError):
        return []
    segs = [s for s in old.get("earlier_segment", []) if isinstance(s, dict)]
    last = {k: old.get(sec, {}).get(k) for sec, keys in SEGMENT_KEYS.items() for k in keys
            if isinstance(old.get(sec), dict)}
    return segs + ([last] if any(v is not None for v in last.values()) else [])


@contextlib.contextmanager
def record(case, out: Path, schema: dict, command=None, resume=False, unused=None):
    """Write ``case.toml`` and ``provenance.toml`` into ``out`` for the run inside the
    ``with`` block; the block sets ``rec.status`` (default ``"done"``).  ``unused``: the
    keys that have no effect on the case (``{"section.key": why}``, written as comments)."""
    out.mkdir(parents=True, exist_ok=True)
    rec = _Record(case, out, command, resume)
    header = [f"The resolved case of the run in this folder ({rec.run['started']}),",
              f"from {rec.run['case_file'] or 'a case built in Python'}"
              + (f" with --set {' --set '.join(rec.run['overrides'])}"
                 if rec.run["overrides"] else "") + ".",
              "Every key of the kind is listed (those not set as comments); paths are",
              "absolute. `pft run case.toml` runs the same case again."]
    with atomic_write(out / "case.toml", "w") as fh:
        fh.write(resolved_case_text(case, schema, header, unused))
    rec.write()
    rec.status = "done"
    try:
        yield rec
    except BaseException as e:
        rec.finish(f"failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
        raise
    rec.finish(rec.status)
