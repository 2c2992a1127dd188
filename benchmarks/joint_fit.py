"""Figures of the joint fit's wave evaluations (prints figures; not a test).

    python benchmarks/joint_fit.py speed
    python benchmarks/joint_fit.py family [--nz 12] [--dx-far 8] [--set A=5.4996 ...]
    python benchmarks/joint_fit.py meshes --start WAVE.npz --set A=... [--meshes 1/8/12,...]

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
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pft_fem import Material, ParameterError, Scales
from pft_fem.travelling.continuation import continue_family
from pft_fem.travelling.targets import WAVE_TARGETS, WaveMesh, WaveModel
from pft_fem.travelling.wave import TravellingWave

ROOT = Path(__file__).resolve().parents[1]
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
    twp = wm._new_problem({"slope": 0.633, **m.as_dict(), **sc.as_dict()}, "excess_mass",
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
    with np.load(path) as z:
        start = tuple(z[k] for k in ("rho", "h", "speed", "h_bed", "x_col", "s_lev"))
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("speed", "family", "meshes"))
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
    ap.add_argument("--meshes", default="1/8/12,0.5/4/25,0.25/4/25,0.125/4/50",
                    help="meshes: front columns/far columns/levels, comma-separated")
    args = ap.parse_args(argv)
    {"speed": speed, "family": family, "meshes": meshes}[args.what](args)


if __name__ == "__main__":
    main()
