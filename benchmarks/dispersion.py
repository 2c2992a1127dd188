"""Benchmark of the dispersion analysis of uniform flow (prints figures; not a test).

    python benchmarks/dispersion.py [--repeat 3]

1. sigma(k) at 50 wavenumbers for one base state (32.3 deg, 1.01 h_stop, mu0 = 2):
   ``pft_fem.dispersion`` (the reduced standard eigenproblem, every eigenvalue) against
   the dense generalized eigensolver (scipy.linalg.eig(-A(k), M) with the Dirichlet
   row, whose infinite eigenvalues are dropped) on the same matrices; the leading
   eigenvalues agree, the ratio of times is printed.
2. The neutral curve over 15 slopes (31.5-42 deg, mu0 = 0.5): ``neutral_curve``
   (each slope's bracket from the previous one) against independent full scans
   (``neutral_depth`` at each slope).
3. Against time stepping: the 2-D solver on a periodic domain of one wavelength
   (k = 0.135, 38.7 deg, 1.01 h_stop, mu0 = 0.5), seeded with the eigenmode, for the
   time over which its growth rate is measured (t = 20..60), against one ``dispersion``
   call at that k.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import scipy.linalg as sla

from pft_fem import Material, dispersion, h_stop
from pft_fem.dispersion import LinearizedFlow, neutral_curve, neutral_depth


def best(f, repeat):
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def sigma_of_k(repeat):
    m, S = Material(), 0.633
    h = 1.01 * h_stop(S, m)
    ks = np.geomspace(1e-3, 2.0, 50)
    t_fast, d = best(lambda: dispersion(h, S, m, ks), repeat)
    lin = LinearizedFlow(d.profile)
    M = lin.M

    def dense():
        out = []
        for k in ks:
            A = lin.matrix(k)
            w = sla.eig(-A, M, right=False)
            w = w[np.isfinite(w)]
            out.append(w[np.argmax(w.real)])
        return np.array(out)

    t_dense, lead = best(dense, repeat)
    err = np.max(np.abs(lead - (d.growth_rate - 1j * d.phase_speed * ks)))
    print(f"1. sigma(k), 50 k, {lin.N + 1} unknowns: dispersion() {t_fast:.3f} s (with the "
          f"base state), dense generalized eig {t_dense:.3f} s: ratio {t_dense / t_fast:.1f}x; "
          f"leading eigenvalues agree to {err:.1e}")


def neutral(repeat):
    m = Material(mu0=0.5)
    slopes = np.tan(np.radians(np.linspace(31.5, 42.0, 15)))
    t_cont, pts = best(lambda: neutral_curve(slopes, m), repeat)
    t_full, full = best(lambda: [neutral_depth(s, m) for s in slopes], 1)
    diff = max(abs(a.h_neutral / b.h_neutral - 1) for a, b in zip(pts, full, strict=True)
               if math.isfinite(a.h_neutral))
    print(f"2. neutral curve, 15 slopes: continued {t_cont:.1f} s, independent scans "
          f"{t_full:.1f} s: ratio {t_full / t_cont:.2f}x; thresholds agree to {diff:.1e}")


def versus_time_stepping():
    from pft_fem.avalanche.stepper import TimeStepper

    m, S, k, nz = Material(mu0=0.5), 0.8, 0.135, 24
    h0 = 1.01 * h_stop(S, m)
    t = time.perf_counter()
    d = dispersion(h0, S, m, k=[k], degree=1, n_elements=nz, vectors=True)
    t_lin = time.perf_counter() - t
    sig = d.eigenvalues[0][0]
    prob, state = d.seeded_state(60)
    ref = prob.ref
    t = time.perf_counter()
    ts = TimeStepper(prob, state, "bdf2", dt=0.01, rtol=1e-6, atol=1e-6, dt_max=0.5)
    a = []
    for T in (20.0, 60.0):
        for _ in ts.advance(T):
            pass
        a.append(abs(np.sum((ts.state.h - h0) * np.exp(-1j * k * ref.x_col))))
    t_2d = time.perf_counter() - t
    g = math.log(a[1] / a[0]) / 40.0
    print(f"3. growth rate at k = {k}: 2-D time stepping to t = 60 ({ref.N} unknowns) "
          f"{t_2d:.1f} s gives {g:.4g}; dispersion() {t_lin:.3f} s gives {sig.real:.4g}: "
          f"ratio {t_2d / t_lin:.0f}x")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sigma_of_k(args.repeat)
    neutral(args.repeat)
    versus_time_stepping()


if __name__ == "__main__":
    main()
