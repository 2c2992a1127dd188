"""The steady solver on the Fig. 7 family (15 slopes x 20 depths, 1.02-3 h_stop).

1. Resolution: the default P2 mesh against a 4x finer one, the largest relative
   difference of U_f over the family (``--quick``: three of the 15 slopes).
2. Time per profile on a continuation path (slope 0.633, 20 depths; the median of
   each path, best of 5 paths).
3. The whole family by ``flow_rule`` (best of 3, ``--quick``: 1).
4. ``scipy.integrate.solve_bvp`` on the same path, each profile seeded by the previous
   one, at the coarsest tolerance that gives U_f within 1e-8 of a fine FEM reference:
   its time per profile (best of 3 paths) over the FEM's (a ratio in this process).
5. Independent ``steady_profile`` calls over the family, with the package's caches and
   with the cached depth space (``line_space``) cleared before each call, over the
   continuation path's time.  (The cache of first integrals has no public way to be
   cleared, so it stays warm in both.)
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np
from scipy.integrate import quad, solve_bvp

from benchmarks.benchlib import accuracy, info, ratio, seconds
from pft_fem import Material, laws, steady_profile
from pft_fem.fem.line import line_space
from pft_fem.steady import ChuteProblem, default_elements, profiles_along, solve_on_branch
from pft_fem.steady.chute import flow_rule
from pft_fem.steady.thresholds import FirstIntegral

NAME = "steady"
DESCRIPTION = "steady profiles: resolution, time per profile, the Fig. 7 family, vs solve_bvp"
FIGURES = {
    "uf_rel_diff_4x_finer": accuracy(0.1, "", "max |U_f / U_f(4x finer mesh) - 1| over the "
                                              "family (the default mesh's error)"),
    "profile_s": seconds("median time per profile on a continuation path (best path)"),
    "family_s": seconds("the Fig. 7 family by flow_rule, 300 profiles (best run)"),
    "bvp_tol": info("", "solve_bvp tolerance reaching U_f within 1e-8 of the fine FEM"),
    "bvp_uf_rel_diff": info("", "solve_bvp's max |U_f / U_f(fine FEM) - 1| at that tolerance"),
    "bvp_over_fem": ratio(0.5, "solve_bvp time per profile / the FEM continuation path's"),
    "warm_calls_over_path": ratio(0.5, "independent steady_profile calls (package caches) / "
                                        "the continuation path, per profile"),
    "cold_calls_over_path": ratio(0.5, "independent calls with the depth space's cache "
                                        "(line_space) cleared before each / the "
                                        "continuation path, per profile"),
}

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

        def integrand(z, sol=sol, hh=h):
            return laws.stress_partition(sol.sol(z)[0], M.u) * (hh - z) ** 1.5

        J = C * quad(integrand, 0, h, limit=500, epsabs=1e-14, epsrel=1e-12)[0]
        times.append(time.perf_counter() - t)
        if not sol.success:
            raise RuntimeError(f"solve_bvp failed at h = {h}: {sol.message}")
        out.append(J / h)
        prev = sol
    return np.array(out), times


def resolution(slopes) -> float:
    worst = 0.0
    for s in slopes:
        coarse, _ = fem_path(s)
        fine, _ = fem_path(s, 4 * coarse[0].n_elements)
        u1 = np.array([p.mean_velocity for p in coarse])
        u4 = np.array([p.mean_velocity for p in fine])
        worst = max(worst, float(np.max(np.abs(u1 / u4 - 1))))
    return worst


def independent_calls(repeat, path_s) -> tuple[float, float]:
    points = [(s, r * FirstIntegral(s, M).fold()[0]) for s in SLOPES for r in DEPTHS]

    def calls(clear):
        t = time.perf_counter()
        for s, h in points:
            if clear:
                line_space.cache_clear()
            steady_profile(h, s, M)
        return (time.perf_counter() - t) / len(points)

    calls(False)
    warm = min(calls(False) for _ in range(repeat))
    cold = min(calls(True) for _ in range(repeat))
    return warm / path_s, cold / path_s


def run(quick: bool) -> dict:
    repeat = 1 if quick else 3
    out = {"uf_rel_diff_4x_finer": resolution(SLOPES[::7] if quick else SLOPES)}
    fem_s = min(statistics.median(fem_path(0.633)[1]) for _ in range(5))  # cheap: always 5
    out["profile_s"] = fem_s
    fam = []
    for _ in range(repeat):
        t = time.perf_counter()
        flow_rule(SLOPES, DEPTHS, M, keep_profiles=False)
        fam.append(time.perf_counter() - t)
    out["family_s"] = min(fam)
    ref, _ = fem_path(0.633, 4 * default_elements(3.0 * FirstIntegral(0.633, M).fold()[0]))
    uref = np.array([p.mean_velocity for p in ref])
    for tol in (1e-6, 1e-7, 1e-8, 1e-9):
        u, t = bvp_path(0.633, tol)
        err = float(np.max(np.abs(u / uref - 1)))
        if err <= 1e-8:
            break
    bvp_s = min([statistics.median(t)] + [statistics.median(bvp_path(0.633, tol)[1])
                                          for _ in range(2)])  # best of 3 paths
    out.update(bvp_tol=tol, bvp_uf_rel_diff=err, bvp_over_fem=bvp_s / fem_s)
    out["warm_calls_over_path"], out["cold_calls_over_path"] = independent_calls(repeat, fem_s)
    return out
