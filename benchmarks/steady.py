"""Benchmark of the steady solver (prints figures; not a test).

    python benchmarks/steady.py [--repeat 3]

1. Resolution: the default P2 mesh (element 0.06 l) against a 4x finer one,
   max relative difference of U_f over the Fig. 7 family.
2. Median time per profile on a continuation path (Fig. 7 depths, one slope).
3. Wall time of the whole Fig. 7 family (15 slopes x 20 depths).
4. scipy.integrate.solve_bvp on the same continuation path, each profile
   seeded by the previous one, at the tolerance that gives the same U_f
   accuracy; ratio of times in this same process.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy.integrate import quad, solve_bvp

from pft_fem import Material, laws, steady_profile
from pft_fem.fem.line import line_space
from pft_fem.steady import (
    ChuteProblem,
    default_elements,
    profiles_along,
    solve_on_branch,
    stability,
)
from pft_fem.steady.chute import flow_rule
from pft_fem.steady.thresholds import FirstIntegral

M = Material()
SLOPES = np.linspace(0.61, 0.93, 15)
DEPTHS = np.linspace(1.02, 3.0, 20)


def fem_path(slope, n=None, degree=2):
    fi = FirstIntegral(slope, M)
    hs, _ = fi.fold()
    hh = DEPTHS * hs
    n = n or default_elements(hh[-1], degree)
    prob = ChuteProblem(slope, M, degree, n)
    rb = fi.rho_bar_for_height(hh[0], "fluidized")
    _, pr = fi.profile(rb)
    first = solve_on_branch(prob, hh[0], prob.dof_values_from(lambda s: pr(s * hh[0])),
                           "fluidized", rb, fi)
    times, profs = [], [first]
    gen = profiles_along(prob, hh[1:], first, "fluidized", fi)
    while True:
        t = time.perf_counter()
        try:
            p = next(gen)
        except StopIteration:
            break
        times.append(time.perf_counter() - t)
        profs.append(p)
    return profs, times


def bvp_path(slope, tol, max_nodes=100000):
    fi = FirstIntegral(slope, M)
    hs, _ = fi.fold()
    C = math.sin(math.atan(slope)) / (M.mu0 * math.sqrt(math.cos(math.atan(slope))))
    rb = fi.rho_bar_for_height(DEPTHS[0] * hs, "fluidized")
    _, pr = fi.profile(rb)
    prev = None
    out, times = [], []
    for r in DEPTHS:
        h = r * hs
        t = time.perf_counter()
        if prev is None:
            x = np.linspace(0, h, 200)
            y0 = np.vstack([pr(x), np.gradient(pr(x), x)])
        else:
            x = prev.x * h / prev.x[-1]
            y0 = prev.y
        sol = solve_bvp(lambda z, y: np.vstack([y[1], laws.reaction(y[0], slope, M)]),
                        lambda a, b: np.array([a[0] - 1, b[1]]), x, y0, tol=tol,
                        max_nodes=max_nodes)
        hh = h

        def integrand(z, sol=sol, hh=hh):
            return laws.stress_partition(sol.sol(z)[0], M.u) * (hh - z) ** 1.5

        J = C * quad(integrand, 0, h, limit=500, epsabs=1e-14, epsrel=1e-12)[0]
        times.append(time.perf_counter() - t)
        if not sol.success:
            raise RuntimeError(f"solve_bvp failed at h = {h}: {sol.message}")
        out.append(J / h)
        prev = sol
    return np.array(out), times


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    # 1. resolution
    worst = 0.0
    for s in SLOPES:
        coarse, _ = fem_path(s)
        fi = FirstIntegral(s, M)
        n4 = 4 * coarse[0].n_elements
        fine, _ = fem_path(s, n4)
        u1 = np.array([p.mean_velocity for p in coarse])
        u4 = np.array([p.mean_velocity for p in fine])
        worst = max(worst, float(np.max(np.abs(u1 / u4 - 1))))
        del fi
    print(f"resolution: P2, element 0.06 l; max |U_f / U_f(4x finer) - 1| over the Fig. 7 family "
          f"= {worst:.2e}")

    # 2. per-profile time on a continuation path
    meds = []
    for _ in range(args.repeat):
        _, t = fem_path(0.633)
        meds.append(statistics.median(t))
    fem_ms = min(meds) * 1e3
    print(f"median time per profile on a continuation path (slope 0.633, 20 depths): "
          f"{fem_ms:.3f} ms (best of {args.repeat} paths)")

    # 3. the family
    fam = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        flow_rule(SLOPES, DEPTHS, M, keep_profiles=False)
        fam.append(time.perf_counter() - t)
    print(f"Fig. 7 family, 15 slopes x 20 depths (300 profiles, h_stop included): "
          f"{min(fam):.3f} s (best of {args.repeat}); median {statistics.median(fam):.3f} s")

    # 4. solve_bvp on the same path, same accuracy
    ref, _ = fem_path(0.633, 4 * default_elements(3.0 * FirstIntegral(0.633, M).fold()[0]))
    uref = np.array([p.mean_velocity for p in ref])
    for tol in (1e-6, 1e-7, 1e-8, 1e-9):
        u, t = bvp_path(0.633, tol)
        err = float(np.max(np.abs(u / uref - 1)))
        if err <= 1e-8:
            break
    bvp_ms = statistics.median(t) * 1e3
    print(f"solve_bvp (tol {tol:g}, U_f within {err:.1e} of the fine FEM reference): "
          f"median {bvp_ms:.2f} ms per profile")
    print(f"ratio solve_bvp / FEM per profile: {bvp_ms / fem_ms:.1f}x")

    # 5. independent calls
    points = [(s, r * FirstIntegral(s, M).fold()[0]) for s in SLOPES for r in DEPTHS]

    def cold(clear):
        t = time.perf_counter()
        for s, h in points:
            if clear:
                line_space.cache_clear()
                stability._cached_first_integral.cache_clear()
            steady_profile(h, s, M)
        return (time.perf_counter() - t) / len(points) * 1e3

    cold(False)
    warm = min(cold(False) for _ in range(args.repeat))
    clear = min(cold(True) for _ in range(args.repeat))
    print(f"independent steady_profile calls over the Fig. 7 family (300): {warm:.3f} ms per "
          f"call with the package's caches ({warm / fem_ms:.2f}x the continuation path), "
          f"{clear:.3f} ms with every cache cleared before each call ({clear / fem_ms:.2f}x)")


if __name__ == "__main__":
    main()
