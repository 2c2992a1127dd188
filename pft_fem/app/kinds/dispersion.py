"""The ``dispersion`` kind: the dispersion relation of uniform flow (growth rate and
phase speed against the wavenumber) at one depth and slope, and its checks against
the flow rule (:mod:`pft_fem.dispersion`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...dispersion import default_dispersion_elements, dispersion
from ...steady.profile import steady_profile
from ...steady.thresholds import NoFlowError, first_integral
from ..results import RunContext, RunResult, write_csv
from ..schema import DEPTH_KEYS, SLOPE_KEYS, Case, CaseError, Key, one_of, slope_of

#: the most depth elements of a dispersion analysis: its column operators are dense
#: (levels squared: 2 x 128 MB at 2000 P2 elements)
MAX_ELEMENTS = 2000

KIND = "dispersion"
TEMPLATE = {
    "name": "dispersion of uniform flow, 38.7 deg, h = 1.01 h_stop, mu0 = 0.5",
    "material": {"mu0": 0.5},
    "dispersion": {"slope": 0.8, "h_over_h_stop": 1.01},
    "notes": ["Uniform flow is unstable to long waves between h_stop and the neutral depth "
              "(1.084 h_stop here); pft run cases/fig6_neutral.toml draws it on Fig. 6."],
}
SECTIONS = {
    "dispersion": {
        **SLOPE_KEYS,
        **DEPTH_KEYS,
        "k_min": Key("float", 1e-3, 0.0, math.inf, True, True, doc="smallest wavenumber (1/d)"),
        "k_max": Key("float", 3.0, 0.0, math.inf, True, True, doc="largest wavenumber (1/d)"),
        "num": Key("int", 60, 2, 10_000, doc="wavenumbers, log-spaced"),
        "branch": Key("choice", "fluidized", choices=("fluidized", "weak"),
                      doc="base state: the stable (fluidized) or the weak steady branch"),
        "degree": Key("int", 2, 1, 2, doc="polynomial degree of the depth elements"),
        "n_elements": Key("int", 0, 0, MAX_ELEMENTS,
                          doc="0: automatic (0.25 l for P2)"),
        "modes": Key("int", 3, 1, 50, doc="modes written per wavenumber"),
        "neutral": Key("bool", True,
                       doc="also the neutral depth at this slope (where uniform flow turns "
                           "stable; pft_fem.neutral_depth)"),
        "scan_h_over_h_stop": Key("range", None,
                                  doc="also the growth rate at these depths (multiples of "
                                      "h_stop): depth_scan.csv"),
        "scan_num_k": Key("int", 12, 2, 1000,
                          doc="wavenumbers of the depth scan, log-spaced in [k_min, k_max]"),
    },
}


def inert_keys(case: Case) -> dict:
    """``scan_num_k`` without the depth scan (``scan_h_over_h_stop``)."""
    if case.section("dispersion")["scan_h_over_h_stop"] is not None:
        return {}
    return {"dispersion.scan_num_k": "it sets the wavenumbers of the depth scan, and "
            "scan_h_over_h_stop asks for none"}


def check(case: Case):
    from ..builder import refuse_soft_law

    refuse_soft_law(case)  # the avalanche forms integrate the rigid-grain law
    slope_of(case, "dispersion")
    one_of(case, "dispersion", "h", "h_over_h_stop")
    d = case.section("dispersion")
    if d["k_min"] >= d["k_max"]:
        raise CaseError(f"{case.path}: [dispersion] k_min = {d['k_min']:g} must be below "
                        f"k_max = {d['k_max']:g}")
    _check_size(case)


def _check_size(case: Case):
    """The depth mesh of the deepest profile analysed within :data:`MAX_ELEMENTS` (the
    column operators are dense: levels squared)."""
    d, sc = case.section("dispersion"), case.scales()
    if d["n_elements"] == 1:
        raise CaseError(f"{case.path}: [dispersion] n_elements = 1: give 0 (automatic) or 2 "
                        f"to {MAX_ELEMENTS} elements")
    if d["n_elements"]:
        return  # (its range is the limit)
    slope = slope_of(case, "dispersion")
    h, hs = _depth(case, slope, case.material(), sc)
    scan = d["scan_h_over_h_stop"]
    deepest = max([h] + ([float(np.max(np.atleast_1d(scan))) * hs] if scan is not None
                         and math.isfinite(hs) else []))
    if not math.isfinite(deepest):
        return
    n = default_dispersion_elements(deepest, d["degree"], sc.l_over_d)
    if n > MAX_ELEMENTS:
        raise CaseError(f"{case.path}: [dispersion] the deepest profile ({deepest:.4g} "
                        f"grains) needs {n:,} depth elements, more than the limit of "
                        f"{MAX_ELEMENTS:,} (the column operators are dense): about "
                        f"{MAX_ELEMENTS * (0.25 if d['degree'] == 2 else 0.1) * sc.l_over_d:.4g}"
                        " grains at most")


def _depth(case, slope, m, sc):
    name, val = one_of(case, "dispersion", "h", "h_over_h_stop")
    hs = first_integral(slope, m, sc).fold()[0]
    if name == "h":
        return float(val), hs
    if not math.isfinite(hs):
        raise NoFlowError(f"slope {slope:g} is below delta_stop: no steady flow", hs)
    return float(val) * hs, hs


def flow_rule_checks(h, slope, m, sc, eps=1e-4):
    """The kinematic wave speed dJ/dh and the slope diffusivity dJ/d(delta) of the
    flow rule (central differences of steady fluxes; the latter at fixed
    C = sin(phi)/(mu0 sqrt(cos phi)) of the base slope, as delta enters Eq. 31)."""
    def C(d):
        return math.sin(math.atan(d)) / (m.mu0 * math.sqrt(math.cos(math.atan(d))))

    e = eps * h
    Jh = (steady_profile(h + e, slope, m, scales=sc).flux
          - steady_profile(h - e, slope, m, scales=sc).flux) / (2 * e)
    d = eps * slope
    # near h_stop a smaller slope may have no flow at this depth: shrink the step
    while h < (1 + 1e-4) * first_integral(slope - d, m, sc).fold()[0] and d > 1e-12:
        d *= 0.25

    def J(s):
        return steady_profile(h, s, m, scales=sc).flux * C(slope) / C(s) * s / slope

    Jd = (J(slope + d) - J(slope - d)) / (2 * d)
    return Jh, Jd


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    from ...plots.dispersion import plot_dispersion

    m, sc = case.material(), case.scales()
    sec = case.section("dispersion")
    slope = slope_of(case, "dispersion")
    h, hs = _depth(case, slope, m, sc)
    ks = np.geomspace(sec["k_min"], sec["k_max"], sec["num"])
    d = dispersion(h, slope, m, ks, sc, sec["branch"], sec["degree"], sec["n_elements"] or None)
    out.mkdir(parents=True, exist_ok=True)
    nm = sec["modes"]
    header = ["k", "wavelength", "growth_rate", "phase_speed", "long_wave_growth",
              "long_wave_speed"] + [f"mode{j}_{p}" for j in range(1, nm) for p in ("re", "im")]
    rows = []
    for i, k in enumerate(d.k):
        w = d.eigenvalues[i]
        extra = [float(x) for z in w[1:nm] for x in (z.real, z.imag)]
        extra += [math.nan] * (2 * (nm - 1) - len(extra))
        rows.append([k, 2 * math.pi / k, d.growth_rate[i], d.phase_speed[i],
                     d.long_wave_growth[i], d.long_wave_speed[i], *extra])
    files = [write_csv(out / "dispersion.csv", header, rows)]
    Jh, Jd = flow_rule_checks(h, slope, m, sc)
    i = int(np.argmax(d.growth_rate))
    k_lo, k_hi = unstable_band(d)
    summary = {
        "slope": slope, "h": h, "h_stop": hs, "h_over_h_stop": h / hs,
        "froude": d.profile.froude, "mu0": m.mu0, "u": m.u, "tau": sc.tau,
        "max_growth_rate": float(d.growth_rate[i]), "k_max_growth": float(d.k[i]),
        "wavelength_max_growth": float(2 * math.pi / d.k[i]), "unstable": d.unstable,
        "long_wave_speed_k_min": float(d.long_wave_speed[0]), "kinematic_speed_dJdh": Jh,
        "long_wave_k2_coefficient": float(d.long_wave_growth[0] / d.k[0] ** 2),
        "slope_diffusivity_dJddelta": Jd,
        "k_unstable_lo": k_lo, "k_unstable_hi": k_hi,
        "wavelength_unstable_min": 2 * math.pi / k_hi if k_hi > 0 else math.nan,
    }
    if sec["neutral"]:
        from ...dispersion import neutral_depth

        pt = neutral_depth(slope, m, sc)
        summary.update(h_neutral=pt.h_neutral, h_neutral_over_h_stop=pt.h_neutral / hs,
                       froude_neutral=pt.froude)
    if sec["scan_h_over_h_stop"] is not None:
        files.append(_depth_scan(sec, slope, hs, m, sc, out, context))
    files.append(write_csv(out / "summary.csv", list(summary), [list(summary.values())]))
    files.append(plot_dispersion(d, out / "dispersion.png", title=case.data.get("name", "")))
    lines = [
        f"dispersion: slope {slope:.6g}, h = {h:.6g} ({h / hs:.5g} h_stop), Fr = "
        f"{d.profile.froude:.4g}, mu0 = {m.mu0:g}, tau = {sc.tau:g}",
        f"  {'UNSTABLE' if d.unstable else 'stable'}: max growth rate {d.growth_rate[i]:.4g} "
        f"at k = {d.k[i]:.4g} (wavelength {2 * math.pi / d.k[i]:.4g} grains)",
        f"  long waves: phase speed {d.long_wave_speed[0]:.6g} (flow rule dJ/dh {Jh:.6g}); "
        f"Re sigma / k^2 {d.long_wave_growth[0] / d.k[0] ** 2:.5g} (flow rule -dJ/d(delta) "
        f"{-Jd:.5g}, the difference is the relaxation of rho in time tau)",
    ]
    if sec["neutral"]:
        lines.append(f"  neutral depth h_c = {summary['h_neutral']:.6g} "
                     f"({summary['h_neutral_over_h_stop']:.6g} h_stop, Fr = "
                     f"{summary['froude_neutral']:.4g}): uniform flow unstable below, stable "
                     "above")
    return RunResult(KIND, out, files, lines, summary, d)


def unstable_band(d):
    """``(k_lo, k_hi)``: the band of wavenumbers around the fastest-growing one where the
    leading growth rate is positive, its edges refined by Brent's method between the
    scanned wavenumbers (``k_lo`` is the smallest scanned k when the band reaches it;
    nan, nan when no scanned k grows)."""
    from scipy.optimize import brentq

    from ...dispersion import LinearizedFlow

    k, g = d.k, d.growth_rate
    o = np.argsort(k)
    k, g = k[o], g[o]
    i = int(np.argmax(g))
    if g[i] <= 0:
        return math.nan, math.nan
    lin = LinearizedFlow(d.profile)

    def lead(x):
        return float(lin.eigenvalues(x, vectors=False)[0][0].real)

    lo = i
    while lo > 0 and g[lo - 1] > 0:
        lo -= 1
    hi = i
    while hi < len(k) - 1 and g[hi + 1] > 0:
        hi += 1
    k_lo = float(k[0]) if lo == 0 else brentq(lead, k[lo - 1], k[lo], xtol=1e-12, rtol=1e-10)
    k_hi = (float(k[-1]) if hi == len(k) - 1
            else brentq(lead, k[hi], k[hi + 1], xtol=1e-12, rtol=1e-10))
    return float(k_lo), float(k_hi)


def _depth_scan(sec, slope, hs, m, sc, out, context):
    """``depth_scan.csv``: at each depth of ``scan_h_over_h_stop`` the largest growth rate
    over ``scan_num_k`` log-spaced wavenumbers, its k, and the long-wave growth rate
    (at k = 1e-3 / h_stop, :func:`~pft_fem.dispersion.long_wave_growth`)."""
    from ...dispersion import long_wave_growth

    ks = np.geomspace(sec["k_min"], sec["k_max"], sec["scan_num_k"])
    ratios = np.atleast_1d(sec["scan_h_over_h_stop"])
    rows = []
    for j, r in enumerate(ratios):
        h = float(r) * hs
        dj = dispersion(h, slope, m, ks, sc, sec["branch"], sec["degree"],
                        sec["n_elements"] or None)
        i = int(np.argmax(dj.growth_rate))
        lw = long_wave_growth(h, slope, m, sc, k=1e-3 / hs, branch=sec["branch"],
                              degree=sec["degree"], n_elements=sec["n_elements"] or None)
        g = float(dj.growth_rate[i])
        rows.append([float(r), h, dj.profile.froude, g, float(dj.k[i]), lw,
                     bool(g <= 0 and lw <= 0)])
        context.report(j + 1, len(ratios), f"depth scan {r:g} h_stop")
    return write_csv(out / "depth_scan.csv", ["h_over_h_stop", "h", "froude", "max_growth_rate",
                                              "k_max_growth", "long_wave_growth", "stable"], rows)
