"""Case drivers: run a validated :class:`~pft_fem.cases.Case`, write its CSV and
PNG files, and return a :class:`RunResult` (the CLI prints its summary).

Drivers are looked up by case kind in :data:`DRIVERS`; an unknown kind fails
with the list of valid ones.  They never print: progress goes to the optional
``progress(done, total, note)`` callback.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import calibrate as _calibrate_kind  # noqa: F401  (registers the case kind)
from . import sweep as _sweep_kind  # noqa: F401  (registers the case kind)
from .avalanche import run as _avalanche_kind  # noqa: F401  (registers the case kind)
from .cases import Case, CaseError, one_of, slopes_of
from .chute import FlowRule, flow_rule
from .io import atomic_write
from .material import angle_from_slope, slope_from_angle
from .stability import FirstIntegral, NoFlowError, delta_start, delta_stop, h_start

__all__ = ["RunResult", "DRIVERS", "run_case", "register_driver", "write_csv"]


@dataclass
class RunResult:
    """What a driver produced."""

    kind: str
    output_dir: Path
    files: list = field(default_factory=list)
    lines: list = field(default_factory=list)  # human-readable summary
    summary: dict = field(default_factory=dict)
    data: object = None


def write_csv(path, header, rows):
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{x:.12g}" if isinstance(x, float) else x for x in r])
    return Path(path)


def read_numeric_csv(path):
    """Read a CSV with a header into a dict of float arrays."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    head = [h.strip() for h in rows[0]]
    cols = {h: [] for h in head}
    for r in rows[1:]:
        if not r:
            continue
        for h, x in zip(head, r, strict=False):
            try:
                cols[h].append(float(x))
            except ValueError:
                cols[h].append(math.nan)
    return {h: np.asarray(v) for h, v in cols.items()}


# -- steady ------------------------------------------------------------------

def run_steady(case: Case, out: Path, progress=None) -> RunResult:
    from . import plots
    from .steady import steady_profile

    m, sc, law = case.material(), case.scales(), case.fluid_law()
    sec = case.section("steady")
    name, val = one_of(case, "steady", "slope", "angle_deg")
    slope = float(val) if name == "slope" else slope_from_angle(val)
    fi = FirstIntegral(slope, m, sc)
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
    summ = prof.summary()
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


# -- stability diagram ---------------------------------------------------------

def run_stability(case: Case, out: Path, progress=None) -> RunResult:
    from . import plots
    from .chute import h_stop

    m, sc = case.material(), case.scales()
    sec = case.section("stability")
    slopes = slopes_of(case, "stability")
    angles = angle_from_slope(slopes)
    hs = np.empty(len(slopes))
    for i, s in enumerate(slopes):
        hs[i] = h_stop(s, m, sc, method=sec["method"], n_elements=sec["n_elements"])
        if progress:
            progress(i + 1, len(slopes), f"{angles[i]:.2f} deg")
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


# -- flow rule -----------------------------------------------------------------

def run_flow_rule(case: Case, out: Path, progress=None) -> RunResult:
    from . import plots

    m, sc, law = case.material(), case.scales(), case.fluid_law()
    sec = case.section("flow_rule")
    slopes = slopes_of(case, "flow_rule")
    depths = sec["h_over_h_stop"]
    variants = sec["variants"] or [{}]
    tables: list[tuple[str, FlowRule]] = []
    total = len(variants) * len(slopes)
    done = 0
    for v in variants:
        mat = m.replace(**{k: x for k, x in v.items() if k != "label"})
        label = v.get("label") or ", ".join(f"{k}={x:g}" for k, x in v.items()) or "base"
        parts = []
        for s in slopes:
            parts.append(flow_rule([s], depths, mat, sc, degree=sec["degree"],
                                   n_elements=sec["n_elements"] or None, fluid_law=law))
            done += 1
            if progress:
                progress(done, total, f"{label}: {angle_from_slope(s):.2f} deg")
        cols = {c: np.concatenate([p.columns[c] for p in parts]) for c in parts[0].columns}
        tables.append((label, FlowRule(cols, [q for p in parts for q in p.profiles])))
    out.mkdir(parents=True, exist_ok=True)
    header = ["variant"] + list(tables[0][1].columns)
    rows = []
    for label, t in tables:
        for i in range(len(t)):
            rows.append([label] + [float(t.columns[c][i]) for c in t.columns])
    files = [write_csv(out / "flow_rule.csv", header, rows)]
    files.append(plots.plot_flow_rule(tables, out / "flow_rule.png",
                                      reference=sec["reference_line"],
                                      title=case.data.get("name", "")))
    files.append(plots.plot_ratio(tables, out / "velocity_ratio.png"))
    files.append(plots.plot_static_layer(tables, out / "static_layer.png"))
    lines = []
    summ = {}
    pname, pval = one_of(case, "flow_rule", "profiles_angle_deg", "profiles_slope",
                         required=False)
    if pname is not None:
        s_prof = slope_from_angle(pval) if pname == "profiles_angle_deg" else float(pval)
        ratios = sec["profiles_h_over_h_stop"]
        if ratios is None:
            ratios = np.array([1.05, 1.5, 2.0, 3.0])
        sets, prow = [], []
        for v in variants:
            mat = m.replace(**{k: x for k, x in v.items() if k != "label"})
            label = v.get("label") or ", ".join(f"{k}={x:g}" for k, x in v.items()) or "base"
            fr = flow_rule([s_prof], ratios, mat, sc, degree=sec["degree"], fluid_law=law)
            sets.append((label, fr.profiles))
            for p in fr.profiles:
                prow.extend([[label, p.h, float(z), float(vv)]
                             for z, vv in zip(p.z, p.velocity, strict=True)])
        files.append(plots.plot_velocity_profiles(sets, out / "velocity_profiles.png"))
        files.append(write_csv(out / "velocity_profiles.csv", ["variant", "h", "z", "velocity"],
                               prow))
    for label, t in tables:
        # least-squares slope of Fr vs (h/h_stop - 1) through the origin
        x = t["h_over_h_stop"] - 1.0
        a = float(np.sum(x * t["froude"]) / np.sum(x * x))
        r = t["velocity_ratio"]
        lines.append(f"flow rule [{label}]: {len(np.unique(t['slope']))} slopes x {len(depths)} "
                     f"depths; Fr ~ {a:.4g} (h/h_stop - 1) (paper's line: "
                     f"{sec['reference_line']:g}); r in [{np.min(r):.3f}, {np.max(r):.3f}]")
        zs = t["static_layer"]
        lines.append(f"  z_stat in [{np.min(zs):.3g}, {np.max(zs):.3g}] for h_stop in "
                     f"[{np.min(t['h_stop']):.3g}, {np.max(t['h_stop']):.3g}]")
        summ[label] = {"froude_slope": a, "r_min": float(np.min(r)), "r_max": float(np.max(r))}
    return RunResult("flow_rule", out, files, lines, summ, tables)


def run_avalanche_case(case: Case, out: Path, progress=None, resume: bool = False) -> RunResult:
    """The ``avalanche`` kind (see :mod:`pft_fem.avalanche.run`)."""
    from .avalanche.run import run_avalanche

    return run_avalanche(case, out, progress, resume)


def run_calibrate_case(case: Case, out: Path, progress=None) -> RunResult:
    """The ``calibrate`` kind (see :mod:`pft_fem.calibrate`)."""
    from .calibrate import run_calibration_case

    return run_calibration_case(case, out, progress)


def run_sweep_case(case: Case, out: Path, progress=None, scheduler=None,
                   workers=None) -> RunResult:
    """The ``sweep`` kind (see :mod:`pft_fem.sweep`)."""
    from .sweep import run_sweep

    return run_sweep(case, out, progress, scheduler=scheduler, workers=workers)


DRIVERS = {"steady": run_steady, "stability": run_stability, "flow_rule": run_flow_rule,
           "avalanche": run_avalanche_case, "calibrate": run_calibrate_case,
           "sweep": run_sweep_case}
RESUMABLE = {"avalanche"}
PARALLEL = {"sweep"}


def register_driver(kind: str, func):
    DRIVERS[kind] = func


def run_case(case: Case, out: Path | None = None, progress=None, **options) -> RunResult:
    """Run ``case`` with the driver of its kind; outputs go to ``out``."""
    if case.kind not in DRIVERS:
        raise CaseError(f"no driver for kind {case.kind!r}; valid kinds: "
                        f"{', '.join(sorted(DRIVERS))}")
    out = Path(out) if out else case.output_dir()
    if case.kind not in RESUMABLE:
        options.pop("resume", None)
    if case.kind not in PARALLEL:
        options.pop("scheduler", None)
        options.pop("workers", None)
    return DRIVERS[case.kind](case, out, progress, **options)
