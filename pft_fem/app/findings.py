"""The findings registry (``cases/paper/findings.toml``): what the model answers to
the paper's statements, each value read from the output of a figure of the
manifest, with a tolerance and a verdict.

Two tables of entries:

* ``[[finding]]``: a statement of the paper (``where``, ``paper``, optionally
  ``paper_value``) against the model's answer (``answer``, ``value``, ``unit``),
  a ``verdict`` (reproduced, explained discrepancy, contradicted, open) and
  ``why``;
* ``[[result]]``: a supporting number the results pages quote (``title``,
  ``value``, ``unit``).

Both name the manifest ``figure`` whose output holds the value and ``read``:
where in that output folder it is (a CSV column and row, or a TOML/JSON key;
several reads combined by ``expr``).  ``pft reproduce --check`` runs the figures
and compares every value with the registry (``--quick``: the entries with a
``quick`` variant, on the manifest's short settings); ``--record`` writes the
measured values into the registry instead.  The docs quote the registry through
the roles of ``docs/_ext/pft_docs.py`` and the generated blocks of the README
(:func:`render_blocks`), never by hand.

A light module (TOML and CSV only): the docs build and ``pft reproduce --help``
use it without loading the solvers.
"""

from __future__ import annotations

import ast
import csv
import io
import json
import math
import operator
import re
from dataclasses import dataclass
from pathlib import Path

from ..io import read_bytes_file, read_text_file
from .manifest import default_manifest, read_manifest
from .schema import CaseError, suggest

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover
    import tomli as tomllib

__all__ = ["Finding", "Check", "VERDICTS", "TOPICS", "default_registry", "load_findings",
           "read_value", "check", "format_value", "findings_table", "render_blocks",
           "record_values", "read_timings", "format_seconds", "default_timings", "render_file"]

VERDICTS = ("reproduced", "explained discrepancy", "contradicted", "open")
TOPICS = ("steady", "dispersion", "solitary", "travelling", "transverse", "joint_fit")
_KEYS = {
    "finding": {"id", "topic", "claims", "where", "paper", "paper_value", "answer", "value",
                "unit", "digits", "tolerance", "abs_tolerance", "figure", "read", "expr",
                "verdict", "why", "quick", "command", "title", "row"},
    "result": {"id", "topic", "title", "value", "unit", "digits", "tolerance",
               "abs_tolerance", "figure", "read", "expr", "quick", "command"},
}
_REQUIRED = {
    "finding": ("id", "topic", "where", "paper", "answer", "value", "figure", "read",
                "verdict", "why"),
    "result": ("id", "topic", "title", "value", "figure", "read"),
}
_READ_KEYS = {"file", "column", "key", "row", "index", "reduce"}
_QUICK_KEYS = {"value", "tolerance", "abs_tolerance"}
#: the largest output file a read of the registry takes (bytes)
OUTPUT_LIMIT = 200_000_000
def _finite(values):
    out = [v for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    if not out:
        raise CaseError("no finite value among the rows read")
    return out


_REDUCE = {"max": max, "min": min, "first": lambda v: v[0], "last": lambda v: v[-1],
           "mean": lambda v: sum(v) / len(v), "count": len,
           # the same over the finite values only (a column NaN where it does not apply)
           "finite_max": lambda v: max(_finite(v)), "finite_min": lambda v: min(_finite(v)),
           "finite_count": lambda v: len([x for x in v if isinstance(x, (int, float))
                                          and math.isfinite(x)])}


def default_registry() -> Path:
    """``findings.toml`` beside the figure manifest of this clone."""
    return default_manifest().parent / "findings.toml"


def default_timings() -> Path:
    """The times measured by ``benchmarks/timings.py``."""
    return default_manifest().parents[2] / "benchmarks" / "results" / "timings.toml"


@dataclass(frozen=True)
class Finding:
    """One entry of the registry (a ``[[finding]]`` or a ``[[result]]``)."""

    id: str
    table: str  # "finding" or "result"
    topic: str
    value: object
    figure: str
    read: dict
    expr: str | None = None
    unit: str = ""
    digits: int = 3
    tolerance: float | None = None
    abs_tolerance: float | None = None
    quick: dict | None = None
    title: str = ""
    where: str = ""
    paper: str = ""
    paper_value: object = None
    answer: str = ""
    verdict: str = ""
    why: str = ""
    claims: tuple = ()
    command: str = ""
    source: str = ""  # the registry file

    def expected(self, quick=False):
        """(value, relative tolerance, absolute tolerance) of the full or quick run."""
        if quick:
            q = self.quick or {}
            return (q.get("value"), q.get("tolerance", self.tolerance),
                    q.get("abs_tolerance", self.abs_tolerance))
        return self.value, self.tolerance, self.abs_tolerance

    def shown(self, what="value") -> str:
        """The value as the docs print it: ``value`` (with unit), ``bare``, ``paper``,
        ``verdict``, ``answer`` (the sentence with the value put in)."""
        if what == "value":
            return format_value(self.value, self.digits, self.unit)
        if what == "bare":
            return format_value(self.value, self.digits, "")
        if what == "paper":
            if self.paper_value is None:
                return self.paper
            return format_value(self.paper_value, None, self.unit)
        if what == "verdict":
            return self.verdict
        if what == "answer":
            return self.answer.replace("{value}", self.shown("value"))
        raise CaseError(f"finding {self.id!r}: no field {what!r}; valid: value, bare, paper, "
                        "verdict, answer")

    @property
    def run_command(self) -> str:
        """The command that computes it (the entry's own, else its figure's)."""
        return self.command or f"pft reproduce --only {self.figure}"


def _err(src, entry, msg):
    return CaseError(f"{src}: {entry}: {msg}")


def _check_read(src, name, read, expr):
    reads = read if expr else {"_": read}
    if not isinstance(read, dict) or not reads:
        raise _err(src, name, "read must be a table (file, column or key, row, ...)")
    for label, r in reads.items():
        if not isinstance(r, dict):
            raise _err(src, name, f"read.{label} must be a table")
        bad = sorted(set(r) - _READ_KEYS)
        if bad:
            raise _err(src, name, f"unknown read key {bad[0]!r}{suggest(bad[0], _READ_KEYS)}; "
                                  f"valid: {', '.join(sorted(_READ_KEYS))}")
        if "file" not in r or ("column" not in r and "key" not in r):
            raise _err(src, name, "a read needs file and column (CSV) or key (TOML/JSON)")
        if r.get("reduce") is not None and r["reduce"] not in _REDUCE:
            raise _err(src, name, f"reduce {r['reduce']!r}; valid: {', '.join(_REDUCE)}")
    if expr:
        try:
            _evaluate(expr, {k: 1.0 for k in reads})  # names and syntax
        except CaseError:
            raise
        except (ZeroDivisionError, OverflowError, ValueError):
            pass  # the arithmetic of the stand-in values, not the expression


def _entry(src, table, raw, figures) -> Finding:
    name = f"[[{table}]] {raw.get('id', '?')!r}"
    bad = sorted(set(raw) - _KEYS[table])
    if bad:
        raise _err(src, name, f"unknown key {bad[0]!r}{suggest(bad[0], _KEYS[table])}; valid: "
                              f"{', '.join(sorted(_KEYS[table]))}")
    missing = [k for k in _REQUIRED[table] if k not in raw]
    if missing:
        raise _err(src, name, f"missing {', '.join(missing)}")
    if raw["topic"] not in TOPICS:
        raise _err(src, name, f"topic {raw['topic']!r}; valid: {', '.join(TOPICS)}")
    if table == "finding" and raw["verdict"] not in VERDICTS:
        raise _err(src, name, f"verdict {raw['verdict']!r}; valid: {', '.join(VERDICTS)}")
    if figures is not None and raw["figure"] not in figures:
        raise _err(src, name, f"figure {raw['figure']!r} is not in the manifest"
                              f"{suggest(raw['figure'], figures)}")
    if isinstance(raw["value"], (int, float)) and "tolerance" not in raw \
            and "abs_tolerance" not in raw:
        raise _err(src, name, "a numeric value needs tolerance (relative) or abs_tolerance")
    quick = raw.get("quick")
    if quick is not None:
        if not isinstance(quick, dict) or "value" not in quick \
                or set(quick) - _QUICK_KEYS:
            raise _err(src, name, f"quick must be a table of {', '.join(sorted(_QUICK_KEYS))}"
                                  " with a value")
    _check_read(src, name, raw["read"], raw.get("expr"))
    kw = {k: raw[k] for k in raw if k not in ("claims",)}
    return Finding(table=table, claims=tuple(raw.get("claims", ())), source=str(src), **kw)


def load_findings(path=None, manifest=None) -> list:
    """Every entry of the registry, validated (unknown keys, verdicts, topics,
    figures not in the manifest and duplicate ids are :class:`CaseError`)."""
    path = Path(path) if path is not None else default_registry()
    text = read_text_file(path, "findings registry", exc=CaseError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"{path}: not valid TOML: {e}") from None
    bad = sorted(set(data) - set(_KEYS))
    if bad:
        raise CaseError(f"{path}: unknown table {bad[0]!r}; valid: [[finding]], [[result]]")
    figures = None
    if manifest is not False:
        figures = [f["id"] for f in read_manifest(manifest)]
    out, seen = [], set()
    for table in ("finding", "result"):
        for raw in data.get(table, []):
            f = _entry(path, table, raw, figures)
            if f.id in seen:
                raise CaseError(f"{path}: id {f.id!r} appears twice")
            seen.add(f.id)
            out.append(f)
    return out


# ---- reading a value from a run's output ------------------------------------------------

def _number(text):
    try:
        return float(text)
    except (TypeError, ValueError):
        return text


def _same(a, b) -> bool:
    a, b = _number(a), _number(b)
    if isinstance(a, float) and isinstance(b, (int, float)) and not isinstance(b, bool):
        return math.isclose(a, float(b), rel_tol=1e-9, abs_tol=1e-12)
    return str(a) == str(b)


def _output_text(path: Path) -> str:
    """The text of an output file a read names (a regular file, read with a bound)."""
    return read_text_file(path, "output file", OUTPUT_LIMIT, CaseError)


def _csv_value(path: Path, r: dict):
    try:
        rows = list(csv.DictReader(io.StringIO(_output_text(path), newline="")))
    except csv.Error as e:
        raise CaseError(f"{path}: not a valid CSV file ({e})") from None
    col = r["column"]
    if rows and col not in rows[0]:
        raise CaseError(f"{path}: no column {col!r}{suggest(col, list(rows[0]))}; columns: "
                        f"{', '.join(rows[0])}")
    for k, v in (r.get("row") or {}).items():
        if rows and k not in rows[0]:
            raise CaseError(f"{path}: no column {k!r} to select rows by")
        rows = [x for x in rows if _same(x[k], v)]
    if "index" in r:
        try:
            rows = [rows[int(r["index"])]]
        except IndexError:
            raise CaseError(f"{path}: no row {r['index']} ({len(rows)} selected)") from None
    values = [_number(x[col]) for x in rows]
    if r.get("reduce"):
        if not values:
            raise CaseError(f"{path}: no row matches {r.get('row')}")
        return _REDUCE[r["reduce"]](values)
    if len(values) != 1:
        raise CaseError(f"{path}: {len(values)} rows match {r.get('row') or 'the read'} "
                        f"(need one; give row, index or reduce)")
    return values[0]


def _key_value(path: Path, key: str):
    text = _output_text(path)
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except ValueError as e:  # json.JSONDecodeError, tomllib.TOMLDecodeError
        raise CaseError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: "
                        f"{e}") from None
    for part in key.split("."):
        if not isinstance(data, dict) or part not in data:
            raise CaseError(f"{path}: no key {key!r}")
        data = data[part]
    return data


def _read_one(r: dict, folder: Path):
    path = Path(folder) / r["file"]
    if not path.exists():
        raise CaseError(f"{path}: no such output file (has its figure run?)")
    if "column" in r:
        return _csv_value(path, r)
    return _key_value(path, r["key"])


_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.USub: operator.neg,
        ast.UAdd: operator.pos}
_FUNCS = {"abs": abs, "min": min, "max": max, "log": math.log, "exp": math.exp,
          "sqrt": math.sqrt}


def _evaluate(expr: str, names: dict):
    """``expr`` (+ - * / **, parentheses, numbers, the names, abs, min, max, log, exp,
    sqrt)."""
    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        if isinstance(node, ast.Name) and node.id in names:
            return names[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                and node.func.id in _FUNCS and not node.keywords:
            return _FUNCS[node.func.id](*[ev(a) for a in node.args])
        raise CaseError(f"expr {expr!r}: {ast.dump(node)[:60]} is not allowed (numbers, the "
                        f"names {', '.join(names)}, + - * / **, abs, min, max, log, exp, sqrt)")
    try:
        tree = ast.parse(expr, mode="eval")
    except SyntaxError:
        raise CaseError(f"expr {expr!r} is not an expression") from None
    return ev(tree)


def read_value(finding: Finding, folder):
    """The value of ``finding`` in the output folder of its figure."""
    if finding.expr:
        names = {k: _read_one(r, folder) for k, r in finding.read.items()}
        bad = [k for k, v in names.items() if not isinstance(v, (int, float))]
        if bad:
            raise CaseError(f"finding {finding.id!r}: read {bad[0]} is not a number "
                            f"({names[bad[0]]!r})")
        return float(_evaluate(finding.expr, names))
    return _read_one(finding.read, folder)


# ---- the check ----------------------------------------------------------------------------

@dataclass
class Check:
    """One finding against its recomputed value."""

    finding: Finding
    expected: object
    measured: object = None
    ok: bool = False
    message: str = ""
    quick: bool = False

    def row(self):
        f = self.finding
        return [f.id, f.figure, _plain(self.expected), _plain(self.measured), self.tol_text,
                "ok" if self.ok else "FAILED", self.message]

    @property
    def tol_text(self):
        _, rel, ab = self.finding.expected(self.quick)
        return " ".join(x for x in (f"rel {rel:g}" if rel is not None else "",
                                    f"abs {ab:g}" if ab is not None else "") if x) or "equal"


def _plain(v):
    return f"{v:.8g}" if isinstance(v, float) else ("" if v is None else str(v))


def within(measured, expected, rel, ab) -> bool:
    """``measured`` equals ``expected`` to the relative or absolute tolerance (strings:
    equal)."""
    if isinstance(expected, str) or isinstance(measured, str):
        return str(measured) == str(expected)
    m, e = float(measured), float(expected)
    if math.isnan(m) or math.isnan(e):
        return math.isnan(m) and math.isnan(e)
    limit = max(abs(e) * (rel or 0.0), ab or 0.0)
    return abs(m - e) <= limit


def check(findings, folders: dict, quick=False) -> list:
    """Each finding (with a ``quick`` variant when ``quick``) read from
    ``folders[figure]`` and compared with the registry."""
    out = []
    for f in findings:
        if quick and f.quick is None:
            continue
        expected, rel, ab = f.expected(quick)
        c = Check(f, expected, quick=quick)
        folder = folders.get(f.figure)
        try:
            if folder is None:
                raise CaseError(f"figure {f.figure!r} did not run")
            c.measured = read_value(f, folder)
            c.ok = within(c.measured, expected, rel, ab)
            if not c.ok:
                c.message = (f"measured {_plain(c.measured)}, registry {_plain(expected)} "
                             f"({c.tol_text})")
        except (CaseError, OSError, ValueError, TypeError) as e:
            c.message = str(e)
        out.append(c)
    return out


# ---- writing measured values back --------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, float):
        return repr(float(f"{v:.10g}"))
    return repr(v)


def record_values(path, measured: dict, quick=False) -> list:
    """Write the measured values (``{id: value}``) into the registry file at ``path``
    (the ``value`` line of each entry, or the ``value`` of its ``quick`` table); the
    rest of the file is kept as it is.  Returns the ids written."""
    path = Path(path)
    text = read_text_file(path, "findings registry", exc=CaseError)
    blocks = re.split(r"(?m)^(?=\[\[(?:finding|result)\]\])", text)
    done = []
    for i, block in enumerate(blocks):
        m = re.search(r'(?m)^id\s*=\s*"([^"]+)"', block)
        if not m or m.group(1) not in measured:
            continue
        value = _toml_value(measured[m.group(1)])
        if quick:
            new, n = re.subn(r"(?m)^(quick\s*=\s*\{\s*value\s*=\s*)([^,}]+)",
                             lambda x, v=value: x.group(1) + v, block, count=1)
        else:
            new, n = re.subn(r"(?m)^(value\s*=\s*)(.*)$", lambda x, v=value: x.group(1) + v,
                             block, count=1)
        if n:
            blocks[i] = new
            done.append(m.group(1))
    from ..io import atomic_write

    with atomic_write(path, "w") as fh:
        fh.write("".join(blocks))
    return done


# ---- what the docs print -----------------------------------------------------------------

def format_value(value, digits=3, unit="") -> str:
    """``value`` at ``digits`` significant digits (``None``: as given), with its unit."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        text = str(value)
    elif isinstance(value, int) and (digits is None or len(str(abs(value))) <= digits):
        text = str(value)
    elif digits is None:
        text = f"{value:g}"
    else:
        v = float(value)
        if v == 0 or not math.isfinite(v):
            text = f"{v:g}"
        else:
            exp = math.floor(math.log10(abs(v)))
            if -4 <= exp < 6:
                text = f"{v:.{max(digits - 1 - exp, 0)}f}"
            else:
                mant, _, e = f"{v:.{digits - 1}e}".partition("e")
                text = f"{mant}e{int(e)}"
        text = "−" + text[1:] if text.startswith("-") else text
    if not unit:
        return text
    if unit in ("%", "°"):
        return f"{text}{unit}"
    if unit == "deg":
        return f"{text}°"
    return f"{text} {unit}"


def findings_table(findings, ids=None, topic=None, command=True) -> str:
    """A Markdown table: the paper's claim | the model's answer | verdict (| command)."""
    rows = [f for f in findings if f.table == "finding"]
    if ids is not None:
        by_id = {f.id: f for f in rows}
        unknown = [i for i in ids if i not in by_id]
        if unknown:
            raise CaseError(f"no finding {unknown[0]!r}{suggest(unknown[0], by_id)}")
        rows = [by_id[i] for i in ids]
    if topic is not None:
        rows = [f for f in rows if f.topic == topic]
    head = "| the paper | the model | verdict |" + (" command |" if command else "")
    lines = [head, "|---|---|---|" + ("---|" if command else "")]
    for f in rows:
        cells = [f"{f.paper} ({f.where})", f.shown("answer"), f.verdict]
        if command:
            cells.append(f"`{f.run_command}`")
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)


def read_timings(path=None) -> dict:
    """The times of ``benchmarks/results/timings.toml``: ``{key: {seconds, what,
    command, ...}}`` and ``machine``."""
    path = Path(path) if path is not None else default_timings()
    if not path.exists():
        raise CaseError(f"timings not found: {path} (python benchmarks/timings.py writes it)")
    text = read_text_file(path, "timings file", exc=CaseError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise CaseError(f"timings file {path}: not valid TOML: {e}") from None


def format_seconds(seconds: float) -> str:
    """``54 s``, ``3 min 24 s``, ``1 h 12 min``."""
    s = round(float(seconds))
    if s < 100:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s" if s < 600 else f"{round(s / 60)} min"
    return f"{s // 3600} h {round((s % 3600) / 60)} min"


def timing_text(timings: dict, key: str) -> str:
    entries = timings.get("time", {})
    if key not in entries:
        raise CaseError(f"no timing {key!r}{suggest(key, entries)}; measured: "
                        f"{', '.join(entries)}")
    return format_seconds(entries[key]["seconds"])


_BLOCK = re.compile(r"<!-- pft:(?P<what>[a-z_]+)(?P<arg>[^>]*?) -->(?P<body>.*?)"
                    r"<!-- /pft:(?P=what) -->", re.S)


def render_blocks(text: str, findings=None, timings=None) -> str:
    """``text`` with every generated block made again from the registry and the
    timings: ``<!-- pft:findings id1 id2 ... -->...<!-- /pft:findings -->`` (a table),
    ``<!-- pft:finding ID[:what] -->...<!-- /pft:finding -->`` and
    ``<!-- pft:timing KEY -->...<!-- /pft:timing -->`` (inline)."""
    state = {}

    def regs():
        if "f" not in state:
            state["f"] = findings if findings is not None else load_findings()
        return state["f"]

    def times():
        if "t" not in state:
            state["t"] = timings if timings is not None else read_timings()
        return state["t"]

    def sub(m):
        what, arg = m.group("what"), m.group("arg").strip()
        if what == "findings":
            body = "\n" + findings_table(regs(), ids=arg.split() or None) + "\n"
        elif what == "finding":
            fid, _, field_ = arg.partition(":")
            by_id = {f.id: f for f in regs()}
            if fid not in by_id:
                raise CaseError(f"no finding {fid!r}{suggest(fid, by_id)}")
            body = by_id[fid].shown(field_ or "value")
        elif what == "timing":
            body = timing_text(times(), arg)
        else:
            raise CaseError(f"unknown generated block pft:{what}; valid: findings, finding, "
                            "timing")
        return f"<!-- pft:{what}{m.group('arg')} -->{body}<!-- /pft:{what} -->"

    return _BLOCK.sub(sub, text)


def render_file(path, findings=None, timings=None) -> bool:
    """Make the generated blocks of the file ``path`` again (:func:`render_blocks`);
    ``True`` if it changed (and was written back), ``False`` if it was up to date.

    The file is read like every input (a regular file, UTF-8, with a bound: a folder,
    a FIFO or a device is one clear :class:`CaseError`); its line endings and a
    byte-order mark are kept."""
    path = Path(path)
    data = read_bytes_file(path, "file to render", exc=CaseError)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise CaseError(f"file to render {path}, line {line}: not UTF-8 text (byte "
                        f"0x{data[e.start]:02x} at offset {e.start}); save it as UTF-8") from None
    new = render_blocks(text, findings, timings)
    if new == text:
        return False
    with open(path, "w", encoding="utf-8", newline="") as fh:
        fh.write(new)
    return True
