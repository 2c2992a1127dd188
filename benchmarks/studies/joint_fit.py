"""Figures of the joint fit's wave evaluations (prints figures; not a test).

    python benchmarks/studies/joint_fit.py speed
    python benchmarks/studies/joint_fit.py family [--nz 12] [--dx-far 8] [--set A=5.4996 ...]
    python benchmarks/studies/joint_fit.py meshes --start WAVE.npz --set A=... [--meshes 1/8/12,...]
    python benchmarks/studies/joint_fit.py balance [--start WAVE.npz --set mu0=2 ...]

``speed``: on the mesh of cases/paper/joint_fit.toml, from the shipped start wave
(cases/paper/targets/wave_start_mu05.npz): the first wave on a bed at h_stop (the
start's homotopy), one evaluation at a nearby material (mu0 + 1 %: what a fit's next
step costs), the derivatives of every measure in the five free parameters by the
implicit-function theorem, and the same derivatives by re-solving the waves at
perturbed parameters (central differences), timed in this process; the ratio and the
largest relative difference.

``family``: the wave of excess mass 500 of a material (the start's, with ``--set``
changes, e.g. the joint fit's optimum), continued in its excess mass on the given mesh
(bed free): each point's speed, bed / h_stop, height and front + body width; where the
bed crosses h_stop and where the family folds.  With ``--start`` a wave of the material
itself (e.g. a fit's ``fitted_wave_0.npz``): the family through its wave on a bed at
h_stop, in both directions.

``meshes``: the wave targets (speed, excess mass, front + body) of one material (the
start's with ``--set`` changes) on a bed at h_stop at 32.3 deg, on each of the wave meshes
``--meshes`` (front columns / far columns / levels, 3000 grains), the first started from
``--start``, a wave of that material (e.g. a fit's ``fitted_wave_0.npz``), each next one
from the wave of the mesh before (or from ``--start`` where there was none): how much
the fit's wave mesh moves its targets.

``balance``: the mass balance of a travelling wave, J(xi) = c (h(xi) - h_bed) (Eq. 31 in
the wave frame, exact for every wave of the model), against the steady flux J_s(h) of
uniform flow at the local thickness.  First for the targets alone (no model): the
experiment's wave (speed 1.9, 8900 d^2 over 700 grains of front and body, on a bed at
the Fig. 6 fit's h_stop at 32.3 deg) against the flux of the target flow rule,
J = 0.8 (h/h_stop - 1) h sqrt(h cos phi): the body's flux over that of uniform flow at
its mean thickness, the flow rule's tangency speed on that bed and the plateau
thickness a quasi-steady body at the wave's speed would have.  Then along a wave of the
model (``--start``, default the shipped mu0 = 0.5 wave at 32.3 deg, with the material of
``--set``, at the slope ``--slope``, default 0.633): c (h - h_bed) / J_s(h), J_s from
the steady solver, where h exceeds h_stop and the bed: does the model's body carry the
steady flux of its thickness?
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pft_fem import Material, ParameterError, Scales
from pft_fem.calibration.wave_model import WAVE_TARGETS, WaveMesh, WaveModel
from pft_fem.travelling.continuation import continue_family
from pft_fem.travelling.wave import TravellingWave
from pft_fem.travelling.wavefile import load_wave

ROOT = Path(__file__).resolve().parents[2]
START = ROOT / "cases" / "paper" / "targets" / "wave_start_mu05.npz"
MU05 = Material(rho_star=0.6, A=5.5, delta0=0.6, u=2.7, mu0=0.5)
FREE = ["A", "delta0", "u", "mu0", "tau"]


def _material(changes):
    m, sc = MU05, Scales()
    for c in changes:
        k, v = c.split("=")
        if k in ("tau", "l_over_d"):
            sc = sc.replace(**{k: float(v)})
        else:
            m = m.replace(**{k: float(v)})
    return m, sc


def speed(args):
    wm = WaveModel.from_file(START, 0.633, MU05, mesh=WaveMesh(L=3000.0, Nz=12, dx_far=8.0))
    cond = "given_h_bed_over_h_stop"
    t = time.perf_counter()
    wm.solve(0.633, cond, 1.0, MU05)
    t_start = time.perf_counter() - t
    t = time.perf_counter()
    d = wm.sensitivities(0.633, cond, 1.0, FREE)
    t_ift = time.perf_counter() - t
    t = time.perf_counter()
    w = wm.solve(0.633, cond, 1.0, MU05.replace(mu0=0.505))
    t_near = time.perf_counter() - t
    print(f"{wm.ref.describe()}: the start wave on a bed at h_stop {t_start:.1f} s; the wave "
          f"at mu0 + 1 % {t_near:.2f} s ({w.newton.iterations} Newton iterations)")
    wm.solve(0.633, cond, 1.0, MU05)
    t = time.perf_counter()
    worst = 0.0
    for j, p in enumerate(FREE):
        e = 1e-4 * max(abs(getattr(Scales() if p == "tau" else MU05, p)), 1e-3)
        vals = []
        for sgn in (1.0, -1.0):
            if p == "tau":
                vals.append(wm.solve(0.633, cond, 1.0, MU05, Scales(tau=1.0 + sgn * e)))
            else:
                m = MU05.replace(**{p: getattr(MU05, p) + sgn * e})
                vals.append(wm.solve(0.633, cond, 1.0, m))
        up, dn = (v.measures() for v in vals)
        for k in WAVE_TARGETS:
            fd = (up[k] - dn[k]) / (2 * e)
            if abs(fd) > 1e-6:
                worst = max(worst, abs(d[k][j] - fd) / abs(fd))
    t_fd = time.perf_counter() - t
    print(f"derivatives of {len(WAVE_TARGETS)} measures in {len(FREE)} parameters: implicit "
          f"function {t_ift:.2f} s, re-solved waves {t_fd:.2f} s: {t_fd / t_ift:.1f}x; largest "
          f"relative difference {worst:.2e}")
    for k in ("speed", "excess_mass", "h_max", "width_no_tail"):
        print(f"  d {k} / d ({', '.join(FREE)}) = " + ", ".join(f"{v:.4g}" for v in d[k]))


def _start_on_h_stop(args, m, sc, mesh):
    """The wave of the material of ``--start`` (a wave of it) on a bed at h_stop, and a
    fixed-mass problem at its excess mass."""
    wm = WaveModel.from_file(args.start, 0.633, m, sc, mesh=mesh, log=print)
    w = wm.solve(0.633, "given_h_bed_over_h_stop", 1.0, m, sc)
    mass = w.measures(mesh.threshold)["excess_mass"]
    twp = wm.new_problem({"slope": 0.633, **m.as_dict(), **sc.as_dict()}, "excess_mass",
                          mass)
    return wm, twp, twp.solve(twp.start_from(w.rho, w.h, w.speed, w.h_bed))


def family(args):
    m, sc = _material(args.set)
    mesh = WaveMesh(L=3000.0, Nz=args.nz, dx_far=args.dx_far, dx_front=args.dx_front)
    if args.start is not None:  # a wave of the material itself
        wm, twp, w = _start_on_h_stop(args, m, sc, mesh)
        directions = (1.0, -1.0)
    else:
        wm = WaveModel.from_file(START, 0.633, MU05, mesh=mesh, log=print)
        cond = "given_excess_mass"
        wm.solve(0.633, cond, 500.0, MU05)
        w = wm.solve(0.633, cond, 500.0, m, sc)
        if w is None:
            print("no wave of excess mass 500 for this material on this mesh (log above)")
            return
        _, _, twp = wm.states[(0.633, cond, 500.0)]
        directions = (1.0,)
    print(f"{wm.ref.describe()}; material {m.as_dict()}, tau {sc.tau:g}")
    for d in directions:
        _family_from(args, wm, twp, w, d)
        twp.set_parameter("excess_mass", w.measures(mesh.threshold)["excess_mass"])
        twp.problem.inflow_thickness = w.h_bed


def _family_from(args, wm, twp, w, direction):
    rows = []

    def on_point(pt):
        ms = pt.wave.measures()
        rows.append((pt.parameter, ms["h_bed_over_h_stop"]))
        print(f"  M {pt.parameter:8.1f}  speed {ms['speed']:.4f}  bed/h_stop "
              f"{ms['h_bed_over_h_stop']:.6f}  h_max {ms['h_max']:.3f}  front+body "
              f"{ms['width_no_tail']:.1f}{'  (fold before)' if pt.fold_before else ''}",
              flush=True)

    fam = continue_family(twp, w, "excess_mass", args.ds, args.steps, direction=direction,
                          ds_max=3 * args.ds, on_point=on_point, leaves=wm._does_not_fit)
    if not rows:
        print(f"family: {fam.stopped}; no point")
        return
    M, r = np.array(rows).T
    cross = np.nonzero(np.diff(np.sign(r - 1.0)))[0]
    for i in cross:
        mc = M[i] + (1.0 - r[i]) * (M[i + 1] - M[i]) / (r[i + 1] - r[i])
        print(f"bed = h_stop at M = {mc:.1f}")
    print(f"family: {fam.stopped}; folds after points {fam.folds}; largest mass {M.max():.1f} "
          f"(bed {r[np.argmax(M)]:.5f} h_stop)")


def meshes(args):
    m, sc = _material(args.set)
    path = args.start or START
    z = load_wave(path, need=("speed", "h_bed", "grid"))
    start = (z.rho, z.h, z.speed, z.h_bed, z.x_col, z.s_lev)
    print(f"material {m.as_dict()}, tau {sc.tau:g}; start {path}", flush=True)
    prev = start
    for spec in args.meshes.split(","):
        dxf, dxfar, nz = (float(v) for v in spec.split("/"))
        mesh = WaveMesh(L=3000.0, Nz=int(nz), dx_front=dxf, dx_far=dxfar)
        t = time.perf_counter()
        try:
            wm = WaveModel(prev, 0.633, m, sc, mesh=mesh)
            w = wm.solve(0.633, "given_h_bed_over_h_stop", 1.0, m, sc)
        except ParameterError as e:
            w = e
        took = time.perf_counter() - t
        if not isinstance(w, TravellingWave):
            print(f"  {spec}: no wave ({took:.1f} s): {w}", flush=True)
            prev = start
            continue
        prev = (w.rho, w.h, w.speed, w.h_bed, wm.ref.x_col, wm.ref.s_lev)
        ms = w.measures(mesh.threshold)
        print(f"  {spec} ({wm.ref.N + wm.ref.ncol} unknowns, {took:.1f} s): speed "
              f"{ms['speed']:.5f}, excess mass {ms['excess_mass']:.1f}, front + body "
              f"{ms['width_no_tail']:.1f}, h_max {ms['h_max']:.3f}, h_bed {ms['h_bed']:.4f} "
              f"({ms['h_bed_over_h_stop']:.5f} h_stop)", flush=True)


TARGETS = ROOT / "cases" / "paper" / "targets"


def _experiment():
    """The experiment's wave from the target table ``wave.csv`` (slope, speed, trapped
    mass, front + body length) and the slope of the target flow rule Fr = a (h/h_stop -
    1) from ``flow_rule.csv`` (the mean of Fr / (h/h_stop - 1) over its rows)."""
    from pft_fem.calibration import read_csv_rows

    def table(name):
        (_, head), *rows = read_csv_rows(TARGETS / name)
        return [dict(zip(head, map(float, r), strict=True)) for _, r in rows]

    w = table("wave.csv")[0]
    rule = [r["froude"] / (r["h_over_h_stop"] - 1.0) for r in table("flow_rule.csv")]
    return {"slope": w["slope"], "speed": w["speed"], "mass": w["excess_mass"],
            "length": w["width_no_tail"], "flow_rule": float(np.mean(rule))}


#: the experiment's wave and the target flow rule's slope (see :func:`_experiment`)
EXPERIMENT = _experiment()


def _rule_flux(h, hs, cos):
    """The flux h U_f of the target flow rule Fr = 0.8 (h/h_stop - 1), Fr = U_f /
    sqrt(h cos phi)."""
    return EXPERIMENT["flow_rule"] * (h / hs - 1.0) * h * np.sqrt(h * cos)


def balance(args):
    """The wave's mass balance against the steady flux (see the module docstring)."""
    from pft_fem import h_stop

    e = EXPERIMENT
    cos = 1.0 / np.hypot(1.0, e["slope"])
    hs = float(h_stop(e["slope"], MU05))  # the Fig. 6 fit's, as stability.csv
    c, ebar = e["speed"], e["mass"] / e["length"]
    c_star = e["flow_rule"] * np.sqrt(hs * cos)  # J / (h - h_stop) as h -> h_stop
    e_p = hs * ((c / c_star) ** (2.0 / 3.0) - 1.0)
    print(f"targets at {np.degrees(np.arctan(e['slope'])):.2f} deg, bed at h_stop = {hs:.4f}:"
          f" the flow rule's tangency speed {c_star:.4f} (J/(h - h_stop) grows with h), "
          f"the wave's {c:g} = {c / c_star:.3f} of it")
    print(f"  the wave's body: mean excess {ebar:.2f} grains, flux c (h - h_bed) = "
          f"{c * ebar:.2f}; uniform flow at h = {hs + ebar:.2f} by the flow rule: "
          f"{_rule_flux(hs + ebar, hs, cos):.2f} (the body carries "
          f"{c * ebar / _rule_flux(hs + ebar, hs, cos):.3f} of it)")
    print(f"  a body in uniform flow at speed {c:g}: excess {e_p:.3f} grains "
          f"(J_rule = c (h - h_stop)); {e['mass']:g} d^2 would need {e['mass'] / e_p:.0f} "
          f"grains of it; the speed that the rule's flux at the body's mean excess would give: "
          f"{_rule_flux(hs + ebar, hs, cos) / ebar:.2f}")
    _wave_balance(args, hs, cos, ebar)


def _wave_balance(args, hs, cos, ebar):
    """c (h - h_bed) / J_s(h) along the wave ``--start`` (at slope ``--slope``, the
    material of ``--set``), over the columns above h_stop and the bed behind the front,
    and the mean excess a body carrying that fraction of the target rule's flux would
    have at the experiment's speed on a bed at the rule's h_stop ``hs``."""
    from scipy.optimize import brentq

    from pft_fem.travelling.balance import column_flux_fraction

    m, sc = _material(args.set)
    z = load_wave(args.start or START, need=("speed", "h_bed", "grid"))
    h, c, hb, x = z.h, float(z.speed), float(z.h_bed), z.x_col
    s = args.slope
    hs_m, xf, body, ratio, wts = column_flux_fraction(h, x, c, hb, s, m, sc)
    if len(body) == 0:
        raise SystemExit(f"{args.start}: no column above h_stop = {hs_m:.4g} and the bed")
    k = int(body[np.argmax(h[body])])
    print(f"model wave {Path(args.start or START).name} at slope {s:g} "
          f"({', '.join(args.set) or 'mu0 = 0.5'}): speed {c:.5f}, bed {hb / hs_m:.4f} "
          f"h_stop, h_max {h[k]:.3f} at {xf - x[k]:.1f} behind the front; {len(body)} "
          "columns above h_stop and the bed")
    pos = xf - x[body]
    for lo, hi in ((0, 5), (5, 20), (20, 60), (60, 200), (200, 1e9)):
        sel = (pos >= lo) & (pos < hi)
        if sel.any():
            print(f"  {lo:g}-{hi:g} grains behind the front: c (h - h_bed) / J_s(h) "
                  f"{ratio[sel].min():.3f} - {ratio[sel].max():.3f} (mass-weighted "
                  f"{np.average(ratio[sel], weights=wts[sel]):.3f}, "
                  f"{wts[sel].sum():.1f} d^2)")
    r_w = float(np.average(ratio, weights=wts))
    print(f"  at the peak {ratio[np.argmax(h[body])]:.3f}; over those columns "
          f"(mass-weighted) {r_w:.3f}")
    ce = EXPERIMENT["speed"]  # a uniform body at this speed carrying r_w of the rule's flux
    need = ce * ebar / _rule_flux(hs + ebar, hs, cos)
    if r_w * EXPERIMENT["flow_rule"] * np.sqrt(hs * cos) >= ce:
        print(f"  a body carrying {r_w:.3f} of the flow rule's flux runs faster than {ce:g} "
              f"at any excess (the experiment's {ebar:.2f} needs {need:.3f})")
        return
    fit = brentq(lambda y: ce * y - r_w * _rule_flux(hs + y, hs, cos), 1e-9, 1e3)
    print(f"  a body carrying {r_w:.3f} of the flow rule's flux at the experiment's speed "
          f"{ce:g} on its bed: mean excess {fit:.2f} grains (the experiment's {ebar:.2f} "
          f"needs {need:.3f})")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("speed", "family", "meshes", "balance"))
    ap.add_argument("--nz", type=int, default=12)
    ap.add_argument("--dx-far", type=float, default=8.0)
    ap.add_argument("--dx-front", type=float, default=1.0)
    ap.add_argument("--ds", type=float, default=0.1, help="family: arclength step")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--set", nargs="*", default=[], help="material changes, e.g. mu0=0.6")
    ap.add_argument("--start", default=None,
                    help="meshes, family: a wave of the material (default for meshes: the "
                         "shipped start; family: then the family through its wave on a bed "
                         "at h_stop, both ways)")
    ap.add_argument("--slope", type=float, default=EXPERIMENT["slope"],
                    help="balance: the slope of the --start wave (the file does not hold it)")
    ap.add_argument("--meshes", default="1/8/12,0.5/4/25,0.25/4/25,0.125/4/50",
                    help="meshes: front columns/far columns/levels, comma-separated")
    args = ap.parse_args(argv)
    {"speed": speed, "family": family, "meshes": meshes, "balance": balance}[args.what](args)


if __name__ == "__main__":
    main()
