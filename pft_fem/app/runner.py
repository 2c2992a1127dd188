"""Loading and running cases: :func:`load_case`, :func:`run_case`, and the sweep
worker's :func:`run_point`.

This is the only module that knows every kind (through
:mod:`pft_fem.app.registry`); kinds get what they need from it through their
:class:`~pft_fem.app.results.RunContext`.
"""

from __future__ import annotations

import copy
import json
import time
import traceback
from pathlib import Path

from ..io import atomic_write
from ..params import MIXING_ALL, MIXING_PARAMETERS, ParameterError
from .folder import INPUT_FILES, RunFolder, journal, prepare_folder
from .inputs import input_digests
from .provenance import record
from .registry import KINDS, SCHEMAS
from .results import RunContext, RunResult
from .schema import (
    Case,
    CaseError,
    apply_override,
    dotted_keys,
    parse_override,
    read_toml,
    validate,
)
from .sweep import flatten_summary

__all__ = ["load_case", "check_parameters", "run_case", "run_point", "validate_point",
           "case_from_raw", "folder_case"]


def case_from_raw(raw: dict, src: str, path: Path | None, overrides=()) -> Case:
    """Validate a raw case dict (defaults filled in, parameters checked)."""
    base_dir = path.parent if path is not None else None
    kind, data = validate(raw, SCHEMAS, src, base_dir)
    case = Case(kind, data, path, list(overrides), frozenset(dotted_keys(raw)))
    check_parameters(case)
    return case


def load_case(path, overrides=(), validate_parameters: bool = True) -> Case:
    """Read, merge includes, apply ``overrides`` and validate a case file."""
    path = Path(path)
    own: dict = {}
    raw = read_toml(path, own=own)
    base = copy.deepcopy(raw) if overrides else None
    parsed = [parse_override(o) if isinstance(o, str) else o for o in overrides]
    set_here: dict = {}  # what the overrides set (a section's table: its keys)
    for parts, val in parsed:
        apply_override(raw, parts, val)
        apply_override(set_here, parts, copy.deepcopy(val))
    kind, data = validate(raw, SCHEMAS, str(path), path.parent)
    given = dotted_keys(raw)
    mine = dotted_keys(own) | dotted_keys(set_here)
    case = Case(kind, data, path, list(overrides), frozenset(given),
                frozenset(given - mine), overridden=frozenset(dotted_keys(set_here)),
                base_inert=_base_inert(base, path))
    if validate_parameters:
        check_parameters(case)
    return case


def _base_inert(raw: dict | None, path: Path):
    """The inert keys of the case file without its overrides (``raw``), or None when
    there are no overrides or the file alone is no valid case."""
    if raw is None:
        return None
    try:
        kind, data = validate(raw, SCHEMAS, str(path), path.parent)
        return frozenset(inert_keys(Case(kind, data, path)))
    except (CaseError, ParameterError, KeyError, TypeError, ValueError):
        return None


def _context(**kw) -> RunContext:
    return RunContext(run_point=run_point, validate_point=validate_point, **kw)


def check_parameters(case: Case):
    """Build the parameter objects once so that their range errors surface as
    CaseErrors, then the kind's own checks."""
    try:
        m = case.material()
        case.scales()
        case.fluid_law()
    except ParameterError as e:
        raise CaseError(f"{case.path}: {e}") from None
    _check_material(case, m)
    _check_inert(case)
    check = getattr(KINDS[case.kind], "check", None)
    if check is not None:
        if case.kind == "sweep":
            check(case, _context())
        else:
            check(case)


def inert_keys(case: Case) -> dict:
    """``{"section.key": why}`` of the keys that cannot act on this case: the soft-grain
    law's coefficients under the rigid law, the coefficients of the mixing families the
    material does not use, and what the kind's ``inert_keys`` names."""
    out = {}
    if case.section("fluid_law").get("kind", "rigid") == "rigid":
        out.update({f"fluid_law.{k}": "the fluid law is rigid (Eq. 26); its coefficients "
                    "act only with [fluid_law] kind = 'soft'" for k in ("alpha", "beta", "xi")})
    mixing = case.section("material").get("mixing", "power") if "material" in \
        SCHEMAS[case.kind] else None
    if mixing in MIXING_PARAMETERS:
        out.update({f"material.{k}": f"[material] mixing = {mixing!r} does not use it"
                    for k in MIXING_ALL if k not in MIXING_PARAMETERS[mixing]})
    out.update(getattr(KINDS[case.kind], "inert_keys", lambda c: {})(case))
    return out


def unused_keys(case: Case) -> dict:
    """``{"section.key": why}`` of the keys set for this case that have no effect on it:
    the kind's ``unused_keys`` and the inert keys set (by an include, or by the case
    file and made inert by its overrides; written as comments in the run folder's
    ``case.toml``, so that it runs again as it is)."""
    out = {k: why for k, why in inert_keys(case).items() if k in case.given}
    out.update(getattr(KINDS[case.kind], "unused_keys", lambda c: {})(case))
    return out


def _is_default(case: Case, key: str) -> bool:
    """Whether ``key`` holds its default (set to it, it changes nothing either way)."""
    sec, _, name = key.rpartition(".")
    spec = SCHEMAS[case.kind].get(sec, {}).get(name)
    return (spec is not None and not spec.required
            and case.section(sec).get(name, spec.default) == spec.default)


def _check_inert(case: Case):
    """A key that cannot act is an error if the case file (or an override) sets it, a
    warning (``case.warnings``: printed, and in ``run.log``) if an include does, or if
    the case file does and only its overrides made it inert (:func:`_who_set`).  An
    inert entry of a table-valued key (``section.key.entry``, e.g. the bounds of a
    parameter that is not free) that is only warned about is removed from the case
    (``case.toml`` then runs again as it is: it has no effect either way)."""
    inert = inert_keys(case)
    warned: dict = {}  # (who set them, why) -> the keys
    for key in sorted(k for k in inert if k in case.given and not _is_default(case, k)):
        head, _, name = key.rpartition(".")
        where = f"[{head}] {name}" if head else name
        who = _who_set(case, key)
        if who is None:
            article = "an" if case.kind[0] in "aeiou" else "a"
            raise CaseError(f"{case.path}: {where} has no effect on {article} {case.kind} case: "
                            f"{inert[key]}; remove it")
        warned.setdefault((who, inert[key]), []).append(where)
        if head.count(".") == 1:  # an entry of a table: dropped (case.toml reruns)
            sec, _, k = head.partition(".")
            table = case.section(sec).get(k)
            if isinstance(table, dict):
                case.data[sec][k] = {e: v for e, v in table.items() if e != name}
    case.warnings.extend(
        f"{', '.join(keys)}, set by {'an included file' if who == _INCLUDED else 'the case file'}"
        f", {'have' if len(keys) > 1 else 'has'} no effect on this {case.kind} case"
        f"{'' if who == _INCLUDED else ' with ' + who}: {why}"
        for (who, why), keys in warned.items())


_INCLUDED = "include"


def _who_set(case: Case, key: str):
    """Who set the inert ``key``, when that makes it a warning: an included file
    (:data:`_INCLUDED`), or the case file when only the overrides (or a sweep point's
    axis values) made it inert, the file alone using it (then what made it inert,
    ``--set ...``); None (an error) when the case file or an override set it to no
    effect."""
    if key in case.inherited:
        return _INCLUDED
    if (key not in case.overridden and case.base_inert is not None
            and key not in case.base_inert):
        return " ".join(f"--set {o if isinstance(o, str) else '.'.join(map(str, o[0]))}"
                        f"{'' if isinstance(o, str) else '=' + repr(o[1])}"
                        for o in case.overrides) or "the sweep point's axis values"
    return None


#: material values past which the solvers' arithmetic fails (the exponent of q(rho)
#: underflows the velocity quadrature); the schema's ranges are the model's
PRACTICAL_MAX = {"u": 1000.0}


def _check_material(case: Case, m):
    """Material values the solvers can compute with: finite repose slopes, practical
    exponents."""
    import math

    from ..steady.thresholds import delta_start, delta_stop

    for k, top in PRACTICAL_MAX.items():
        if getattr(m, k) > top:
            raise CaseError(f"{case.path}: [material] {k} = {getattr(m, k):g} is beyond what the "
                            f"solvers compute reliably (at most {top:g})")
    try:
        ds, dst = delta_stop(m), delta_start(m)
    except (OverflowError, ZeroDivisionError, ValueError):
        ds = dst = math.inf
    if not (math.isfinite(ds) and math.isfinite(dst)):
        raise CaseError(f"{case.path}: [material] rho_star = {m.rho_star:g}, A = {m.A:g}, "
                        f"delta0 = {m.delta0:g} give no finite repose slope (delta_stop, "
                        "delta_start overflow): use values of a granular material (the "
                        "paper's: rho_star = 0.6, A = 5.5, delta0 = 0.6)")


def validate_point(raw: dict, base_path: str) -> Case:
    """The validated case of one sweep point (its base file's folder resolves paths).
    Its keys are told apart as a run of the base file with the axis values as
    overrides would tell them (:func:`_check_inert`): those of the base's includes, and
    the base file's own that only the axis values made inert, are warnings."""
    base = Path(base_path)
    raw = copy.deepcopy(raw)
    kind, data = validate(raw, SCHEMAS, f"{base} (sweep point)", base.parent)
    given = dotted_keys(raw)
    try:
        own, base_raw = _base_file(base)
    except (CaseError, OSError):  # (the base changed since the sweep began: every key its own)
        own, base_raw = raw, raw
    axes = frozenset(k for k in given if _at(raw, k) != _at(base_raw, k))
    case = Case(kind, data, base, [], frozenset(given),
                frozenset(given - dotted_keys(own) - axes), overridden=axes,
                base_inert=_base_inert(copy.deepcopy(base_raw), base) if axes else None)
    check_parameters(case)
    return case


_MISSING = object()


def _at(raw: dict, key: str):
    """The value of the dotted ``key`` (``section.key`` or ``section.key.entry``)."""
    v = raw
    for part in key.split(".", 2):
        if not isinstance(v, dict) or part not in v:
            return _MISSING
        v = v[part]
    return v


_BASES: dict = {}  # (path, mtime, size) -> (own keys, merged raw) of a sweep's base file


def _base_file(path: Path):
    """``(own, raw)`` of a sweep's base file: its own keys and the file with its includes
    merged (read once per process while it is unchanged)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _BASES:
        own: dict = {}
        _BASES.clear()
        _BASES[key] = (own, read_toml(path, own=own))
    return _BASES[key]


def folder_case(case: Case) -> dict:
    """What a run folder's record (``.pft_run.json``) keeps of the case it was run with:
    the resolved case and the digests of the files it reads (files by content)."""
    return {**case.resolved(), INPUT_FILES: input_digests(case)}


def run_case(case: Case, out: Path | None = None, progress=None, resume: bool = False,
             overwrite: bool = False, command: str | None = None, part_of=None,
             **options) -> RunResult:
    """Run ``case`` with its kind's module; outputs go to ``out``.

    The folder policy is the same for every kind (:class:`~pft_fem.app.folder.RunFolder`):
    a folder that holds files is refused unless ``overwrite`` (the files of its
    run are removed first) or ``resume`` (the same case continues from its
    checkpoint, or, for kinds without checkpoints, runs again); the folder is
    locked while the run writes it.  Every output folder gets ``case.toml`` (the
    resolved case) and ``provenance.toml`` (command line ``command``, default
    ``sys.argv``; times, host, versions): see :mod:`pft_fem.app.provenance`.
    ``part_of``: the folder of the run this one is a part of (a sweep's point).
    ``options``: ``scheduler`` and ``workers`` (sweeps only).  A kind's
    ``check_resume(case, out)`` refuses a resume the folder's run cannot give (e.g. an
    end time before the time it reached) before the folder is touched."""
    module = KINDS.get(case.kind)
    if module is None:
        raise CaseError(f"no kind {case.kind!r}; valid kinds: {', '.join(sorted(KINDS))}")
    if resume and overwrite:
        raise CaseError("give --resume or --overwrite, not both")
    out = Path(out) if out else case.output_dir()
    ctx = _context(progress=progress)
    resumable = getattr(module, "RESUMABLE", False)
    ctx.resume = bool(resume) and resumable
    for k in ("scheduler", "workers"):
        if options.get(k) is not None:
            if not getattr(module, "PARALLEL", False):
                raise CaseError(f"--{k} applies only to sweeps; {case.path} is a case of kind "
                                f"{case.kind!r}")
            setattr(ctx, k, options[k])
    if ctx.resume and getattr(module, "check_resume", None) is not None:
        module.check_resume(case, out)  # before the folder's record is touched
    with RunFolder(out, case.kind, folder_case(case), resume=resume, overwrite=overwrite,
                   may_change=getattr(module, "RESUME_MAY_CHANGE", ()), rerun=not resumable,
                   what=f"{case.kind} case {case.path}", part_of=part_of,
                   writes=getattr(module, "writes", lambda c: None)(case)):
        unused = unused_keys(case)
        with record(case, out, SCHEMAS[case.kind], command, ctx.resume, unused) as rec:
            res = module.run(case, out, ctx)
            status = res.summary.get("status") if isinstance(res.summary, dict) else None
            rec.status = str(status or "done")
            _report_warnings(case, out, res)
    res.files[:0] = [out / "case.toml", out / "provenance.toml"]
    return res


def _report_warnings(case: Case, out: Path, res: RunResult):
    """The case's warnings in the lines printed and at the end of ``run.log``."""
    if not case.warnings:
        return
    lines = [f"warning: {w}" for w in case.warnings]
    res.lines.extend(f"  {w}" for w in lines)
    log = out / "run.log"
    old = log.read_text(errors="replace") if log.is_file() else ""
    with atomic_write(log, "w") as fh:
        fh.write(old + "".join(w + "\n" for w in lines))
    if log not in res.files:
        res.files.append(log)


def run_point(raw: dict, base_path: str, folder: str) -> dict:
    """Run one sweep point (in a worker process); returns its result row.

    Never raises: a failure is returned as ``{"error": ...}``."""
    from ..threads import keep_freed_memory, limit_blas_threads

    limiter = limit_blas_threads()  # one BLAS thread per point (see pft_fem.threads)
    keep_freed_memory()
    folder = Path(folder)
    t0 = time.perf_counter()
    try:
        (folder / "result.json").unlink(missing_ok=True)  # it is computed again
        case = validate_point(raw, base_path)
        res = run_case(case, folder, None, resume=True,
                       command=f"sweep point of {base_path} (pft_fem.app.runner.run_point)",
                       part_of=folder.parent.parent)  # out/points/<hash>: the sweep's out
        summary = flatten_summary(res.summary)
        if "status" in summary:  # a run's own status (e.g. "stationary") is an output
            summary["run_status"] = summary.pop("status")
        row = {**summary, "status": "ok", "error": ""}
    except Exception as e:  # the sweep goes on; the row says what happened
        row = {"status": "failed", "error": f"{type(e).__name__}: {e}",
               "traceback": traceback.format_exc(limit=5)}
    finally:
        if limiter is not None:  # a point run in the caller's process leaves it as it was
            limiter.restore_original_limits()
    row["wall_seconds_point"] = time.perf_counter() - t0
    try:
        prepare_folder(folder)
        with journal(folder), atomic_write(folder / "result.json", "w") as fh:
            json.dump(row, fh, default=float)
    except (OSError, CaseError) as e:  # (not a folder: the row, unsaved, says why)
        if row["status"] == "ok":
            row.update(status="failed", error=f"{type(e).__name__}: {e}")
    return row


def raw_case(path) -> dict:
    """The merged raw dict of a case file (includes resolved)."""
    return read_toml(Path(path))
