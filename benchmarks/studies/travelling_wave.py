"""Mesh and solver studies of the travelling-wave solver (prints figures; not a test).

    python benchmarks/studies/travelling_wave.py convergence [--start wave.npz] [--mass 130]
    python benchmarks/studies/travelling_wave.py ordering [--start wave.npz]
    python benchmarks/studies/travelling_wave.py bed [--start wave.npz] [--set KEY=VALUE]
    python benchmarks/studies/travelling_wave.py bed-by-mass --start OUT/points/NNNN.npz
                                                     --set avalanche.slope=S
    python benchmarks/studies/travelling_wave.py mass-mode [--t-end 3000] [--fronts 0.5,0.25,0.125]
                                                   [--rtol 1e-4] [--dt-max 5]
                                                   [--eigenvalues 8] [--factors F1,F2]
    python benchmarks/studies/travelling_wave.py fig11 [--t-end 2000] [--angles 15] [--at 4]
                                               [--out DIR]
                                               [--set KEY=VALUE]
    python benchmarks/studies/travelling_wave.py tangency --family OUT/family.csv [--set KEY=VALUE]

``convergence``: one wave of the paper's case (cases/travelling_wave_32deg.toml: 32.3
deg, mu0 = 2, d rho/dz = 0, excess mass fixed, bed free) on front-graded meshes
refined by two in x and z together (column spacing at the front / far from it, levels:
1/4/25, 0.5/2/50 -- the shipped case --, 0.25/1/100) and by two in x or z alone
from the shipped mesh; the speed, bed, height, widths, static layer and the leading
eigenvalue on each; observed orders p = log2(|f1 - f2| / |f2 - f3|), the Richardson
limit and the error of each mesh against it.

(The timing of Newton, the spectrum, the mass mode and the co-moving run is the
benchmark ``travelling_wave`` of ``python benchmarks/run.py``.)

``ordering``: the Newton solve from the wave 5 % lighter and the spectrum (10
eigenvalues) with the bordered systems factorized after each column ordering (COLAMD,
the package's choice, against MMD on A^T + A, the time stepper's), in this process.

``bed``: the wave on the start's bed (``h_bed`` fixed, the mass free) on meshes that
refine the columns at the front alone (0.5, 0.25, 0.125 grains), the columns far from it
alone (2 -> 1) and the levels alone (25, 50, 100), from the shipped mesh (0.5 / 2 / 50):
the speed, excess mass, height, width and leading eigenvalue on each, and the observed
orders (``--set material.mu0=0.5 --start cases/paper/targets/wave_start_mu05.npz``: the
lower µ0 = 0.5 wave).

``bed-by-mass``: the same question where a fixed bed is too flat for Newton: on the mesh
of ``cases/travelling_wave_fig11.toml`` (``--set`` its keys, e.g. the slope of the start,
a wave that case wrote), the waves of excess mass 0.95, 1 and 1.05 x 130 with 0.5-grain
front columns give dF/dh_bed, and the wave of mass 130 with 0.25-grain columns, whose
bed the finer front moves, is checked against the speed F predicts for that bed.

``mass-mode``: on the mesh of ``--case`` (default cases/travelling_wave_32deg.toml:
2-grain far columns, 50 levels) with front columns 0.5, 0.25, 0.125 (``--fronts``;
the phase at the start's front): dh_bed/dM from the
waves of mass (1 -+ 0.02) M, the spectrum of the wave of mass M on its bed (each mode's
mass change), and (``--t-end`` > 0) the co-moving runs on that bed from the heavier and
the lighter wave: whether their mass difference grows or decays, and at what rate.
``--factors F1,F2,...``: instead, the family's bed along its mass: the waves of mass
F x M, each from the one before, their bed, speed and dh_bed/dM (is there a second wave
on one bed?).

``tangency``: is the wave's speed on a bed h_bed the speed that the steady flux J_s(h)
of uniform flow selects by tangency, the local minimum of J_s(h) / (h - h_bed) above
max(h_bed, h_stop) (the slope of the line from (h_bed, 0) that touches the flux curve:
the critical point of a depth-averaged wave)?  For the waves of a slope family's ``family.csv`` (the
material of ``--set``, default the paper's with mu0 = 2): the wave's speed beside that
minimum and the depth where it is reached.

``fig11``: the Fig. 11 curve of ``cases/travelling_wave_fig11.toml`` (15 angles,
31.75-42 deg, excess mass 130, the 1300-grain domain) by natural continuation with the
case's corrector (Newton), timed per angle; the baseline in the same process: the other
corrector (chord) over the first three angles; and time stepping to the same state: the
co-moving run at the fourth angle (``--at K``: the K-th) on the bed of that angle's
wave, started from the wave of the angle before, until its thickness is within 1 % of
the wave's height above the bed (or ``--t-end``), its distance to the wave, lab-frame
front position and excess mass over the domain written against time (``--out DIR``:
time_stepping.csv, .png, and time_stepping_last.npz: the last thickness beside the
wave's, fronts aligned), its values at four times, its front speed over the quarters of
the run beside the wave's, the wave's leading eigenvalue (fixed bed), and the family's
wave of the mass the run ends with (three Newton steps in the mass, timed) with the
run's distance from it, when the run does not reach the wave: the state a run on a
fixed bed approaches. Its start is the case's
(``--start`` is not used).

The start ``--start`` is a ``wave.npz`` as ``pft run cases/travelling_wave_32deg.toml``
writes it (default ``cases/waves/travelling_wave_32deg_M130.npz``, that case's wave of
excess mass 130 on its mesh).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.suite.travelling_wave import (  # noqa: E402  (the benchmark's helpers)
    CASE,
    case_problem,
    load_start,
    on_family,
    problem,
    solve_on,
)
from pft_fem.app import builder  # noqa: E402
from pft_fem.app.runner import load_case  # noqa: E402
from pft_fem.nonlinear import ConvergenceError  # noqa: E402
from pft_fem.travelling.spectrum import mass_mode as mass_mode_of  # noqa: E402
from pft_fem.travelling.spectrum import spectrum  # noqa: E402
from pft_fem.travelling.wave import TravellingWaveProblem, transfer  # noqa: E402

QUANTITIES = ("speed", "h_bed_over_h_stop", "h_max", "width", "static_layer_peak",
              "fluidized_fraction", "growth_rate")


def convergence(args):
    start = load_start(args.start)
    meshes = [(1.0, 4.0, 25), (0.5, 2.0, 50), (0.25, 1.0, 100), (0.25, 1.0, 50),
              (0.5, 2.0, 100)]
    rows = {}
    for mesh in meshes:
        _, prob = problem(*mesh)
        m, st = solve_on(prob, start, args.mass)
        rows[mesh] = m
        if mesh[2] == 50 and mesh[0] == 0.5:
            start = st  # the finer meshes start from the shipped one
        print(f"dx_front {mesh[0]:5.2f} dx_far {mesh[1]:4.1f} Nz {mesh[2]:4d}: "
              f"{m['unknowns']:7d} unknowns, {m['iterations']} Newton its "
              f"{m['newton_s']:6.1f} s, spectrum {m['spectrum_s']:6.1f} s | "
              + ", ".join(f"{q} {m[q]:.6g}" for q in QUANTITIES)
              + f", second eigenvalue {m['second']:.4g}", flush=True)
    print("\nobserved order and Richardson limit (x and z refined together):")
    a, b, c = (rows[k] for k in meshes[:3])
    for q in QUANTITIES:
        d1, d2 = a[q] - b[q], b[q] - c[q]
        p = math.log2(abs(d1 / d2)) if d2 != 0 and d1 != 0 else math.nan
        lim = c[q] - d2 / (2 ** p - 1) if math.isfinite(p) and p > 0.3 else math.nan
        err = [abs(r[q] / lim - 1) if math.isfinite(lim) else math.nan for r in (a, b, c)]
        print(f"  {q:20s} p = {p:5.2f}  limit {lim:.6g}  rel. error 1/4/25 {err[0]:.2e}, "
              f"0.5/2/50 {err[1]:.2e}, 0.25/1/100 {err[2]:.2e}")
    print("\nthe shipped mesh's error by direction (finer by two in x only / z only):")
    base, fx, fz = rows[meshes[1]], rows[meshes[3]], rows[meshes[4]]
    for q in QUANTITIES:
        print(f"  {q:20s} x: {fx[q] - base[q]: .3e}   z: {fz[q] - base[q]: .3e}")


def front(args):
    """The leading eigenvalue against the column spacing at the front alone (dx_far
    2, 25 levels: the depth resolution does not change it), and against the front's
    position relative to the columns (the phase threshold) at the shipped spacing."""
    start = load_start(args.start)
    for dxf in (1.0, 0.5, 0.35, 0.25, 0.18, 0.125, 0.09, 0.0625):
        _, prob = problem(dxf, 2.0, 25)
        m, st = solve_on(prob, start, args.mass)
        start = st
        print(f"dx_front {dxf:6.4f}: {m['unknowns']:6d} unknowns, {m['newton_s']:5.1f} s | "
              f"speed {m['speed']:.6g}, h_max {m['h_max']:.6g}, width {m['width']:.6g}, "
              f"leading eigenvalue {m['growth_rate']:.4e}, next {m['second']:.4e}",
              flush=True)


BED_MESHES = ((0.5, 2.0, 50), (0.25, 2.0, 50), (0.125, 2.0, 50), (0.5, 1.0, 50),
              (0.5, 2.0, 25), (0.5, 2.0, 100))


def bed(args):
    """The wave on the start's bed on meshes refined in one direction at a time (each
    finer front from the wave of the one before it, the others from the start)."""
    start = load_start(args.start)
    hb = start[3]
    rows, waves = {}, {}
    for i, mesh in enumerate(BED_MESHES):
        case, prob = problem(*mesh, args.set)
        src = waves.get(BED_MESHES[i - 1]) if 0 < i < 3 else start
        if src is None:
            continue
        t0 = time.perf_counter()
        try:
            twp, w = on_family(prob, (*src[:3], hb, *src[4:]))  # on this mesh's family,
            twh = TravellingWaveProblem(w.problem, None, 0.1, "h_bed")  # then to the bed
            twh.phase_col = twp.phase_col
            twh.set_parameter("h_bed", hb)
            w = twh.solve(twh.pack(w.rho, w.h, w.speed))
            sp = spectrum(twh, w, k=6, scan_to=1.0)
        except ConvergenceError as e:  # the mass is barely determined at a fixed bed
            print(f"dx_front {mesh[0]:5.3f} dx_far {mesh[1]:3.1f} Nz {mesh[2]:3d}: {e}",
                  flush=True)
            continue
        waves[mesh] = (w.rho, w.h, w.speed, w.h_bed, prob.ref.x_col, prob.ref.s_lev)
        m = w.measures()
        rows[mesh] = m | {"growth_rate": sp.growth_rate}
        print(f"dx_front {mesh[0]:5.3f} dx_far {mesh[1]:3.1f} Nz {mesh[2]:3d}: "
              f"{twh.n_unknowns:6d} unknowns, {time.perf_counter() - t0:5.1f} s | speed "
              f"{m['speed']:.10f}, excess mass {m['excess_mass']:.4f}, h_max "
              f"{m['h_max']:.5f}, width {m['width']:.2f}, leading eigenvalue "
              f"{sp.growth_rate:+.3e}", flush=True)
    print(f"\non the bed h_bed = {hb:.8g}: observed orders p = log2(|f1 - f2| / |f2 - f3|)")
    for label, trio in (("front columns 0.5/0.25/0.125", BED_MESHES[:3]),
                        ("levels 25/50/100", (BED_MESHES[4], BED_MESHES[0], BED_MESHES[5]))):
        for q in ("speed", "excess_mass", "h_max"):
            if not all(k in rows for k in trio):
                break
            a, b, c = (rows[k][q] for k in trio)
            p = math.log2(abs((a - b) / (b - c))) if b != c and a != b else math.nan
            print(f"  {label:29s} {q:12s} differences {a - b:+.3e}, {b - c:+.3e}  p = {p:.2f}")
    ref = rows.get(BED_MESHES[0])
    if ref and BED_MESHES[3] in rows:
        print("  far columns 2 -> 1: " + ", ".join(
            f"{q} {rows[BED_MESHES[3]][q] / ref[q] - 1:+.2e}" for q in ("speed", "excess_mass")))


def bed_by_mass(args):
    """dF/dh_bed from three masses on one front, the speed predicted on a finer one."""
    src = load_start(args.start)

    def wave(dx_front, mass, start):
        _, prob = case_problem(ROOT / "cases" / "travelling_wave_fig11.toml",
                               [*args.set, f"avalanche.dx_front={dx_front}"])
        _, w = on_family(prob, start, mass)
        return w, (w.rho, w.h, w.speed, w.h_bed, prob.ref.x_col, prob.ref.s_lev)

    w1, s1 = wave(0.5, args.mass, src)
    lo, _ = wave(0.5, 0.95 * args.mass, s1)
    hi, _ = wave(0.5, 1.05 * args.mass, s1)
    fine, _ = wave(0.25, args.mass, s1)
    dF = (hi.speed - lo.speed) / (hi.h_bed - lo.h_bed)
    pred = w1.speed + dF * (fine.h_bed - w1.h_bed)
    print(f"0.5-grain front, excess mass x 0.95 / 1 / 1.05: beds {lo.h_bed:.8f} {w1.h_bed:.8f} "
          f"{hi.h_bed:.8f}, speeds {lo.speed:.9f} {w1.speed:.9f} {hi.speed:.9f}: "
          f"dF/dh_bed = {dF:.6g}")
    print(f"0.25-grain front, mass {args.mass:g}: bed moved {fine.h_bed - w1.h_bed:+.3e}, speed "
          f"{fine.speed:.9f} (moved {fine.speed / w1.speed - 1:+.3e}); F(h_bed) predicts "
          f"{pred:.9f}: off by {fine.speed / pred - 1:+.2e}")


def mass_mode(args, rel=0.02):
    """Is one of the leading eigenvalues the wave's mass mode?  On front columns 0.5,
    0.25, 0.125 (each from the last): the waves of excess mass (1 -+ rel) x M give
    dh_bed/dM along the family, and the quasi-static mass balance of a wave on a fixed
    bed, dM/dt = c (h_bed - h_deposit) with the deposit that of the family member of the
    wave's mass, predicts the eigenvalue -c dh_bed/dM; beside it the spectrum of the wave
    of mass M on its bed, each eigenvalue with its mode's mass change (per unit of its
    largest thickness change) and where that change is largest (from the front)."""
    src = load_start(args.start)
    if args.factors:
        return _bed_along_mass(args, src)
    for dxf in (float(f) for f in args.fronts.split(",")):
        _, prob = case_problem(args.case, [*args.set, f"avalanche.dx_front={dxf}"])
        t0 = time.perf_counter()
        lo = on_family(prob, src, (1 - rel) * args.mass, None)[1]
        hi = on_family(prob, src, (1 + rel) * args.mass, None)[1]
        twp, w = on_family(prob, src, args.mass, None)  # last: the problem is on its bed
        src = (w.rho, w.h, w.speed, w.h_bed, prob.ref.x_col, prob.ref.s_lev)
        dhdm = (hi.h_bed - lo.h_bed) / (2 * rel * args.mass)
        mm = mass_mode_of(twp, w)  # the same from one linear solve
        print(f"dx_front {dxf:5.3f}: {time.perf_counter() - t0:5.1f} s | speed {w.speed:.8f}, "
              f"bed {w.h_bed:.8f}, beds at mass x (1 -+ {rel:g}) {lo.h_bed:.8f} {hi.h_bed:.8f}"
              f": dh_bed/dM = {dhdm:.5e} (linear solve {mm.dh_bed_dM:.5e}), quasi-static "
              f"mass eigenvalue -c dh_bed/dM = {-w.speed * dhdm:+.4e}", flush=True)
        if not args.eigenvalues:
            sp = None
        else:
            sp = spectrum(twp, w, k=args.eigenvalues, scan_to=1.0)
            x = prob.ref.x_col
            xf = x[twp.phase_col]
            dh = sp.vectors[twp.N: twp.N + twp.nc]
        for i, lam in enumerate(sp.eigenvalues if sp else ()):
            where = x[int(np.argmax(np.abs(dh[:, i])))] - xf
            tag = " (translation)" if i == sp.translation else ""
            print(f"    eigenvalue {lam.real:+.4e} {lam.imag:+.2e}i  mass change "
                  f"{sp.mass_change[i]:+9.3f}  largest |dh| at {where:+8.1f} grains from "
                  f"the front{tag}", flush=True)
        if args.t_end > 0:
            for sign in args.signs.split(","):
                _mass_relaxes(w, {"+": hi, "-": lo}[sign], args.mass, args.t_end, args.rtol,
                              args.dt_max)


def _bed_along_mass(args, src):
    """The family's bed, speed and dh_bed/dM at the masses ``--factors`` x ``--mass``."""
    for dxf in (float(f) for f in args.fronts.split(",")):
        _, prob = case_problem(args.case, [*args.set, f"avalanche.dx_front={dxf}"])
        s = src
        for f in (float(v) for v in args.factors.split(",")):
            twp, w = on_family(prob, s, f * args.mass, None)
            s = (w.rho, w.h, w.speed, w.h_bed, prob.ref.x_col, prob.ref.s_lev)
            m = w.measures()
            print(f"dx_front {dxf:5.3f}: mass {m['excess_mass']:8.2f}  bed {w.h_bed:.6f}  "
                  f"speed {w.speed:.6f}  dh_bed/dM {mass_mode_of(twp, w).dh_bed_dM:+.4e}  "
                  f"width {m['width']:.1f}", flush=True)


def tangency(args):
    """The steady flux's tangency speed from each wave's bed (see the module docstring)."""
    import csv

    from scipy.optimize import minimize_scalar

    from pft_fem import Material, h_stop, steady_profile

    m = Material(**{k.split(".")[1]: float(v) for k, v in (s.split("=") for s in args.set)
                    if k.startswith("material.")})
    with open(args.family, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows[: args.angles or None]:
        s, hb, c = float(r["slope"]), float(r["h_bed"]), float(r["speed"])
        hs = h_stop(s, m)

        def secant(h, s=s, hb=hb):
            return steady_profile(h, s, m).flux / (h - hb)

        lo = max(hb, hs)  # the flux has a square-root fold at h_stop: a log grid there
        hh = lo + (3.0 * hs - lo) * np.logspace(-4, 0, 60)
        q = np.array([secant(h) for h in hh])
        mins = [i for i in range(1, len(hh) - 1) if q[i] < q[i - 1] and q[i] <= q[i + 1]]
        head = (f"{math.degrees(math.atan(s)):6.2f} deg: bed {hb / hs:.4f} h_stop, wave speed "
                f"{c:.5f}, h_max {float(r['h_max']):.3f}; J_s/(h - h_bed) at h -> h_stop+ "
                f"{q[0]:.5f}")
        if not mins:
            print(f"{head}; no interior minimum up to 3 h_stop", flush=True)
            continue
        for i in mins:
            best = minimize_scalar(secant, bounds=(hh[i - 1], hh[i + 1]), method="bounded",
                                   options={"xatol": 1e-7})
            print(f"{head}; a local minimum (tangency) {best.fun:.5f} at h = {best.x:.4f} "
                  f"({best.x / hs:.4f} h_stop): wave / tangency = {c / best.fun:.5f}",
                  flush=True)


def _mass_relaxes(w, other, mass, t_end, rtol=1e-4, dt_max=5.0, every=25.0):
    """The co-moving run (frame at the wave's speed, on its bed; BDF2 at ``rtol`` =
    ``atol``, steps up to ``dt_max``) from another wave of the family: against time, the
    excess mass of the moving wave (from 20 grains behind its moving layer, where the bed
    behind is deposit, to the inflow) minus the wave's, the deposit there and where it
    leaves the domain minus the bed, and the front's drift in the frame; the rates of the
    wave's mass difference, and over a window 60 grains longer."""
    from pft_fem.avalanche.frame import FrameController, FrameOptions, front_position
    from pft_fem.avalanche.problem import AvalancheState
    from pft_fem.avalanche.stepper import TimeStepper

    p = w.problem
    p.inflow_thickness = w.h_bed
    x, wts = p.ref.x_col, p.ref.column_weights()
    fc = FrameController(FrameOptions(mode="fixed", speed=w.speed), x, p.ref.L, w.h_bed)
    ts = TimeStepper(p, AvalancheState(0.0, other.rho.copy(), other.h.copy()), "bdf2",
                     frame=fc, rtol=rtol, atol=rtol, dt_max=dt_max)
    xf0 = front_position(x, w.h, w.h_bed, 0.1)
    rear = xf0 - w.measures()["width"] - 20.0
    win, win2 = x >= rear, x >= rear - 60.0
    i_rear = int(np.argmin(np.abs(x - rear)))
    mw, mw2 = (float(wts[v] @ (w.h[v] - w.h_bed)) for v in (win, win2))
    t0, rows = time.perf_counter(), []
    for T in np.arange(0.0, t_end + every / 2, every):
        for _ in ts.advance(T) if T > 0 else ():
            pass
        h = ts.state.h
        rows.append((ts.t, float(wts[win] @ (h[win] - w.h_bed)) - mw, h[i_rear] - w.h_bed,
                     h[0] - w.h_bed, front_position(x, h, w.h_bed, 0.1) - xf0,
                     float(wts[win2] @ (h[win2] - w.h_bed)) - mw2))
    t, dm, dep, out, dxf, dm2 = (np.array(c) for c in zip(*rows, strict=True))
    print(f"  co-moving run from the wave of mass {other.measures()['excess_mass']:.4f} on "
          f"the bed of mass {mass:g} ({time.perf_counter() - t0:.1f} s; the wave's window "
          f"from {xf0 - rear:.0f} grains behind its front, mass {mw:.4f}): t, wave mass - "
          "the wave's, deposit - bed at the window's rear and at the outflow, front drift",
          flush=True)
    for i in range(0, len(t), max(1, len(t) // 20)):
        print(f"    {t[i]:7.1f} {dm[i]:+.5e} {dep[i]:+.3e} {out[i]:+.3e} {dxf[i]:+8.3f}",
              flush=True)
    if abs(dep[-1]) < 1e-2 * abs(dep[0]):  # the deposit is the bed again: a wave?
        _settled(p, ts.state, w.speed, front_position(x, h, w.h_bed, 0.1), i_rear)
    q = len(t) // 4
    for a, b in ((0, q), (q, 2 * q), (2 * q, len(t) - 1)):
        if dm[a] * dm[b] > 0 and dm2[a] * dm2[b] > 0:
            r, r2 = (math.log(d[b] / d[a]) / (t[b] - t[a]) for d in (dm, dm2))
            print(f"    rate of the wave's mass difference over t = {t[a]:.0f}-{t[b]:.0f}: "
                  f"{r:+.3e} (window 60 grains longer: {r2:+.3e})", flush=True)


def _settled(p, state, speed, xf, i_rear):
    """Newton on the bed from a run's settled state (its front the phase; behind column
    ``i_rear`` the static deposit of the transient, which is no part of a steady wave,
    set to the bed): the wave it has reached, its mass and its leading eigenvalues."""
    twh = TravellingWaveProblem(p, xf, 0.1, "h_bed")
    h = state.h.copy()
    h[:i_rear] = p.inflow_thickness
    try:
        ws = twh.solve(twh.pack(state.rho, h, speed))
    except ConvergenceError as e:
        print(f"    settled, but Newton on the bed from it fails: {e}", flush=True)
        return
    sp = spectrum(twh, ws, k=6, scan_to=1.0)
    lam = sorted(sp.eigenvalues[sp.others].real)[::-1]
    m = ws.measures()
    print(f"    settled: Newton on the bed from the last state lands on a wave of speed "
          f"{ws.speed:.8f} (the frame's {speed:.8f}), excess mass {m['excess_mass']:.4f}, "
          f"h_max {m['h_max']:.4f}, largest |change| {np.max(np.abs(ws.h - state.h)):.2e}; "
          f"its leading eigenvalues besides translation {lam[0]:+.3e}, {lam[1]:+.3e}",
          flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("convergence", "front", "ordering", "bed",
                                     "bed-by-mass", "mass-mode", "fig11", "tangency"))
    ap.add_argument("--start", default=str(ROOT / "cases" / "waves" /
                                           "travelling_wave_32deg_M130.npz"))
    ap.add_argument("--mass", type=float, default=130.0)
    ap.add_argument("--case", default=str(CASE),
                    help="mass-mode: the case whose mesh and material are used (its front "
                         "columns set by --fronts)")
    ap.add_argument("--fronts", default="0.5,0.25,0.125",
                    help="mass-mode: the front's column widths, finer last")
    ap.add_argument("--factors", default="",
                    help="mass-mode: the family's bed at these multiples of --mass instead")
    ap.add_argument("--eigenvalues", type=int, default=8,
                    help="mass-mode: the spectrum's eigenvalues (0: no spectrum)")
    ap.add_argument("--signs", default="+,-",
                    help="mass-mode: run from the heavier (+) and/or the lighter (-) wave")
    ap.add_argument("--rtol", type=float, default=1e-4, help="mass-mode: the runs' rtol = atol")
    ap.add_argument("--dt-max", type=float, default=5.0, help="mass-mode: the runs' largest step")
    ap.add_argument("--t-end", type=float, default=2000.0,
                    help="fig11, mass-mode: time-stepping limit (mass-mode: 0 for the "
                         "spectra alone)")
    ap.add_argument("--angles", type=int, default=0,
                    help="fig11: the first ANGLES of the case's angles only (default all)")
    ap.add_argument("--out", default="", help="fig11: where to write the time-stepping series")
    ap.add_argument("--at", type=int, default=4,
                    help="fig11: time stepping at this angle of the curve (1 = the first; "
                         "default the fourth, 33.75 deg), from the wave of the angle before")
    ap.add_argument("--family", default="", help="tangency: a slope family's family.csv")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="fig11, bed: a case key changed (e.g. a small mesh to try the "
                         "script, or material.mu0=0.5)")
    args = ap.parse_args(argv)
    if args.what == "fig11":
        return fig11(args)
    if args.what == "tangency":
        return tangency(args)
    if not Path(args.start).exists():
        sys.exit(f"no start wave {args.start}: run `pft run {CASE.relative_to(ROOT)}` first "
                 "or give --start")
    {"convergence": convergence, "front": front,
     "ordering": ordering, "bed": bed, "bed-by-mass": bed_by_mass,
     "mass-mode": mass_mode}[args.what](args)


def ordering(args):
    """Newton from a nearby wave and the spectrum with each column ordering."""
    import pft_fem.travelling.spectrum as stab
    import pft_fem.travelling.wave as wave_mod

    case, prob = problem(0.5, 2.0, 50)
    near = load_start(args.start)
    w0 = prob.ref.column_weights()
    m_near = float(w0 @ (transfer(*near[:2], *near[4:], prob.ref)[1] - near[3]))
    times = {}
    for order in ("MMD_AT_PLUS_A", "COLAMD"):
        wave_mod.BORDERED = stab.BORDERED = order
        m, _ = solve_on(prob, near, 1.05 * m_near, eigenvalues=0)
        twp = TravellingWaveProblem(prob, 0.85 * prob.ref.L, 0.1, "excess_mass", m_near)
        w = twp.solve(twp.start_from(near[0], near[1], near[2], near[3]))
        t = time.perf_counter()
        sp = spectrum(twp, w, k=10)
        t_sp = time.perf_counter() - t
        times[order] = (m["newton_s"], t_sp)
        print(f"{order:14s}: Newton from the wave 5 % lighter {m['iterations']} iterations "
              f"{m['newton_s']:.2f} s (speed {m['speed']:.8g}); spectrum {t_sp:.2f} s "
              f"(leading {sp.growth_rate:.6g})", flush=True)
    a, b = times["MMD_AT_PLUS_A"], times["COLAMD"]
    print(f"COLAMD / MMD_AT_PLUS_A: Newton {b[0] / a[0]:.2f}, spectrum {b[1] / a[1]:.2f}")


def fig11(args):
    """The Fig. 11 curve by continuation, the baseline corrector, time stepping to one
    of its waves (see the module docstring)."""
    from pft_fem.app.kinds.travelling_wave import start_state
    from pft_fem.travelling.continuation import family_at

    case = load_case(ROOT / "cases" / "travelling_wave_fig11.toml", args.set)
    tw, cont = case.section("travelling_wave"), case.section("continuation")
    values = cont["values"][: args.angles] if args.angles else cont["values"]
    if len(values) < 4:
        sys.exit("fig11 needs at least 4 angles (--angles)")
    prob, state0, info = builder.build_problem(case)
    start = start_state(case, prob, state0, info, None, lambda s: None)

    def first_wave():
        p, _, _ = builder.build_problem(case)
        twp = TravellingWaveProblem(p, tw["phase"] * p.ref.L, tw["threshold"],
                                    "excess_mass", tw["excess_mass"])
        return twp, twp.solve(twp.start_from(*start))

    def timed(twp, w, vals, corrector):
        times, t0 = [], time.perf_counter()
        fam = family_at(twp, w, "slope", vals, corrector=corrector,
                        on_point=lambda pt: times.append(time.perf_counter() - t0))
        return fam, np.diff([0.0] + times), time.perf_counter() - t0

    main, other = cont["corrector"], {"chord": "newton", "newton": "chord"}[cont["corrector"]]
    twp, w = first_wave()
    print(f"{twp.n_unknowns} unknowns; start wave at slope {twp.problem.slope:g}: speed "
          f"{w.speed:.6g}", flush=True)
    fam, dts, total = timed(twp, w, values, main)
    for pt, dt in zip(fam.points[1:], dts, strict=True):
        m = pt.wave.measures(twp.threshold)
        print(f"  {math.degrees(math.atan(pt.parameter)):6.2f} deg: {dt:5.1f} s "
              f"speed {m['speed']:.5f} h_bed/h_stop {m['h_bed_over_h_stop']:.5f} "
              f"width {m['width']:.1f}", flush=True)
    print(f"{main} corrector (the case's): {len(fam.points) - 1} angles in {total:.1f} s "
          f"({fam.stopped})", flush=True)
    if len(fam.points) < 5:
        sys.exit("the family stopped before its fourth angle: no baseline or time stepping")
    twp2, w2 = first_wave()
    base, bdts, btotal = timed(twp2, w2, values[:3], other)
    same = max(abs(a.wave.speed / b.wave.speed - 1)
               for a, b in zip(base.points[1:], fam.points[1:4], strict=False))
    print(f"baseline, {other} corrector, first 3 angles: {btotal:.1f} s against "
          f"{sum(dts[:3]):.1f} s with the {main} corrector: {btotal / sum(dts[:3]):.2f}x; "
          f"speeds agree to {same:.1e}", flush=True)
    if not 1 <= args.at < len(fam.points):
        sys.exit(f"--at {args.at}: the family has angles 1-{len(fam.points) - 1}")
    _time_stepping(args, case, twp, fam, args.at, dts[args.at - 1], total)


def _time_stepping(args, case, twp, fam, k, newton_s, total):
    """The co-moving run at the ``k``-th angle (``--at``, default the fourth), on the
    bed of its wave, from the wave of the angle before: the distance to the wave, the
    lab-frame front position and the excess mass against time (written to ``--out``:
    time_stepping.csv and .png), the front speed over the quarters of the run against
    the wave's, the wave's leading eigenvalue, and the time to within 1 % of the wave's
    height (or, not reached, the family's wave of the run's last mass and the run's
    distance from it: :func:`_same_mass`)."""
    from pft_fem.avalanche.frame import FrameController, front_position
    from pft_fem.avalanche.problem import AvalancheState
    from pft_fem.avalanche.stepper import TimeStepper

    prev, goal = fam.points[k - 1].wave, fam.points[k].wave
    angle = math.degrees(math.atan(fam.points[k].parameter))
    pts = goal.problem.with_parameters()
    pts.velocity_jacobian = False
    pts.inflow_thickness = goal.h_bed
    opts = builder.stepper_options(case)
    fo = builder.frame_options(case).replace(mode="front", speed=prev.speed)
    frame = FrameController(fo, pts.ref.x_col, pts.ref.L, goal.h_bed)
    stepper = TimeStepper(pts, AvalancheState(0.0, prev.rho.copy(), prev.h.copy()),
                          options=opts, frame=frame)
    tol = 0.01 * (float(np.max(goal.h)) - goal.h_bed)
    x = pts.ref.x_col
    xf_goal = front_position(x, goal.h, goal.h_bed, twp.threshold)

    def distance(h):  # max |h - h_wave| with the fronts aligned (the frame holds its
        xf = front_position(x, h, goal.h_bed, twp.threshold)  # front only nearly still)
        return float(np.max(np.abs(np.interp(x + (xf - xf_goal), x, h) - goal.h)))

    w = pts.ref.column_weights()

    def row(h, wall):
        return (stepper.t, distance(h), wall, front_position(x, h, goal.h_bed, twp.threshold)
                + stepper.frame_position, float(w @ (h - goal.h_bed)))

    series, t0, reached = [row(prev.h, 0.0)], time.perf_counter(), None
    for _ in stepper.advance(args.t_end):
        series.append(row(stepper.state.h, time.perf_counter() - t0))
        if series[-1][1] <= tol:
            reached = series[-1]
            break
    t, d, wall, xf, mass = (np.array(c) for c in zip(*series, strict=True))
    shift = front_position(x, stepper.state.h, goal.h_bed, twp.threshold) - xf_goal
    _write_series(args.out, t, d, wall, xf, mass, tol, angle,
                  (x, np.interp(x + shift, x, stepper.state.h), goal.h, goal.h_bed))
    goal.problem.inflow_thickness = goal.h_bed  # the co-moving run's linearization
    sp = spectrum(TravellingWaveProblem(goal.problem, None, twp.threshold, "h_bed"), goal, k=6)
    print(f"time stepping at {angle:.2f} deg from the previous wave: max |h - h_wave| "
          f"{d[0]:.3g} -> {d[-1]:.3g} at t = {t[-1]:.0f} ({wall[-1]:.1f} s); 1 % of the "
          f"height: {tol:.3g}; the wave's leading eigenvalue (fixed bed) "
          f"{sp.growth_rate:.4g}", flush=True)
    marks = [int(np.searchsorted(t, f * t[-1])) for f in (0.25, 0.5, 0.75)] + [len(t) - 1]
    ends = [0, *marks]
    print(f"  excess mass over the domain (the wave's {twp.mass:.5g}): "
          + ", ".join(f"{mass[k]:.5g} at t = {t[k]:.0f}" for k in ends))
    print(f"  front speed over the quarters of the run (the wave's {goal.speed:.6g}): "
          + ", ".join(f"{(xf[b] - xf[a]) / (t[b] - t[a]):.6g} ({t[a]:.0f}-{t[b]:.0f})"
                      for a, b in zip(ends[:-1], ends[1:], strict=True) if t[b] > t[a]))
    settled = _speed_settles(t, xf, wall, goal.speed)
    if settled:
        print(f"  the front speed (least squares over 500 time units) is within 0.1 % of the "
              f"wave's from t = {settled[0]:.0f} on ({settled[1]:+.3%} there, "
              f"{settled[2]:+.3%} at the end), after {settled[3]:.1f} s: "
              f"{settled[3] / newton_s:.0f}x the continuation step")
    if reached:
        print(f"  reached at t = {reached[0]:.0f} in {reached[2]:.1f} s; the continuation "
              f"step {newton_s:.1f} s: {reached[2] / newton_s:.0f}x")
        return
    print(f"  not within 1 %: the continuation step ({newton_s:.1f} s) is more than "
          f"{wall[-1] / newton_s:.0f}x faster; the curve by time stepping more than "
          f"{wall[-1] * (len(fam.points) - 1) / total:.0f}x its {total:.0f} s")
    print("  the distance (raw; plot time_stepping.png before reading a rate into it): "
          + ", ".join(f"{d[k]:.3g} at t = {t[k]:.0f}" for k in marks))
    _same_mass(twp, goal, x, stepper.state.h, float(mass[-1]), tol, (t, xf, wall))


def _same_mass(twp, goal, x, h_end, mass_end, tol, series):
    """The family's wave of the run's last excess mass at this slope (bed free; by
    natural continuation in the mass from ``goal``, three Newton steps), timed, and the
    run's last thickness against it, fronts aligned (``series``: the run's t, lab-frame
    front and wall time).  The mass mode on the bed is near neutral (rate -c dh_bed/dM),
    so the run keeps the mass it has after its transient and, where the other modes
    decay, settles onto the wave of that mass, not onto ``goal``."""
    from pft_fem.avalanche.frame import front_position
    from pft_fem.travelling.continuation import family_at

    t, xf, wall = series
    t0 = time.perf_counter()
    twm = TravellingWaveProblem(goal.problem.with_parameters(), None, twp.threshold,
                                "excess_mass", twp.mass)
    twm.phase_col = twp.phase_col
    fam = family_at(twm, goal, "excess_mass", np.linspace(twp.mass, mass_end, 4)[1:],
                    corrector="newton")
    newton_s = time.perf_counter() - t0
    if len(fam.points) < 4:
        print(f"  no wave of the run's last mass {mass_end:.6g} ({fam.stopped})")
        return
    w = fam.points[-1].wave
    shift = (front_position(x, w.h, w.h_bed, twp.threshold)
             - front_position(x, h_end, goal.h_bed, twp.threshold))
    dist = float(np.max(np.abs(np.interp(x + shift, x, w.h) - w.h_bed - (h_end - goal.h_bed))))
    m = t >= t[-1] - 500.0
    c_end = np.polyfit(t[m], xf[m], 1)[0]
    print(f"  the family's wave of the run's last mass, {mass_end:.6g} ({newton_s:.1f} s by "
          f"three Newton steps in the mass from the wave): bed {w.h_bed:.7g} (the run's "
          f"{goal.h_bed:.7g}), speed {w.speed:.6g}, the run's over its last 500 time units "
          f"{c_end / w.speed - 1:+.3%} from it; the run's last thickness is {dist:.3g} from "
          f"it (1 %: {tol:.3g}{', reached' if dist <= tol else ', not reached'}); the run "
          f"{wall[-1]:.0f} s = {wall[-1] / newton_s:.0f}x the Newton steps")


def _speed_settles(t, xf, wall, speed, window=500.0, every=250.0, tol=1e-3):
    """The first end time T of the windows [T - window, T] (T every ``every``) from which
    on the front speed fitted to the lab-frame front stays within ``tol`` of ``speed``:
    (T, its relative error, the last window's, the wall time at T), or None."""
    rel = []
    for end in np.arange(window, t[-1] + 1e-9, every):
        m = (t >= end - window) & (t <= end)
        if m.sum() >= 3:
            rel.append((end, np.polyfit(t[m], xf[m], 1)[0] / speed - 1))
    for k, (end, r) in enumerate(rel):
        if all(abs(e) < tol for _, e in rel[k:]):
            return end, r, rel[-1][1], float(np.interp(end, t, wall))
    return None


def _write_series(out, t, d, wall, xf, mass, tol, angle, last):
    """The time-stepping series as CSV and plots, the last thickness (fronts aligned)
    beside the wave's (``last``: x, h, h_wave, h_bed; in time_stepping_last.npz too);
    ``out`` None: not written."""
    if not out:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pft_fem.io import atomic_write, save_npz

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_write(out / "time_stepping.csv", "w") as fh:
        fh.write("t,distance,wall_seconds,x_front,excess_mass\n")
        fh.writelines(f"{a:.8g},{b:.6g},{c:.4g},{e:.10g},{m:.8g}\n"
                      for a, b, c, e, m in zip(t, d, wall, xf, mass, strict=True))
    x, h, hw, hb = last
    save_npz(out / "time_stepping_last.npz", x=x, h=h, h_wave=hw, h_bed=hb, t=t[-1])
    fig, (ax, am, ah) = plt.subplots(3, 1, figsize=(6, 8.5))
    ax.semilogy(t, d, label="max |h - h_wave| (fronts aligned)")
    ax.axhline(tol, ls="--", c="k", label="1 % of the wave's height")
    ax.set(ylabel="distance [d]", title=f"time stepping to the travelling wave at {angle:.2f} deg")
    ax.legend()
    am.plot(t, mass)
    am.set(xlabel="t [sqrt(d/g)]", ylabel="excess mass over the domain [d^2]")
    ah.plot(x, h - hb, label=f"time stepping, t = {t[-1]:.0f}")
    ah.plot(x, hw - hb, "--", label="travelling wave")
    ah.set(xlabel="x [d] (fronts aligned)", ylabel="h - h_bed [d]")
    ah.legend()
    fig.tight_layout()
    fig.savefig(out / "time_stepping.png", dpi=120)
    print(f"  the raw series: {out / 'time_stepping.csv'}, {out / 'time_stepping.png'}")


if __name__ == "__main__":
    main()
