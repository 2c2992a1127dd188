"""Case files: TOML, validated against a schema with clear errors.

A case file has a top-level ``kind`` and sections.  Every problem is
reported as one :class:`CaseError` whose message names the file, the key and
what is valid (unknown keys get a suggestion), never a traceback.

The sections of a kind are declared by its module in :mod:`pft_fem.app.kinds`;
sections that hold a parameter group of the solvers are *derived* from its
dataclass (:func:`section_from`): ``[material]`` from
:class:`~pft_fem.params.Material`, ``[scales]`` from
:class:`~pft_fem.params.Scales`, ``[fluid_law]`` from
:class:`~pft_fem.params.SoftGrainLaw` (with ``kind = "rigid"`` or ``"soft"``),
an avalanche's ``[time]`` from :class:`~pft_fem.params.StepperOptions`, so
defaults and ranges are written once.  A top-level ``include = ["other.toml"]``
merges other files first (paths relative to the including file); keys of the
including file win.

Overrides ``section.key=value`` (the CLI's ``--set``) are applied after
loading and validated the same way; values are parsed as TOML.  A table given to a
whole section (``--set 'material={u = 3.0, mu0 = 0.5}'``) merges into it key by key,
as ``--set material.u=3.0 --set material.mu0=0.5`` would: the section's other keys
keep their values (:data:`SET_HELP`); a table given to a key (``--set
'calibrate.bounds={u = [0.1, 10.0]}'``) is that key's new value.
"""

from __future__ import annotations

import copy
import difflib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..io import read_text_file
from ..params import (
    SCALAR_KINDS,
    Material,
    ParameterError,
    Scales,
    SoftGrainLaw,
    Spec,
    brief,
    check,
    slope_from_angle,
)

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["CaseError", "Key", "Case", "section_from", "COMMON", "TOP", "SLOPE_KEYS",
           "DEPTH_KEYS", "validate",
           "read_toml", "dotted_keys", "parse_override", "apply_override", "one_of", "slope_of",
           "slopes_of", "suggest", "SET_HELP"]


class CaseError(ValueError):
    """An invalid case file or override."""


_REQUIRED = object()


@dataclass(frozen=True, init=False)
class Key(Spec):
    """One key of a section: a :class:`~pft_fem.params.Spec` (its type, range or
    choices and documentation) carrying its default; without a default the key is
    required.  ``Key(type, default, low, high, low_open, high_open, choices, doc)``;
    ``type`` is one of :data:`~pft_fem.params.KINDS` (``float``, ``int``, ``bool``,
    ``str``, ``choice``, ``floats``, ``range``, ``path``, ``table``, ``any``)."""

    default: Any = _REQUIRED

    def __init__(self, type: str, default: Any = _REQUIRED, low: float = -math.inf,
                 high: float = math.inf, low_open: bool = False, high_open: bool = False,
                 choices=(), doc: str = "", *, fit=None, none_ok: bool = False):
        super().__init__(type, low, high, low_open, high_open, tuple(choices), doc, fit,
                         none_ok)
        object.__setattr__(self, "default", default)

    @classmethod
    def of(cls, spec: Spec, default: Any = _REQUIRED) -> Key:
        """The key of a parameter declared by ``spec`` (a dataclass field's)."""
        return cls(spec.kind, default, spec.low, spec.high, spec.low_open, spec.high_open,
                   spec.choices, spec.doc, fit=spec.fit, none_ok=spec.none_ok)

    @property
    def type(self) -> str:
        """The kind of value (the name case files use: :attr:`Spec.kind`)."""
        return self.kind

    @property
    def required(self):
        return self.default is _REQUIRED


def section_from(cls, exclude=(), **extra) -> dict:
    """The keys of a section derived from a :class:`~pft_fem.params.Parameters`
    dataclass (its defaults, ranges, choices and docs), plus ``extra`` keys."""
    out = {name: Key.of(spec, default) for name, (spec, default) in cls.specs().items()
           if name not in exclude}
    out.update(extra)
    return out


#: the slope of a chute, given as its tangent or its angle (one of the two)
SLOPE_KEYS = {
    "slope": Key("float", None, 0.0, math.inf, True, True, doc="chute slope tan(phi); or give "
                 "angle_deg"),
    "angle_deg": Key("float", None, 0.0, 90.0, True, True, doc="chute angle in degrees"),
}
#: the depth of a uniform layer, in grains or as a multiple of h_stop (one of the two)
DEPTH_KEYS = {
    "h": Key("float", None, 0.0, math.inf, True, True, doc="depth in grains; or give "
             "h_over_h_stop"),
    "h_over_h_stop": Key("float", None, 1.0, math.inf, False, True,
                         doc="depth as a multiple of h_stop at this slope; or give h"),
}

FLUID_LAW = {"kind": Key("choice", "rigid", choices=("rigid", "soft"),
                         doc="Eq. 26 (rigid grains) or Eq. 19 (soft grains)"),
             **section_from(SoftGrainLaw)}
COMMON = {"material": section_from(Material), "scales": section_from(Scales),
          "fluid_law": FLUID_LAW}

TOP = {
    "kind": Key("str", doc="case kind"),
    "name": Key("str", "", doc="label for plots and summaries"),
    "output_dir": Key("str", "", doc="output folder (default out/<case file stem>)"),
    "include": Key("any", [], doc="files merged before this one"),
    "description": Key("str", "", doc="free text about the case"),
}


@dataclass
class Case:
    """A validated case: ``kind``, resolved sections and where it came from."""

    kind: str
    data: dict
    path: Path | None = None
    overrides: list = field(default_factory=list)
    #: dotted keys (``section.key``) set by the case (anywhere), and those of them set
    #: only by an included file (not by the file itself or an override)
    given: frozenset = frozenset()
    inherited: frozenset = frozenset()
    #: the dotted keys the overrides set, and the inert keys of the case file without
    #: them (None: no overrides, or the file alone is no valid case)
    overridden: frozenset = frozenset()
    base_inert: frozenset | None = None
    #: what the case sets that has no effect (keys inherited from an include)
    warnings: list = field(default_factory=list)

    def section(self, name) -> dict:
        return self.data.get(name, {})

    @property
    def name(self):
        return self.data.get("name") or (self.path.stem if self.path else self.kind)

    def output_dir(self, override: str | None = None) -> Path:
        if override:
            return Path(override)
        out = self.data.get("output_dir")
        if out:
            p = Path(out)
            return p if p.is_absolute() or self.path is None else Path.cwd() / p
        stem = self.path.stem if self.path else self.kind
        return Path("out") / stem

    def material(self) -> Material:
        return Material(**self.section("material"))

    def scales(self) -> Scales:
        return Scales(**self.section("scales"))

    def fluid_law(self) -> SoftGrainLaw | None:
        fl = self.section("fluid_law")
        if fl.get("kind", "rigid") == "rigid":
            return None
        return SoftGrainLaw(alpha=fl["alpha"], beta=fl["beta"], xi=fl["xi"])

    def resolved(self) -> dict:
        """Plain dict of the case with numpy arrays as lists (for hashing, TOML)."""

        def conv(v):
            if isinstance(v, np.ndarray):
                return [float(x) for x in v]
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items() if x is not None}
            if isinstance(v, list):
                return [conv(x) for x in v]
            return v

        return conv({"kind": self.kind, **self.data})


_brief = brief  # the shortened repr of error messages (params.brief)


def suggest(name, valid):
    if not isinstance(name, str) or len(name) > 100:
        return ""
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _where(src, section, key):
    loc = f"{section}.{key}" if section else key
    return f"{src}: [{section}] {key}" if section else f"{src}: {loc}"


def _convert(src, section, key, spec: Key, value, base_dir: Path | None):
    """``value`` of ``[section] key`` converted and checked against ``spec``: scalars by
    :func:`pft_fem.params.check` (the check of the parameter dataclasses), the kinds
    only case files have here."""
    where = _where(src, section, key)
    t = spec.kind
    if t in SCALAR_KINDS:
        value = check(where, value, spec, CaseError)
        if t == "str":
            _check_length(where, value)
        return value
    if t == "any":
        return value
    if t == "table":
        if not isinstance(value, dict):
            raise CaseError(f"{where} must be a table {{key = value, ...}}, got {_brief(value)}")
        return value
    if t == "path":
        return _convert_path(where, value, base_dir)
    if t in ("range", "floats"):
        return _parse_range(where, value)
    raise AssertionError(t)


def _check_length(where, value):
    if isinstance(value, str) and len(value) > MAX_STRING:
        raise CaseError(f"{where} is {len(value)} characters long, more than the limit of "
                        f"{MAX_STRING}")


def _convert_path(where, value, base_dir: Path | None):
    _check_length(where, value)
    if not isinstance(value, str):
        raise CaseError(f"{where} must be a file path string, got {_brief(value)}")
    if not value:
        return ""
    p = Path(value)
    if not p.is_absolute() and base_dir is not None:
        p = base_dir / p
    if not p.exists():
        raise CaseError(f"{where}: file not found: {p}")
    if p.is_dir():
        raise CaseError(f"{where}: {p} is a folder, not a file")
    return str(p.resolve())  # the same case from any working folder


def _number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _parse_range(where, value):
    if _number(value):
        if not math.isfinite(value):
            raise CaseError(f"{where} = {value!r} must be finite")
        return np.array([float(value)])
    if isinstance(value, list):
        if not value or not all(_number(x) for x in value):
            raise CaseError(f"{where} must be a non-empty list of numbers, got {_brief(value)}")
        if len(value) > MAX_VALUES:
            raise CaseError(f"{where} has {len(value)} values, more than the limit of "
                            f"{MAX_VALUES}")
        arr = np.array(value, dtype=float)
        if not np.all(np.isfinite(arr)):
            raise CaseError(f"{where} must hold finite numbers, got {_brief(value)}")
        return arr
    if isinstance(value, dict):
        return _parse_table_range(where, value)
    raise CaseError(f"{where} must be a number, a list of numbers or {{start, stop, num}}, "
                    f"got {_brief(value)}")


def _parse_table_range(where, value):
    allowed = {"start", "stop", "num", "step"}
    extra = set(value) - allowed
    if extra:
        k = sorted(map(str, extra))[0]
        raise CaseError(f"{where}: unknown key {_brief(k)}{suggest(k, allowed)}; valid keys: "
                        f"start, stop, num (or step)")
    for k in ("start", "stop"):
        if k not in value:
            raise CaseError(f"{where}: missing {k!r} (a range is {{start, stop, num}})")
    a, b = value["start"], value["stop"]
    if not all(_number(x) and math.isfinite(x) for x in (a, b)):
        raise CaseError(f"{where}: start and stop must be finite numbers, got start = "
                        f"{_brief(a)}, stop = {_brief(b)}")
    if "num" in value and "step" in value:
        raise CaseError(f"{where}: give num or step, not both")
    if "num" in value:
        n = value["num"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise CaseError(f"{where}: num must be an integer >= 1, got {_brief(n)}")
        if n > MAX_VALUES:
            raise CaseError(f"{where}: num = {n} is more than the limit of {MAX_VALUES} values")
        return np.linspace(float(a), float(b), n)
    if "step" in value:
        s = value["step"]
        if not _number(s) or not math.isfinite(s) or s <= 0:
            raise CaseError(f"{where}: step must be a positive finite number, got {_brief(s)}")
        count = (float(b) - float(a)) / float(s) + 1
        if count > MAX_VALUES:
            raise CaseError(f"{where}: start {a:g} to stop {b:g} by step {s:g} gives "
                            f"{count:.3g} values, more than the limit of {MAX_VALUES}")
        return np.arange(float(a), float(b) + 0.5 * s, float(s))
    raise CaseError(f"{where}: give num or step")


def _merge(base: dict, top: dict) -> dict:
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


#: limits of what a case file may ask for (a larger value is a typo, not a request)
MAX_INCLUDE_DEPTH = 32
MAX_INCLUDE_FILES = 256
MAX_FILE_BYTES = 4_000_000
MAX_STRING = 4096
MAX_VALUES = 100_000  # values of one list or range


def _load_toml(path: Path) -> dict:
    text = read_text_file(path, "case file", MAX_FILE_BYTES, CaseError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"{path}: not valid TOML: {e}") from None
    except RecursionError:
        raise CaseError(f"{path}: not valid TOML: nested too deeply") from None


def read_toml(path: Path, seen=(), _cache=None, own: dict | None = None) -> dict:
    """The case file ``path`` with its includes merged (each file read once).
    ``own``: a dict that receives the file's own keys (without its includes')."""
    path = Path(path)
    cache = {} if _cache is None else _cache
    if len(seen) > MAX_INCLUDE_DEPTH:
        raise CaseError(f"{path}: includes nested more than {MAX_INCLUDE_DEPTH} deep "
                        f"(through {seen[0]})")
    raw = _load_toml(path)
    inc = raw.pop("include", [])
    if own is not None:
        own.update(copy.deepcopy(raw))
    if isinstance(inc, str):
        inc = [inc]
    if not isinstance(inc, list) or not all(isinstance(x, str) for x in inc):
        raise CaseError(f"{path}: include must be a file path or a list of paths")
    merged: dict = {}
    for name in inc:
        if not name.strip():
            raise CaseError(f"{path}: include {_brief(name)} is empty: give a file name")
        p = (path.parent / name).resolve()
        if p in seen or p == path.resolve():
            raise CaseError(f"{path}: include cycle through {p}")
        if not p.exists():
            raise CaseError(f"{path}: included file not found: {p}")
        if p.is_dir():
            raise CaseError(f"{path}: include {_brief(name)} is a folder ({p}), not a file")
        if p not in cache:
            if len(cache) >= MAX_INCLUDE_FILES:
                raise CaseError(f"{path}: more than {MAX_INCLUDE_FILES} included files")
            cache[p] = read_toml(p, seen + (p,), cache)
        merged = _merge(merged, cache[p])
    return _merge(merged, raw)


def dotted_keys(raw: dict) -> set:
    """``{"section.key", "top_key"}`` of a raw case dict (one level of sections), and
    ``"section.key.entry"`` of the entries of a key whose value is a table (e.g. the
    parameters of ``[calibrate] bounds``)."""
    out = set()
    for k, v in raw.items():
        if isinstance(v, dict):
            for sub, x in v.items():
                out.add(f"{k}.{sub}")
                if isinstance(x, dict):
                    out.update(f"{k}.{sub}.{e}" for e in x)
        else:
            out.add(k)
    return out


def parse_override(text: str):
    """Parse ``section.key=value`` (value in TOML syntax) into ``(path, value)``."""
    if "=" not in text:
        raise CaseError(f"override {_brief(text)} must look like section.key=value")
    k, v = text.split("=", 1)
    k = k.strip()
    try:
        val = tomllib.loads(f"x = {v.strip()}")["x"]
    except tomllib.TOMLDecodeError:
        val = v.strip()  # bare string
    parts = k.split(".")
    if not all(parts):
        raise CaseError(f"override {_brief(text)}: empty key")
    return parts, val


#: what ``--set`` does (the CLI's help text of the option)
SET_HELP = ("override a case parameter: SECTION.KEY=VALUE, the value in TOML syntax; a table "
            "given to a whole section (SECTION={KEY = VALUE, ...}) merges into it key by key, "
            "the section's other keys kept; repeatable")


def apply_override(data: dict, parts, value):
    """Set the key ``parts`` (``["section", "key"]``) of the raw case ``data`` to
    ``value``.  A table given to a whole section (``parts == ["section"]``) merges into
    it key by key (the section's other keys keep their values); an empty one sets
    nothing and is refused."""
    if parts[0] == "include":
        raise CaseError("override include=...: includes are merged when the case file is read; "
                        "--set cannot add one: write include = [...] in the case file")
    if len(parts) == 1 and isinstance(value, dict) and isinstance(data.get(parts[0], {}), dict):
        if not value:
            raise CaseError(f"override {parts[0]}={{}}: an empty table sets no key of "
                            f"[{parts[0]}]; give {parts[0]}.KEY=VALUE")
        for k, v in value.items():
            apply_override(data, [parts[0], k], v)
        return
    d = data
    for p in parts[:-1]:
        nxt = d.get(p)
        if nxt is None:
            nxt = d[p] = {}
        elif not isinstance(nxt, dict):
            raise CaseError(f"override {'.'.join(parts)}: {p!r} is not a section")
        d = nxt
    d[parts[-1]] = value


def validate(raw: dict, schemas: dict, src: str = "<case>",
             base_dir: Path | None = None) -> tuple[str, dict]:
    """Validate a raw case dict against ``schemas`` (``{kind: {section: {key: Key}}}``);
    return ``(kind, data)`` with defaults filled in."""
    SCHEMAS = schemas
    kind = raw.get("kind")
    if kind is None:
        raise CaseError(f"{src}: missing top-level key 'kind'; valid kinds: "
                        f"{', '.join(sorted(SCHEMAS))}")
    if not isinstance(kind, str) or kind not in SCHEMAS:
        raise CaseError(f"{src}: kind = {_brief(kind)} is not valid"
                        f"{suggest(str(kind), SCHEMAS)}; valid kinds: {', '.join(sorted(SCHEMAS))}")
    schema = SCHEMAS[kind]
    data: dict = {}
    for key, value in raw.items():
        if key in TOP:
            if key not in ("kind", "include"):
                data[key] = _convert(src, "", key, TOP[key], value, base_dir)
            continue
        if key not in schema:
            valid = sorted(set(TOP) | set(schema))
            raise CaseError(f"{src}: unknown key {_brief(key)}{suggest(key, valid)}; valid "
                            f"top-level keys and sections for kind {_brief(kind)}: "
                            f"{', '.join(valid)}")
        if not isinstance(value, dict):
            raise CaseError(f"{src}: {_brief(key)} must be a section [{key}], got "
                            f"{_brief(value)}")
    for sec, keys in schema.items():
        given = raw.get(sec, {})
        out = {}
        for k, v in given.items():
            if k not in keys:
                raise CaseError(f"{src}: unknown key {_brief(k)} in [{sec}]{suggest(k, keys)}; "
                                f"valid keys: {', '.join(sorted(keys))}")
            if v is None:
                continue
            out[k] = _convert(src, sec, k, keys[k], v, base_dir)
        for k, spec in keys.items():
            if k not in out:
                if spec.required:
                    raise CaseError(f"{src}: missing required key {_brief(k)} in [{sec}]")
                out[k] = spec.default
        data[sec] = out
    return kind, data


def one_of(case: Case, section: str, *names, required=True):
    """Return ``(name, value)`` of exactly one of ``names`` given in ``section``."""
    sec = case.section(section)
    given = [n for n in names if sec.get(n) is not None]
    if len(given) > 1:
        raise CaseError(f"{case.path}: [{section}] give only one of {', '.join(names)}")
    if not given:
        if required:
            raise CaseError(f"{case.path}: [{section}] needs one of {', '.join(names)}")
        return None, None
    return given[0], sec[given[0]]


def slope_of(case: Case, section: str, slope_key="slope", angle_key="angle_deg") -> float:
    """The chute slope of ``section``, given as ``slope`` (tan phi) or ``angle_deg``."""
    name, val = one_of(case, section, slope_key, angle_key)
    try:
        return float(val) if name == slope_key else slope_from_angle(val)
    except ParameterError as e:
        raise CaseError(f"{case.path}: [{section}] {e}") from None


def slopes_of(case: Case, section: str, angle_key="angles_deg", slope_key="slopes"):
    """The slopes of ``section``, given as ``slopes`` or ``angles_deg`` (lists or ranges)."""
    name, val = one_of(case, section, angle_key, slope_key)
    if name == angle_key:
        if np.any(val <= 0) or np.any(val >= 90):
            raise CaseError(f"{case.path}: [{section}] {angle_key} must lie in (0, 90) degrees")
        return np.atleast_1d(slope_from_angle(val))
    if np.any(val <= 0):
        raise CaseError(f"{case.path}: [{section}] {slope_key} must be > 0")
    return np.atleast_1d(val)
