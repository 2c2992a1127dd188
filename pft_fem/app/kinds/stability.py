"""The ``stability`` kind: the stability diagram, h_stop and h_start vs angle (Fig. 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ...params import angle_from_slope
from ...steady.stability import delta_start, delta_stop, h_start
from ..results import RunContext, RunResult, read_numeric_csv, write_csv
from ..schema import Case, Key, slopes_of

KIND = "stability"
TEMPLATE = {
    "name": "stability diagram",
    "stability": {"angles_deg": {"start": 31.5, "stop": 42.0, "num": 22}},
}
SECTIONS = {
    "stability": {
        "angles_deg": Key("range", None, doc="list or {start, stop, num}"),
        "slopes": Key("range", None, doc="chute slopes tan(phi); or give angles_deg"),
        "method": Key("choice", "quadrature", choices=("quadrature", "continuation"),
                      doc="h_stop by the Eq. 24 quadrature or the FEM fold"),
        "check_continuation": Key("int", 0, 0, 10_000,
                                  doc="also compute the FEM fold at this many angles"),
        "n_elements": Key("int", 400, 4, 200_000, doc="elements of the FEM fold"),
        "data": Key("path", "", doc="optional CSV of measurements to overlay"),
    },
}


def check(case: Case):
    slopes_of(case, "stability")


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    from ...plots import common as plots
    from ...steady.chute import h_stop

    m, sc = case.material(), case.scales()
    sec = case.section("stability")
    slopes = slopes_of(case, "stability")
    angles = angle_from_slope(slopes)
    hs = np.empty(len(slopes))
    for i, s in enumerate(slopes):
        hs[i] = h_stop(s, m, sc, method=sec["method"], n_elements=sec["n_elements"])
        context.report(i + 1, len(slopes), f"{angles[i]:.2f} deg")
    hst = np.atleast_1d(h_start(slopes, m, sc))
    rows = [[float(s), float(a), float(x), float(y)] for s, a, x, y in
            zip(slopes, angles, hs, hst, strict=True)]
    out.mkdir(parents=True, exist_ok=True)
    files = [write_csv(out / "stability.csv", ["slope", "angle_deg", "h_stop", "h_start"], rows)]
    extra = None
    lines = [f"stability diagram: delta_stop = {delta_stop(m):.6g} "
             f"({angle_from_slope(delta_stop(m)):.3f} deg), delta_start = {delta_start(m):.6g} "
             f"({angle_from_slope(delta_start(m)):.3f} deg)"]
    nchk = sec["check_continuation"]
    if nchk:
        fin = np.nonzero(np.isfinite(hs))[0]
        pick = fin[np.unique(np.linspace(0, len(fin) - 1, min(nchk, len(fin))).round().astype(int))]
        fem = [h_stop(slopes[i], m, sc, method="continuation", n_elements=sec["n_elements"])
               for i in pick]
        rel = np.abs(np.array(fem) - hs[pick]) / hs[pick]
        files.append(write_csv(out / "h_stop_check.csv",
                               ["angle_deg", "h_stop_quadrature", "h_stop_continuation",
                                "rel_diff"],
                               [[float(angles[i]), float(hs[i]), float(f), float(r)]
                                for i, f, r in zip(pick, fem, rel, strict=True)]))
        extra = (angles[pick], np.array(fem))
        lines.append(f"  FEM fold vs quadrature at {len(pick)} angles: max relative difference "
                     f"{float(np.max(rel)):.2e}")
    data = read_numeric_csv(sec["data"]) if sec["data"] else None
    if data is not None and "angle_deg" not in data and "slope" in data:
        data["angle_deg"] = angle_from_slope(data["slope"])
    files.append(plots.plot_stability(angles, hs, hst, out / "stability.png", data=data,
                                      extra=extra, title=case.data.get("name", "")))
    for i in np.unique(np.linspace(0, len(slopes) - 1, min(6, len(slopes))).round().astype(int)):
        lines.append(f"  {angles[i]:7.3f} deg: h_stop = {hs[i]:10.5g}, h_start = {hst[i]:10.5g}")
    return RunResult("stability", out, files, lines,
                     {"delta_stop": delta_stop(m), "delta_start": delta_start(m)},
                     {"slopes": slopes, "h_stop": hs, "h_start": hst})
