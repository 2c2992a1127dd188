"""Figures of the joint fit's wave evaluations (prints figures; not a test).

    python benchmarks/joint_fit.py speed
    python benchmarks/joint_fit.py family [--nz 12] [--dx-far 8] [--set A=5.4996 ...]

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
bed crosses h_stop and where the family folds.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pft_fem import Material, Scales
from pft_fem.travelling.continuation import continue_family
from pft_fem.travelling.targets import WAVE_TARGETS, WaveMesh, WaveModel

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


def family(args):
    m, sc = _material(args.set)
    wm = WaveModel.from_file(START, 0.633, MU05, mesh=WaveMesh(L=3000.0, Nz=args.nz,
                                                               dx_far=args.dx_far), log=print)
    cond = "given_excess_mass"
    wm.solve(0.633, cond, 500.0, MU05)
    w = wm.solve(0.633, cond, 500.0, m, sc)
    if w is None:
        print("no wave of excess mass 500 for this material on this mesh (log above)")
        return
    _, _, twp = wm.states[(0.633, cond, 500.0)]
    print(f"{wm.ref.describe()}; material {m.as_dict()}, tau {sc.tau:g}")
    rows = []

    def on_point(pt):
        ms = pt.wave.measures()
        rows.append((pt.parameter, ms["h_bed_over_h_stop"]))
        print(f"  M {pt.parameter:8.1f}  speed {ms['speed']:.4f}  bed/h_stop "
              f"{ms['h_bed_over_h_stop']:.5f}  h_max {ms['h_max']:.3f}  front+body "
              f"{ms['width_no_tail']:.1f}{'  (fold before)' if pt.fold_before else ''}",
              flush=True)

    fam = continue_family(twp, w, "excess_mass", 0.1, args.steps, direction=1, ds_max=0.3,
                          on_point=on_point, leaves=wm._does_not_fit)
    M, r = np.array(rows).T
    cross = np.nonzero(np.diff(np.sign(r - 1.0)))[0]
    for i in cross:
        mc = M[i] + (1.0 - r[i]) * (M[i + 1] - M[i]) / (r[i + 1] - r[i])
        print(f"bed = h_stop at M = {mc:.1f}")
    print(f"family: {fam.stopped}; folds after points {fam.folds}; largest mass {M.max():.1f} "
          f"(bed {r[np.argmax(M)]:.5f} h_stop)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("what", choices=("speed", "family"))
    ap.add_argument("--nz", type=int, default=12)
    ap.add_argument("--dx-far", type=float, default=8.0)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--set", nargs="*", default=[], help="material changes, e.g. mu0=0.6")
    args = ap.parse_args(argv)
    {"speed": speed, "family": family}[args.what](args)


if __name__ == "__main__":
    main()
