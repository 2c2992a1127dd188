"""The transverse stability of the paper's 32.3 deg wave (cases/transverse_32deg.toml:
mu0 = 2, excess mass 130, the shipped mesh, 0.5 / 2 grains at the front / far from it,
50 levels, from cases/waves/travelling_wave_32deg_M130.npz):

* sigma(k) at 30 wavenumbers in [0, 1] (10 eigenvalues nearest the shift at each, one
  factorization per k with the same ordering): its time (the target: 30 s at most) and
  its ratio to one 2-D spectrum (k = 0) computed the same way in this process;
* the bending coefficient D_b (the null vectors of the 2-D Jacobian), the bending
  branch at k = 0.1 against its long-wave law -D_b k^2, and at k = 0.3 (interpolated on
  the 30-k curve) (accuracy figures);
* the operator's assembly time (J2 beside the 2-D Jacobian).
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.benchlib import ROOT, accuracy, info, ratio, seconds
from benchmarks.suite.travelling_wave import case_problem, load_start
from pft_fem.travelling.transverse import (
    bending_coefficient,
    transverse_operator,
    transverse_spectrum,
)
from pft_fem.travelling.wave import TravellingWaveProblem, transfer

NAME = "transverse"
DESCRIPTION = "sigma(k) of the 32.3 deg wave at 30 wavenumbers; bending coefficient"
CASE = ROOT / "cases" / "transverse_32deg.toml"
START = ROOT / "cases" / "waves" / "travelling_wave_32deg_M130.npz"
FIGURES = {
    "unknowns": info("", "unknowns of the transverse eigenproblem"),
    "wavenumbers": info("", "wavenumbers of the sigma(k) curve"),
    "sigma_k_s": seconds("sigma(k) at 30 wavenumbers (the target: 30 s at most)"),
    "spectrum_2d_s": seconds("one spectrum at k = 0 (the 2-D one)"),
    "sigma_k_over_2d": ratio(0.35, "sigma(k) at 30 k / one 2-D spectrum"),
    "operator_s": seconds("assembly of J0, J2 and M"),
    "bending_coefficient": accuracy(1e-6, "d^2 sqrt(g/d)", "D_b from the null vectors"),
    "bending_rate_k01": accuracy(1e-6, "sqrt(g/d)", "bending branch at k = 0.1"),
    "bending_over_law_k01": accuracy(1e-6, "", "that rate / (-D_b k^2)"),
    "bending_rate_k03": accuracy(1e-4, "sqrt(g/d)", "bending branch at k = 0.3 (of the "
                                                    "30-k curve, followed from k = 0)"),
}


def run(quick: bool) -> dict:
    case, prob = case_problem(CASE)
    rho, h, c, hb, xc, sl = load_start(START)
    rho, h = transfer(rho, h, xc, sl, prob.ref)
    mass = float(prob.ref.column_weights() @ (h - hb))
    twp = TravellingWaveProblem(prob, 0.85 * prob.ref.L, 0.1, "excess_mass", mass)
    w = twp.solve(twp.start_from(rho, h, c, hb))
    t = time.perf_counter()
    op = transverse_operator(twp, w)
    t_op = time.perf_counter() - t
    Db = bending_coefficient(op)
    t = time.perf_counter()
    transverse_spectrum(twp, w, [0.0], n=10)
    t_2d = time.perf_counter() - t
    ks = np.linspace(0.0, 1.0, 30)
    t = time.perf_counter()
    ts = transverse_spectrum(twp, w, ks, n=10)
    t_k = time.perf_counter() - t
    one = transverse_spectrum(twp, w, [0.1], n=10)
    rate = float(one.bending_rate[1])
    return {"unknowns": op.J0.shape[0], "wavenumbers": len(ks), "sigma_k_s": t_k,
            "spectrum_2d_s": t_2d, "sigma_k_over_2d": t_k / t_2d, "operator_s": t_op,
            "bending_coefficient": Db, "bending_rate_k01": rate,
            "bending_over_law_k01": rate / (-Db * 0.01),
            "bending_rate_k03": float(np.interp(0.3, ts.k, ts.bending_rate))}
