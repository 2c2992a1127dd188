"""The ``steady`` kind: one steady chute-flow profile (Eq. 21, Eqs. 26-28)."""

from __future__ import annotations

import math
from pathlib import Path

from ...params import angle_from_slope
from ...steady.problem import MAX_ELEMENTS, default_elements
from ...steady.thresholds import NoFlowError, delta_stop, first_integral, h_start
from ..flowing import check_flowing_slope
from ..results import RunContext, RunResult, write_csv
from ..schema import DEPTH_KEYS, SLOPE_KEYS, Case, CaseError, Key, one_of, slope_of

KIND = "steady"
TEMPLATE = {
    "name": "steady profile, 32.3 deg, h = 2 h_stop",
    "steady": {"slope": 0.633, "h_over_h_stop": 2.0},
}
SECTIONS = {
    "steady": {
        **SLOPE_KEYS,
        **DEPTH_KEYS,
        "branch": Key("choice", "fluidized", choices=("fluidized", "weak"),
                      doc="the stable fluidized branch, or the unstable weak one"),
        "degree": Key("int", 2, 1, 2, doc="finite-element degree"),
        "n_elements": Key("int", 0, 0, 200_000, doc="0: automatic; else 2 to 200000 elements"),
        "eigenvalue": Key("bool", True, doc="compute the leading eigenvalue"),
    },
}


def _check_elements(case: Case):
    """``n_elements``: 0 (automatic) or 2 and more (one element is not a profile)."""
    if case.section("steady")["n_elements"] == 1:
        raise CaseError(f"{case.path}: [steady] n_elements = 1: give 0 (automatic) or 2 to "
                        "200000 elements")


def check(case: Case):
    _check_elements(case)
    slope = slope_of(case, "steady")
    one_of(case, "steady", "h", "h_over_h_stop")
    sec = case.section("steady")
    key = "slope" if sec.get("slope") is not None else "angle_deg"
    check_flowing_slope(case, f"[steady] {key}", slope)
    name, val = one_of(case, "steady", "h", "h_over_h_stop")
    sc = case.scales()
    h = float(val) if name == "h" else float(val) * first_integral(slope, case.material(),
                                                                   sc).fold()[0]
    if not sec["n_elements"]:
        n = default_elements(h, sec["degree"], sc.l_over_d)
        if n > MAX_ELEMENTS:
            depth = f" (h = {h:.4g} grains)" if name != "h" else ""
            raise CaseError(f"{case.path}: [steady] {name} = {val:g}{depth} needs "
                            f"{n} elements at the default resolution, more than the limit of "
                            f"{MAX_ELEMENTS}: the deepest profile is about "
                            f"{MAX_ELEMENTS * 0.06 * sc.l_over_d:.4g} grains")


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    from ...plots import common as plots
    from ...steady.profile import steady_profile

    m, sc, law = case.material(), case.scales(), case.fluid_law()
    sec = case.section("steady")
    slope = slope_of(case, "steady")
    fi = first_integral(slope, m, sc)
    hs, _ = fi.fold()
    name, val = one_of(case, "steady", "h", "h_over_h_stop")
    if name == "h_over_h_stop":
        if not math.isfinite(hs):
            raise NoFlowError(f"slope {slope:g} is below delta_stop = {delta_stop(m):.6g}: no "
                              "steady flow, h_stop = inf", hs)
        h = float(val) * hs
    else:
        h = float(val)
    prof = steady_profile(h, slope, m, degree=sec["degree"], n_elements=sec["n_elements"] or None,
                          branch=sec["branch"], scales=sc, fluid_law=law)
    out.mkdir(parents=True, exist_ok=True)
    files = [write_csv(out / "profile.csv", ["z", "rho", "velocity"],
                       zip(prof.z, prof.rho, prof.velocity, strict=True))]
    summ = {**prof.summary(), **m.as_dict(), **sc.as_dict(),
            "fluid_law": case.section("fluid_law")["kind"]}
    summ.update(h_stop=hs, h_over_h_stop=h / hs, h_start=h_start(slope, m, sc),
                newton_iterations=prof.newton.iterations if prof.newton else 0)
    if sec["eigenvalue"]:
        summ.update(eigenvalue=prof.eigenvalue, stable=prof.stable)
    files.append(write_csv(out / "summary.csv", list(summ), [list(summ.values())]))
    files.append(plots.plot_profile(prof, out / "profile.png", title=case.data.get("name", "")))
    lines = [
        f"steady profile: slope {slope:.6g} ({angle_from_slope(slope):.3f} deg), h = {h:.6g} "
        f"(h/h_stop = {h / hs:.4g}, h_stop = {hs:.8g}), branch {prof.branch}",
        f"  surface value rho(h) = {prof.surface_value:.8g}",
        f"  U_f = {prof.mean_velocity:.6g}, V_s = {prof.surface_velocity:.6g}, "
        f"r = {prof.velocity_ratio:.4f}, Fr = {prof.froude:.5g}, J = {prof.flux:.6g}",
        f"  static layer z_stat = {prof.static_layer:.5g}",
    ]
    if sec["eigenvalue"]:
        lines.append(f"  leading eigenvalue {prof.eigenvalue:.5g} / tau: "
                     f"{'stable' if prof.stable else 'unstable'}")
    return RunResult("steady", out, files, lines, summ, prof)
