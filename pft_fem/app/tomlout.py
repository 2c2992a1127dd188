"""Case files written back as commented TOML: the resolved case of a run
(``case.toml`` in every output folder), the templates of ``pft new`` and the
key listing of ``pft keys``.

Every key is written with its value in TOML syntax and its documentation as a
comment; a key that is not set (an alternative such as ``angle_deg`` beside
``slope``, or a value derived from others such as the bed thickness) is written
as a comment, so the file lists every key of its kind; so is a key that has no
effect on the case (the kind's ``unused_keys``, e.g. an avalanche's ``Nx`` when
``x_grading = "front"`` sets the columns), with the reason.  Reading the written
file back (:func:`pft_fem.app.runner.load_case`) gives the same case.
"""

from __future__ import annotations

import math
import re

import numpy as np

from .schema import TOP, Key

__all__ = ["toml_value", "key_line", "unused_line", "describe_key", "case_text",
           "undecodable", "escape_undecodable"]

_BARE = re.compile(r"^[A-Za-z0-9_-]+$")
#: the lone surrogates by which Python gives bytes that are not UTF-8 in file names and
#: arguments (U+DC80..U+DCFF for the bytes 0x80..0xff), and any other lone surrogate
_SURROGATE = re.compile("[\ud800-\udfff]")


def undecodable(text: str):
    """The first byte of ``text`` that is not UTF-8 (as ``"0xff"``), or ``None``: a file
    name or argument Python read with such bytes holds them as lone surrogates, which
    no UTF-8 file (a TOML file) can hold."""
    m = _SURROGATE.search(text)
    if m is None:
        return None
    code = ord(m.group())
    return f"0x{code - 0xDC00:02x}" if 0xDC80 <= code <= 0xDCFF else f"U+{code:04X}"


def escape_undecodable(text: str) -> str:
    """``text`` with each byte that is not UTF-8 written ``\\xNN`` (the way Python shows
    it in a bytes value; another lone surrogate ``\\uNNNN``): text a UTF-8 file can
    hold, for a record (a command line, a folder) rather than for a value to read back."""
    def sub(m):
        code = ord(m.group())
        return f"\\x{code - 0xDC00:02x}" if 0xDC80 <= code <= 0xDCFF else f"\\u{code:04x}"

    return _SURROGATE.sub(sub, text)


def toml_value(v) -> str:
    """``v`` in TOML syntax (inline tables and arrays for nested values)."""
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        x = float(v)
        if math.isnan(x):
            return "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        if not v:
            return "{}"
        return "{ " + ", ".join(f"{_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {type(v).__name__} {v!r}")


def _string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _key(k: str) -> str:
    return k if _BARE.match(k) else _string(k)


def describe_key(spec: Key) -> str:
    """One line: the type, the range or the options, and the documentation."""
    t = spec.type
    if t == "choice":
        what = "one of " + ", ".join(toml_value(c) for c in spec.choices)
    elif t in ("float", "int"):
        what = t
        if math.isfinite(spec.low) or math.isfinite(spec.high):
            lb = "(" if spec.low_open else "["
            hb = ")" if spec.high_open else "]"
            what += f" in {lb}{spec.low:g}, {spec.high:g}{hb}"
    elif t == "range":
        what = "numbers: a list, or { start, stop, num }"
    elif t == "floats":
        what = "list of numbers"
    elif t == "path":
        what = "file path (relative to the case file)"
    elif t == "any":
        what = "table or list"
    else:
        what = t
    return f"{what}: {spec.doc}" if spec.doc else what


def _plain(v):
    """Arrays as lists of floats, for writing."""
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def key_line(name: str, spec: Key, value=None, comment: bool = True, width: int = 34) -> str:
    """``name = value  # description``; a comment line if ``value`` is None or not finite
    (TOML cannot give "unset", and a case file takes no infinite values)."""
    desc = describe_key(spec)
    unset = value is None or (isinstance(value, float) and not math.isfinite(value))
    if unset:
        note = "not set" if value is None else f"default {toml_value(value)}"
        return f"# {name}: {note}; {desc}"
    text = f"{name} = {toml_value(_plain(value))}"
    if not comment:
        return text
    return f"{text:<{width}} # {desc}"


def unused_line(name: str, spec: Key, value, why: str) -> str:
    """``# name: not used: why; description``: a key that has no effect on the case."""
    given = "" if value is None or value == spec.default else f" (given {toml_value(value)})"
    return f"# {name}: not used{given}: {why}; {describe_key(spec)}"


def case_text(kind: str, data: dict, schema: dict, header=(), top=None, unused=None) -> str:
    """The commented TOML of a case: ``data`` is ``{section: {key: value}}`` plus the
    top-level keys; ``schema`` the kind's ``{section: {key: Key}}``; ``unused``:
    ``{"section.key": why}`` of keys written as comments because they have no effect."""
    unused = unused or {}
    lines = [f"# {h}" if h else "#" for h in header]
    lines.append(f"kind = {toml_value(kind)}")
    top = TOP if top is None else top
    for k in ("name", "description"):
        if data.get(k):
            lines.append(key_line(k, top[k], data[k], comment=False))
    for sec, keys in schema.items():
        values = data.get(sec, {})
        lines += ["", f"[{sec}]"]
        for k, spec in keys.items():
            why = unused.get(f"{sec}.{k}")
            lines.append(key_line(k, spec, values.get(k)) if why is None
                         else unused_line(k, spec, values.get(k), why))
    return "\n".join(lines) + "\n"
