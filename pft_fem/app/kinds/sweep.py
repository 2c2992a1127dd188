"""The ``sweep`` kind: a base case plus axes of case parameters, run in parallel,
cached and resumable (see :mod:`pft_fem.app.sweep`)."""

from __future__ import annotations

from pathlib import Path

from ...steady.thresholds import NoFlowError
from ..results import RunContext, RunResult
from ..schema import Case, CaseError, Key, suggest
from ..sweep import point_hash, run_sweep, sweep_points

KIND = "sweep"
PARALLEL = True
RESUMABLE = True  # finished points are kept (their result.json); the others run
RESUME_MAY_CHANGE = ("*",)  # every point is hashed by what it reads: new axes are new points
TEMPLATE = {
    "name": "sweep",
    "sweep": {"base": "base.toml", "axes": {"material.mu0": [0.5, 1.0, 2.0]}},
    "notes": ["base.toml is an example name: any case file (e.g. pft new steady base.toml).",
              "axes: 'section.key' = [values] of the base case; mode grid or list."],
}
SECTIONS = {
    "sweep": {
        "base": Key("path", doc="base case file"),
        "mode": Key("choice", "grid", choices=("grid", "list"),
                    doc="grid: every combination of the axes; list: one point per index"),
        "axes": Key("any", {}, doc="{ 'section.key' = [values] }"),
        "outputs": Key("any", [], doc="summary keys to collect (default: all numbers)"),
        "plot_x": Key("str", "", doc="horizontal of the plot: an axis, or one of outputs "
                                     "(default: the first axis)"),
        "plot_y": Key("any", [], doc="outputs to plot (default: outputs)"),
        "plot_group": Key("any", [], doc="axes whose values separate the plot's curves "
                                         "(default: every other axis whose value varies; "
                                         "e.g. a list sweep whose points differ in a "
                                         "resolution key too; sweep.png only)"),
        "map_y": Key("str", "", doc="map.png: the axis of its vertical (plot_x is its "
                                    "horizontal); one panel per value of the other axes"),
        "map_of": Key("str", "fate", doc="map.png: the output that colours each point "
                                         "(a category such as fate, or a number)"),
        "workers": Key("int", 0, 0, 4096, doc="local processes (0: all cores)"),
        "scheduler": Key("str", "", doc="Dask scheduler address (tcp://host:port)"),
        "retry_failed": Key("bool", False, doc="run points that failed before again"),
    },
}



def inert_keys(case: Case) -> dict:
    """The sweep file's own material, scales and fluid law: its points are made from
    the base case and the axes alone."""
    why = ("a sweep's points take it from the base case ([sweep] base) and the axes: set "
           "it in the base case or make it an axis")
    return {k: why for k in case.given if k.split(".")[0] in ("material", "scales", "fluid_law")}

def check(case: Case, context: RunContext | None = None):
    sec = case.section("sweep")
    axes = sec["axes"]
    if not isinstance(axes, dict) or not axes:
        raise CaseError(f"{case.path}: [sweep] axes must be a non-empty table "
                        "{ 'section.key' = [values] }")
    n = None
    for k, v in axes.items():
        if "." not in k:
            raise CaseError(f"{case.path}: [sweep] axis {k!r} must be 'section.key'")
        if k.split(".")[0] == "include":
            raise CaseError(f"{case.path}: [sweep] axis {k!r}: a point's includes are the "
                            "base case's; sweep the keys they set instead")
        if not isinstance(v, list) or not v:
            raise CaseError(f"{case.path}: [sweep] axis {k!r} must be a non-empty list")
        if sec["mode"] == "list":
            if n is not None and len(v) != n:
                raise CaseError(f"{case.path}: [sweep] mode 'list' needs axes of equal length")
            n = len(v)
    for key in ("outputs", "plot_y", "plot_group"):
        if not isinstance(sec[key], list) or not all(isinstance(x, str) for x in sec[key]):
            raise CaseError(f"{case.path}: [sweep] {key} must be a list of names")
    if sec["plot_x"] and sec["plot_x"] not in axes and sec["plot_x"] not in sec["outputs"]:
        names = [*axes, *sec["outputs"]]
        raise CaseError(f"{case.path}: [sweep] plot_x {sec['plot_x']!r} is neither an axis "
                        f"nor one of outputs{suggest(sec['plot_x'], names)}; axes: "
                        f"{', '.join(axes)}"
                        + (f"; outputs: {', '.join(sec['outputs'])}" if sec["outputs"]
                           else " (an output as plot_x must be listed in outputs)"))
    if (sec["plot_x"] and sec["plot_x"] not in axes and len(axes) > 1
            and not sec["plot_group"]):
        raise CaseError(f"{case.path}: [sweep] plot_x {sec['plot_x']!r} is an output: give "
                        "plot_group, the axes whose values separate the curves (leave out "
                        "the axes that set the output, or each point is a curve of its own)")
    for a in sec["plot_group"]:
        if a not in axes:
            raise CaseError(f"{case.path}: [sweep] plot_group {a!r} is not an axis"
                            f"{suggest(a, axes)}; axes: {', '.join(axes)}")
        if a == (sec["plot_x"] or next(iter(axes))):
            raise CaseError(f"{case.path}: [sweep] plot_group {a!r} is the plot's "
                            "horizontal axis (plot_x, by default the first axis)")
    if sec["map_y"]:
        px = sec["plot_x"] or next(iter(axes))
        if px not in axes:
            raise CaseError(f"{case.path}: [sweep] map_y needs plot_x to be an axis (the "
                            f"map's horizontal); {px!r} is an output")
        if sec["map_y"] not in axes:
            raise CaseError(f"{case.path}: [sweep] map_y {sec['map_y']!r} is not an axis"
                            f"{suggest(sec['map_y'], axes)}; axes: {', '.join(axes)}")
        if sec["map_y"] == px:
            raise CaseError(f"{case.path}: [sweep] map_y {sec['map_y']!r} is the map's "
                            "horizontal axis (plot_x, by default the first axis): give "
                            "another axis")
        if sec["mode"] != "grid":
            raise CaseError(f"{case.path}: [sweep] map_y needs mode = \"grid\" (a map of "
                            "every combination of the axes)")
        for a in (px, sec["map_y"]):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                       for v in axes[a]):
                raise CaseError(f"{case.path}: [sweep] the map's axis {a!r} must have "
                                "numbers as values")
        if sec["outputs"] and sec["map_of"] not in sec["outputs"]:
            raise CaseError(f"{case.path}: [sweep] map_of {sec['map_of']!r} is not among "
                            f"outputs{suggest(sec['map_of'], sec['outputs'])}")
    points = sweep_points(case)
    _refuse_duplicates(case, points)
    # every point must be a valid case: check them all now (cheap)
    if context is not None and context.validate_point is not None:
        base = str(case.section("sweep")["base"])
        for _, raw in points:
            try:
                context.validate_point(raw, base)
            except NoFlowError:  # a point where nothing flows runs, fails and is recorded
                pass


def _canonical(value):
    """``value`` with every number as the float it is (1 and 1.0, 0.0 and -0.0 alike),
    for comparing cases."""
    if isinstance(value, dict):
        return {k: _canonical(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_canonical(v) for v in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value) + 0.0
    return value


def _refuse_duplicates(case: Case, points):
    """Two points that are the same case (the same values, however written: they would
    compute the same twice, or run in one folder) are an error naming both."""
    base_dir = Path(case.section("sweep")["base"]).parent
    seen: dict = {}
    for i, (vals, raw) in enumerate(points):
        h = point_hash(_canonical(raw), base_dir)
        if h in seen:
            shown = ", ".join(f"{k} = {v!r}" for k, v in vals.items())
            raise CaseError(f"{case.path}: [sweep] points {seen[h]} and {i} (counted from 0, "
                            f"as in sweep.csv) are the same case ({shown}): a sweep runs "
                            "each case once; remove the repeated value")
        seen[h] = i


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    return run_sweep(case, out, context)
