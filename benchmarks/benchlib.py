"""What the benchmarks share: the kinds of figure and their tolerances, the machine a
run was made on, the results files and the comparison against the reference.

A benchmark (a module of ``benchmarks/suite/``) declares its figures in ``FIGURES``
with one of the constructors below, and its ``run(quick)`` returns ``{name: value}``:

* :func:`accuracy` -- a computed quantity (a front speed, an error, an order, a count
  of iterations); checked against the reference with a relative tolerance;
* :func:`ratio` -- a speed ratio of two runs made in the same process (a baseline
  against the default, one solver against another), so that the machine cancels;
  checked with a relative tolerance;
* :func:`at_most` -- a figure that must stay below a stated bound (a round-off error,
  whose relative change means nothing); checked against the bound, not the reference;
* :func:`seconds` -- a wall time; recorded, never checked (it is the machine's);
* :func:`info` -- anything else recorded beside the figures (peak memory, unknowns).
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
REFERENCE = RESULTS / "reference.json"
CHECKED = ("accuracy", "ratio", "at_most")
KINDS = (*CHECKED, "seconds", "info")


@dataclass(frozen=True)
class Figure:
    kind: str
    unit: str = ""
    rtol: float | None = None  # accuracy, ratio: |value / reference - 1| <= rtol
    limit: float | None = None  # at_most: value <= limit
    doc: str = ""
    optional: bool = False  # a figure a run may leave out (a missing optional dependency)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r}")
        if self.kind in ("accuracy", "ratio") and not (self.rtol and self.rtol > 0):
            raise ValueError(f"a {self.kind} figure needs rtol > 0")
        if self.kind == "at_most" and self.limit is None:
            raise ValueError("an at_most figure needs a limit")

    @property
    def tolerance(self) -> str:
        if self.kind in ("accuracy", "ratio"):
            return f"rel {self.rtol:g}"
        if self.kind == "at_most":
            return f"<= {self.limit:g}"
        return "not checked"


def accuracy(rtol, unit="", doc="", optional=False):
    return Figure("accuracy", unit, rtol=rtol, doc=doc, optional=optional)


def ratio(rtol, doc="", optional=False):
    return Figure("ratio", "", rtol=rtol, doc=doc, optional=optional)


def at_most(limit, unit="", doc="", optional=False):
    return Figure("at_most", unit, limit=limit, doc=doc, optional=optional)


def seconds(doc="", optional=False):
    return Figure("seconds", "s", doc=doc, optional=optional)


def info(unit="", doc="", optional=False):
    return Figure("info", unit, doc=doc, optional=optional)


# ---- the machine --------------------------------------------------------------------------


def machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cores": os.cpu_count() or 0, "cpu": model or platform.processor(),
            "platform": platform.platform(), "python": platform.python_version()}


def commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                       capture_output=True, text=True)
    if r.returncode != 0:
        return ""
    dirty = subprocess.run(["git", "--no-optional-locks", "status", "--porcelain",
                            "--untracked-files=no"],
                           cwd=ROOT, capture_output=True, text=True).stdout.strip()
    return r.stdout.strip() + ("+dirty" if dirty else "")


def load() -> float:
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return -1.0


def now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


# ---- results and the reference ------------------------------------------------------------


def result_path(name: str, quick: bool) -> Path:
    return RESULTS / f"{name}{'.quick' if quick else ''}.json"


def write_json(path: Path, doc: dict):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, sort_keys=False, allow_nan=True) + "\n")
    os.replace(tmp, path)


def read_reference(path: Path = REFERENCE) -> dict:
    """``{"quick": {benchmark: {figure: value}}, "full": {...}}`` (empty if absent)."""
    if not path.exists():
        return {"quick": {}, "full": {}}
    doc = json.loads(path.read_text())
    out = {}
    for mode in ("quick", "full"):
        out[mode] = {name: {k: v["value"] for k, v in entry["figures"].items()}
                     for name, entry in doc.get(mode, {}).items()}
    return out


def compare(figures: dict, reference: dict | None, spec: dict) -> list[dict]:
    """One row per figure of ``spec``: value, reference, deviation, tolerance and status
    (``ok``, ``FAIL``, ``missing`` -- not measured --, ``new`` -- no reference --, or
    ``-`` for the figures that are not checked)."""
    rows = []
    reference = reference or {}
    for name, fig in spec.items():
        value = figures.get(name)
        ref = reference.get(name)
        row = {"figure": name, "kind": fig.kind, "unit": fig.unit, "value": value,
               "reference": ref, "deviation": None, "tolerance": fig.tolerance}
        if value is None:
            row["status"] = "-" if fig.optional else "missing"
        elif isinstance(value, float) and math.isnan(value):
            row["status"] = "missing"
        elif fig.kind == "at_most":
            row["status"] = "ok" if value <= fig.limit else "FAIL"
        elif fig.kind not in ("accuracy", "ratio"):
            row["status"] = "-"
        elif ref is None:
            row["status"] = "new"
        else:
            dev = (value / ref - 1.0) if ref != 0 else value
            row["deviation"] = dev
            row["status"] = "ok" if abs(dev) <= fig.rtol else "FAIL"
        rows.append(row)
    return rows


def failed(rows) -> list[str]:
    """The figures that left their tolerance or were not measured."""
    return [r["figure"] for r in rows if r["status"] in ("FAIL", "missing")]


def _fmt(v):
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.6g}"
    return str(v)


def table(name: str, rows) -> str:
    lines = []
    for r in rows:
        dev = "-" if r["deviation"] is None else f"{100 * r['deviation']:+.2f} %"
        lines.append(f"{name:<16} {r['figure']:<34} {r['kind']:<8} {_fmt(r['value']):>12} "
                     f"{_fmt(r['reference']):>12} {dev:>10} {r['tolerance']:>12}  "
                     f"{r['status']}")
    return "\n".join(lines)


TABLE_HEAD = (f"{'benchmark':<16} {'figure':<34} {'kind':<8} {'value':>12} {'reference':>12} "
              f"{'deviation':>10} {'tolerance':>12}  status")
