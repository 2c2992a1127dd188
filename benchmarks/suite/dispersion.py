"""The dispersion analysis of uniform flow (``pft_fem.dispersion``).

1. sigma(k) at 50 wavenumbers for one base state (32.3 deg, 1.01 h_stop, mu0 = 2):
   ``dispersion`` (the reduced standard eigenproblem) against the dense generalized
   eigensolver (scipy.linalg.eig(-A(k), M), infinite eigenvalues dropped) on the same
   matrices: the leading eigenvalues agree to round-off; the ratio of times.
2. The neutral curve over 15 slopes (31.5-42 deg, mu0 = 0.5): ``neutral_curve`` (each
   slope's bracket from the previous one) against independent ``neutral_depth`` scans.
3. Without ``--quick``, against time stepping: the 2-D solver on a periodic domain of
   one wavelength (k = 0.135, 38.7 deg, 1.01 h_stop, mu0 = 0.5) seeded with the
   eigenmode, its growth rate over t = 20-60, against one ``dispersion`` call.

Times are the best of 5 for sigma(k), of 3 (``--quick``: 1) for the neutral curve.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg as sla

from benchmarks.benchlib import accuracy, at_most, ratio, seconds
from pft_fem import Material, dispersion, h_stop
from pft_fem.dispersion import LinearizedFlow, neutral_curve, neutral_depth

NAME = "dispersion"
DESCRIPTION = "sigma(k) against a dense eigensolve, the neutral curve, against time stepping"
FIGURES = {
    "sigma_s": seconds("dispersion() at 50 k, base state included"),
    "dense_over_dispersion": ratio(0.5, "dense generalized eig / dispersion(), 50 k"),
    "leading_eigenvalue_diff": at_most(1e-8, "", "max |sigma_dense - sigma| of the leading "
                                                 "eigenvalue over the 50 k"),
    "max_growth_rate": accuracy(1e-6, "sqrt(g/d)", "largest growth rate over the 50 k"),
    "neutral_s": seconds("neutral_curve over 15 slopes"),
    "scans_over_continued": ratio(0.5, "independent neutral_depth scans / neutral_curve"),
    "neutral_rel_diff": at_most(1e-4, "", "max relative difference of the thresholds"),
    "h_neutral_first": accuracy(1e-6, "d", "neutral depth at 31.5 deg, mu0 = 0.5"),
    "growth_rate_linear": accuracy(1e-6, "sqrt(g/d)", "full only: dispersion() at k = 0.135",
                                   optional=True),
    "growth_rate_2d": accuracy(0.02, "sqrt(g/d)", "full only: 2-D time stepping's growth "
                                                  "rate, t = 20-60", optional=True),
    "time_stepping_over_dispersion": ratio(0.35, "full only: 2-D run / dispersion() at that k",
                                           optional=True),
}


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

    def dense():
        out = []
        for k in ks:
            w = sla.eig(-lin.matrix(k), lin.M, right=False)
            w = w[np.isfinite(w)]
            out.append(w[np.argmax(w.real)])
        return np.array(out)

    t_dense, lead = best(dense, repeat)
    err = np.max(np.abs(lead - (d.growth_rate - 1j * d.phase_speed * ks)))
    return {"sigma_s": t_fast, "dense_over_dispersion": t_dense / t_fast,
            "leading_eigenvalue_diff": float(err),
            "max_growth_rate": float(np.max(d.growth_rate))}


def neutral(repeat):
    m = Material(mu0=0.5)
    slopes = np.tan(np.radians(np.linspace(31.5, 42.0, 15)))
    t_cont, pts = best(lambda: neutral_curve(slopes, m), repeat)
    t_full, full = best(lambda: [neutral_depth(s, m) for s in slopes], 1)
    diff = max(abs(a.h_neutral / b.h_neutral - 1) for a, b in zip(pts, full, strict=True)
               if math.isfinite(a.h_neutral))
    return {"neutral_s": t_cont, "scans_over_continued": t_full / t_cont,
            "neutral_rel_diff": float(diff), "h_neutral_first": float(pts[0].h_neutral)}


def versus_time_stepping():
    from pft_fem.avalanche.stepper import TimeStepper

    m, S, k, nz = Material(mu0=0.5), 0.8, 0.135, 24
    h0 = 1.01 * h_stop(S, m)
    t = time.perf_counter()
    d = dispersion(h0, S, m, k=[k], degree=1, n_elements=nz, vectors=True)
    t_lin = time.perf_counter() - t
    sig = d.eigenvalues[0][0]
    prob, state = d.seeded_state(60)
    t = time.perf_counter()
    ts = TimeStepper(prob, state, "bdf2", dt=0.01, rtol=1e-6, atol=1e-6, dt_max=0.5)
    a = []
    for T in (20.0, 60.0):
        for _ in ts.advance(T):
            pass
        a.append(abs(np.sum((ts.state.h - h0) * np.exp(-1j * k * prob.ref.x_col))))
    t_2d = time.perf_counter() - t
    return {"growth_rate_linear": float(sig.real), "growth_rate_2d": math.log(a[1] / a[0]) / 40,
            "time_stepping_over_dispersion": t_2d / t_lin}


def run(quick: bool) -> dict:
    out = {**sigma_of_k(5), **neutral(1 if quick else 3)}  # sigma(k) is cheap: always 5
    if not quick:
        out.update(versus_time_stepping())
    return out
