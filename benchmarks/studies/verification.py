"""Print the measured verification figures (the tests assert on the same numbers).

    python benchmarks/studies/verification.py

Steady: L2 rates of the manufactured solution (P1, P2), h_stop by quadrature vs
the FEM fold, the log-divergence coefficient at delta_stop, the trivial
state's eigenvalue crossing at h_start, the profile against solve_bvp.
Avalanche: spatial rates of the moving-domain manufactured solution
(triangles, quadrilaterals; P1, P2), the time orders of both schemes (MMS and
the coupled model), the uniform-layer comparison with 1-D, mass conservation.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))


def steady():
    from scipy.optimize import brentq
    from test_steady import _bvp_profile

    from pft_fem import FirstIntegral, Material, delta_stop, h_start, laws, steady_profile
    from pft_fem.params import Scales
    from pft_fem.steady import ChuteProblem
    from pft_fem.steady.chute import h_stop

    m = Material()
    a, h, slope, lam = 0.6, 5.0, 0.7, 1.3
    k = math.pi / (2 * h)

    def exact(z):
        return 1 - a * np.sin(k * z)

    def source(z, h_):
        return laws.reaction(exact(z), slope, m) - lam**2 * a * k * k * np.sin(k * z)

    for deg in (1, 2):
        errs, sizes = [], []
        for n in (8, 16, 32, 64):
            p = ChuteProblem(slope, m, deg, n, Scales(lam), source=source, intorder=8)
            r = p.solve(h, exact(p.s * h) + 0.05 * p.s * (1 - p.s))
            e2 = np.sum((p.asm.values(r.x) - exact(p.s_q * h)) ** 2 * p.asm.dx) * h
            errs.append(math.sqrt(e2))
            sizes.append(h / n)
        print(f"steady MMS, P{deg}: L2 errors {', '.join(f'{e:.2e}' for e in errs)}; fitted "
              f"rate {np.polyfit(np.log(sizes), np.log(errs), 1)[0]:.3f}")
    slopes = np.array([0.61, 0.633, 0.7, 0.8, 0.93])
    hq = h_stop(slopes, m)
    hc = h_stop(slopes, m, method="continuation", n_elements=400)
    print(f"h_stop quadrature vs FEM fold (P2, 400 elements): max relative difference "
          f"{np.max(np.abs(hc - hq) / hq):.2e} over slopes {slopes.tolist()}")
    ds = delta_stop(m)
    r1, r2 = laws.roots(ds, m)
    eps = np.array([1e-12, 1e-11, 1e-10, 1e-9])
    hs = np.array([FirstIntegral(ds + e, m).fold()[0] for e in eps])
    c = -np.polyfit(np.log(eps), hs, 1)[0]
    print(f"h_stop ~ -c ln(delta - delta_stop): fitted c = {c:.5f}, "
          f"derived 1/(sqrt(2)(1 - rho_2)) = {1 / (math.sqrt(2) * (1 - r2)):.5f}")
    for deg in (1, 2):
        prob = ChuteProblem(0.8, m, degree=deg, n_elements=200)
        one = np.ones(prob.N)
        h0 = brentq(lambda hh, p=prob, o=one: p.eigenvalues(o, hh)[0], 2.0, 4.0, xtol=1e-13)
        print(f"trivial-state eigenvalue zero (P{deg}, 200 el.) at h = {h0:.10f}; Eq. 22 "
              f"h_start = {h_start(0.8, m):.10f} (rel. {abs(h0 / h_start(0.8, m) - 1):.1e})")
    for s, ratio in ((0.633, 1.5), (0.7, 2.5), (0.9, 1.2)):
        hh = ratio * h_stop(s, m)
        p = steady_profile(hh, s, m, n_elements=400)
        sol = _bvp_profile(hh, s, guess=lambda z, p=p: p.rho_at(z))
        z = np.linspace(0, hh, 57)
        print(f"profile vs solve_bvp (slope {s}, h = {ratio} h_stop): max |rho diff| "
              f"{np.max(np.abs(sol.sol(z)[0] - p.rho_at(z))):.1e}")


def avalanche():
    import test_avalanche as ta
    import test_avalanche_mms as tm

    for kind in ("tri", "quad"):
        for deg in (1, 2):
            errs = [tm._solve(2 * n, n, kind, deg, dt=0.0025 if deg == 2 else 0.01)[0]
                    for n in (4, 8, 16)]
            rate = np.polyfit(np.log([1 / 4, 1 / 8, 1 / 16]), np.log(errs), 1)[0]
            print(f"moving-domain MMS, {kind} P{deg}: L2 errors "
                  f"{', '.join(f'{e:.2e}' for e in errs)}; fitted rate {rate:.3f}")
    for scheme in ("backward_euler", "bdf2"):
        dts = [0.1, 0.05, 0.025, 0.0125]
        runs = [tm._solve(8, 4, "tri", 2, scheme, dt=dt, t_end=0.5, sol=tm.FAST)[1] for dt in dts]
        prob = runs[0][0]
        diffs = []
        for (_, a), (_, b) in zip(runs[:-1], runs[1:], strict=True):
            d = prob.asm.values(a.rho - b.rho) ** 2 * prob.asm.values(prob.to_dofs(a.h))
            diffs.append(math.sqrt(float(np.sum(d * prob.asm.dx))))
        print(f"time order, MMS, {scheme}: {np.polyfit(np.log(dts[:-1]), np.log(diffs), 1)[0]:.3f}")
    from pft_fem import Material
    from pft_fem.avalanche.stepper import TimeStepper
    from pft_fem.steady.chute import h_stop

    hs = h_stop(0.633, Material())
    for scheme in ("backward_euler", "bdf2"):
        prob, st = ta._bump_problem(L=20.0, nx=20, nz=8, height=1.0, width=4.0, center=10.0,
                                    h_bed=2.0 * hs)
        dts = [0.04, 0.02, 0.01, 0.005]
        res = []
        for dt in dts:
            ts = TimeStepper(prob, st, scheme, dt=dt, adaptive=False, newton_tol=1e-12,
                             newton_max=40)
            for _ in ts.advance(1.0):
                pass
            res.append(ts.state)
        dh = [np.max(np.abs(a.h - b.h)) for a, b in zip(res[:-1], res[1:], strict=True)]
        print(f"time order, coupled model, {scheme}: "
              f"{np.polyfit(np.log(dts[:-1]), np.log(dh), 1)[0]:.3f} (in h)")


if __name__ == "__main__":
    steady()
    avalanche()
