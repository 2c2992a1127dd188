"""The ``stability`` kind: the stability diagram, h_stop and h_start vs angle (Fig. 6);
with ``neutral_curve = true`` also the neutral curve of uniform flow (the depth below
which uniform flows are unstable to long surface waves, :func:`pft_fem.neutral_depth`)
for each ``mu0`` x ``u`` asked for."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...calibration import DataError
from ...params import angle_from_slope
from ...steady.thresholds import delta_start, delta_stop, h_start
from ..results import RunContext, RunResult, read_numeric_csv, write_csv
from ..schema import Case, CaseError, Key, slopes_of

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
        "neutral_curve": Key("bool", False, doc="also the neutral curve of uniform flow"),
        "neutral_points": Key("int", 15, 2, 1000,
                              doc="slopes of the neutral curve (spread over the diagram's)"),
        "neutral_mu0": Key("floats", None, doc="mu0 of each neutral curve (default: the case's)"),
        "neutral_u": Key("floats", None, doc="u of each neutral curve (default: the case's)"),
        "neutral_criterion": Key("choice", "long_wave", choices=("long_wave", "all_k"),
                                 doc="growth of the long waves, or the maximum over k"),
    },
}


def inert_keys(case: Case) -> dict:
    """``n_elements`` without a FEM fold (``method = "quadrature"``, no
    ``check_continuation``); ``check_continuation`` with ``method = "continuation"`` (it
    would compare the fold with itself); the neutral curve's keys without it."""
    sec = case.section("stability")
    out = {}
    if sec["method"] == "quadrature" and not sec["check_continuation"]:
        out["stability.n_elements"] = ("it sets the elements of the FEM fold, and none is "
                                       "computed (method = 'quadrature', "
                                       "check_continuation = 0)")
    if sec["method"] == "continuation":
        out["stability.check_continuation"] = (
            "it checks the FEM fold against the Eq. 24 quadrature, and with method = "
            "'continuation' h_stop is the FEM fold already (it would be compared with itself)")
    if not sec["neutral_curve"]:
        out.update({f"stability.{k}": "neutral_curve = false: no neutral curve is computed"
                    for k in ("neutral_points", "neutral_mu0", "neutral_u",
                              "neutral_criterion")})
    elif "u" in case.material().unused():
        out["stability.neutral_u"] = (f"[material] mixing = {case.material().mixing!r} does "
                                      "not use u")
    return out


def check(case: Case):
    slopes_of(case, "stability")
    if case.section("fluid_law").get("kind", "rigid") != "rigid":
        raise CaseError(f"{case.path}: [fluid_law] kind = 'soft' has no effect on a stability "
                        "diagram (h_stop and h_start do not depend on the fluid law); remove "
                        "the [fluid_law] section")
    if case.section("stability")["data"]:
        _overlay(case.section("stability")["data"])


def _overlay(path):
    """Measurements to overlay: ``angle_deg`` (or ``slope``) and ``h_stop``/``h_start``."""
    data = read_numeric_csv(path)
    if "angle_deg" not in data and "slope" in data:
        with np.errstate(all="ignore"):
            data["angle_deg"] = angle_from_slope(data["slope"])
    if "angle_deg" not in data:
        raise DataError(f"{path}: the data to overlay need a column 'angle_deg' or 'slope' "
                        f"(columns found: {', '.join(data)})")
    return data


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
    files.append(_write_summary(m, sc, out))
    extra = None
    lines = [f"stability diagram: delta_stop = {delta_stop(m):.6g} "
             f"({angle_from_slope(delta_stop(m)):.3f} deg), delta_start = {delta_start(m):.6g} "
             f"({angle_from_slope(delta_start(m)):.3f} deg)"]
    nchk = sec["check_continuation"]
    fin = np.nonzero(np.isfinite(hs))[0]
    if nchk and not fin.size:
        lines.append("  FEM fold not checked: every angle is below delta_stop (h_stop = inf)")
    elif nchk:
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
    data = _overlay(sec["data"]) if sec["data"] else None
    files.append(plots.plot_stability(angles, hs, hst, out / "stability.png", data=data,
                                      extra=extra, title=case.data.get("name", "")))
    if sec["neutral_curve"]:
        nf, nl = _neutral(case, slopes, hs, hst, out, context)
        files += nf
        lines += nl
    for i in np.unique(np.linspace(0, len(slopes) - 1, min(6, len(slopes))).round().astype(int)):
        lines.append(f"  {angles[i]:7.3f} deg: h_stop = {hs[i]:10.5g}, h_start = {hst[i]:10.5g}")
    return RunResult("stability", out, files, lines,
                     {"delta_stop": delta_stop(m), "delta_start": delta_start(m)},
                     {"slopes": slopes, "h_stop": hs, "h_start": hst})


DIVERGENCE_EPS = (1e-12, 1e-11, 1e-10, 1e-9)


def log_divergence(m, sc):
    """``(fitted, derived)``: the coefficient ``c`` of ``h_stop ~ -c ln(delta - delta_stop)``,
    the slope of the Eq. 24 quadrature's ``h_stop`` against ``ln(delta - delta_stop)`` over
    ``delta - delta_stop`` = 1e-12 .. 1e-9 (least squares), and the derived
    ``l / (sqrt(2) (1 - rho_2))`` at the Maxwell point (the saddles' eigenvalue
    ``sqrt(2) (1 - rho_2)`` at both fixed points)."""
    from ...laws import roots
    from ...steady.thresholds import first_integral

    ds = delta_stop(m)
    eps = np.array(DIVERGENCE_EPS)
    hs = np.array([first_integral(ds + e, m, sc).fold()[0] for e in eps])
    fitted = -float(np.polyfit(np.log(eps), hs, 1)[0])
    _, r2 = roots(ds, m)
    return fitted, sc.l_over_d / (math.sqrt(2.0) * (1.0 - float(r2)))


def _write_summary(m, sc, out: Path):
    """``summary.csv``: delta_stop (Eq. 25) and delta_start (f(1, delta) = 0), their
    angles, and the log divergence of h_stop at delta_stop (fitted and derived)."""
    fitted, derived = log_divergence(m, sc)
    ds, dst = delta_stop(m), delta_start(m)
    row = {"delta_stop": ds, "angle_stop_deg": float(angle_from_slope(ds)),
           "delta_start": dst, "angle_start_deg": float(angle_from_slope(dst)),
           "log_divergence_fitted": fitted, "log_divergence_derived": derived,
           "log_divergence_rel_diff": abs(fitted - derived) / derived}
    return write_csv(out / "summary.csv", list(row), [list(row.values())])


def _neutral(case: Case, slopes, hs, hst, out: Path, context: RunContext):
    """The neutral curves of uniform flow: ``neutral.csv``, ``neutral.png``."""
    from ...dispersion import neutral_curve
    from ...plots.dispersion import plot_neutral_curve

    m, sc = case.material(), case.scales()
    sec = case.section("stability")
    fin = np.nonzero(np.isfinite(hs))[0]
    pick = fin[np.unique(np.linspace(0, len(fin) - 1, min(sec["neutral_points"], len(fin)))
                         .round().astype(int))]
    mu0s = sec["neutral_mu0"] if sec["neutral_mu0"] is not None else [m.mu0]
    us = sec["neutral_u"] if sec["neutral_u"] is not None else [m.u]
    variants = [m.replace(mu0=float(a), u=float(b)) for a in mu0s for b in us]
    rows, curves, lines = [], [], []
    for j, mv in enumerate(variants):
        pts = neutral_curve(slopes[pick], mv, sc, criterion=sec["neutral_criterion"],
                            progress=lambda i, n, j=j: context.report(
                                j * n + i, len(variants) * n, f"neutral curve {j + 1}"))
        curves.append((f"mu0 = {mv.mu0:g}, u = {mv.u:g}", pts))
        for p in pts:
            rows.append([p.slope, float(angle_from_slope(p.slope)), mv.mu0, mv.u, p.h_stop,
                         p.h_neutral, p.h_neutral / p.h_stop, p.froude, p.k_unstable])
        r = np.array([p.h_neutral / p.h_stop for p in pts])
        fr = np.array([p.froude for p in pts])
        ok = np.isfinite(r)
        lines.append(f"  neutral curve mu0 = {mv.mu0:g}, u = {mv.u:g}: uniform flow unstable "
                     f"below h_c = {np.nanmin(r) if ok.any() else math.nan:.5g}"
                     f"..{np.nanmax(r) if ok.any() else math.nan:.5g} h_stop "
                     f"(Fr_c = {np.nanmin(fr) if ok.any() else math.nan:.3g}"
                     f"..{np.nanmax(fr) if ok.any() else math.nan:.3g}) at "
                     f"{int(ok.sum())} of {len(pts)} slopes")
    files = [write_csv(out / "neutral.csv", ["slope", "angle_deg", "mu0", "u", "h_stop",
                                              "h_neutral", "h_neutral_over_h_stop", "froude",
                                              "k_most_unstable"], rows)]
    files.append(plot_neutral_curve(angle_from_slope(slopes), hs, hst, curves,
                                    out / "neutral.png", title=case.data.get("name", "")))
    return files, lines
