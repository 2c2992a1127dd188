"""Benchmark of the avalanche solver on the paper's case (prints figures; not a test).

    python benchmarks/avalanche.py [--window 20] [--full]

1. Paper case, 800 x 50 P1 triangles (slope 0.633, mu0 = 2, bump on the bed
   at h_stop; the time settings of cases/solitary_32deg.toml): a window of
   ``--window`` time units from t = 0 (the transient, the most expensive
   part) -- time per Newton iteration (all Newton work divided by the
   iterations), per time step, steps and wall time per simulated time unit;
   the cost of one residual, one Jacobian assembly and one LU factorization
   measured separately; peak memory.
2. The P2 equivalent at equal accuracy: on a short domain (L = 60) the error
   of h at t = 10 against a fine P2 reference picks the coarsest P2 mesh whose
   error is at most that of P1 at the paper's cell size; that mesh is then
   timed at the paper's scale the same way, and the ratio printed.
3. Baseline in the same process: the same window with the Newton start by
   extrapolation only and no Anderson acceleration (the solver before both),
   and the ratio of wall times.
4. ``--full`` runs the whole paper case to t = 1000 (a few minutes; no
   stop at stationarity) and prints its wall time; without it the whole-case
   time is extrapolated from the window and labelled as such.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from pft_fem import Material
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, StepContext
from pft_fem.avalanche.stepper import TimeStepper

M = Material()
SLOPE = 0.633


def setup(L, nx, nz, degree, center, width=20.0, height=6.0):
    ref = structured_mesh(L, nx, nz, "tri", degree)
    prob = AvalancheProblem(ref, SLOPE, M)
    return prob, initial_state(prob, None, height, width, center)


def kernels(prob, st, repeat=5):
    ctx = StepContext(0.1, 0.1, 1.0, -st.rho, -st.h)
    Q, Psi, Ih = prob.column_integrals(st.rho)

    def residual():
        F = prob.fields(st.rho, st.h, ctx, Q, Psi)
        prob.rho_residual(st.rho, F, ctx)
        prob.h_residual(st.h, ctx, Ih)

    def timeit(f):
        f()
        t = time.perf_counter()
        for _ in range(repeat):
            out = f()
        return (time.perf_counter() - t) / repeat, out

    tr, _ = timeit(residual)
    F = prob.fields(st.rho, st.h, ctx, Q, Psi)
    tj, J = timeit(lambda: prob.coupled_jacobian(st.rho, st.h, F, ctx, Ih))
    import scipy.sparse.linalg as spla

    tl, lu = timeit(lambda: spla.splu(J.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                      diag_pivot_thresh=0.1, options={"SymmetricMode": True}))
    b = np.ones(J.shape[0])
    ts, _ = timeit(lambda: lu.solve(b))
    return tr, tj, tl, ts, lu.nnz / J.nnz


def case_time_settings():
    """The ``[time]`` settings of the paper's case file (tolerances, dt_max, Newton)."""
    from pathlib import Path

    from pft_fem.cases import load_case

    t = load_case(Path(__file__).resolve().parents[1] / "cases" / "solitary_32deg.toml")
    t = t.section("time")
    keys = ("rtol", "atol", "dt_max", "dt_min", "newton_tol", "newton_max", "jacobian_age",
            "error_norm", "anderson", "front_cfl")
    out = {k: t[k] for k in keys}
    out["start"] = t["newton_start"]
    return t["scheme"], t["dt"], out


def window(prob, st, t_end, **kw):
    scheme, dt, settings = case_time_settings()
    ts = TimeStepper(prob, st, scheme, dt=dt, **{**settings, **kw})
    t = time.perf_counter()
    for _ in ts.advance(t_end):
        pass
    wall = time.perf_counter() - t
    return ts, wall


def accuracy(nx_p1=120, nz_p1=12):
    """Error of h at t = 10 on L = 60 against a fine P2 reference."""
    def run(nx, nz, deg):
        prob, st = setup(60.0, nx, nz, deg, 15.0, width=6.0, height=5.0)
        ts, _ = window(prob, st, 10.0, rtol=1e-4, atol=1e-4)
        return prob, ts.state

    pr, sr = run(4 * nx_p1, 4 * nz_p1, 2)
    xr = pr.ref.x_col

    def err(prob, s):
        return float(np.max(np.abs(np.interp(xr, prob.ref.x_col, s.h, period=60.0) - sr.h)))

    e1 = err(*run(nx_p1, nz_p1, 1))
    res = {}
    for f in (1, 2, 3, 4):
        nx, nz = nx_p1 // f, max(nz_p1 // f, 2)
        res[(nx, nz)] = err(*run(nx, nz, 2))
    return e1, res


def main():
    from pft_fem.threads import keep_freed_memory, limit_blas_threads

    limit_blas_threads()  # as `pft run` does (PFT_BLAS_THREADS, default 1)
    keep_freed_memory()  # as `pft run` does (PFT_MALLOC_TUNE, default 1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--window", type=float, default=20.0)
    ap.add_argument("--full", action="store_true")
    args = ap.parse_args()

    print("accuracy calibration (L = 60, h at t = 10 vs P2 reference at 4x resolution):")
    e1, e2 = accuracy()
    print(f"  P1 120 x 12 (the paper's cell size): max |h - h_ref| = {e1:.3e}")
    best = None
    for (nx, nz), e in sorted(e2.items()):
        print(f"  P2 {nx} x {nz}: {e:.3e}")
        if e <= e1 and (best is None or nx < best[0]):
            best = (nx, nz)
    factor = 120 // best[0] if best else None
    if best:
        print(f"  -> P2 with {factor}x fewer cells per direction has at most the P1 error")
    else:
        print("  -> no P2 mesh up to the same cells matched the P1 error (the erosion front is "
              "a discontinuity of h: its error is first order for both)")

    rows = [("P1 800 x 50", 800, 50, 1, args.window)]
    if best:
        rows.append((f"P2 {800 // factor} x {max(50 // factor, 2)}", 800 // factor,
                     max(50 // factor, 2), 2, args.window if factor > 1 else args.window / 4))
    results = {}
    for label, nx, nz, deg, win in rows:
        prob, st = setup(400.0, nx, nz, deg, 100.0)
        tr, tj, tl, tsolve, fill = kernels(prob, st)
        ts, wall = window(prob, st, win)
        s = ts.stats
        its = max(s["newton_iterations"], 1)
        results[label] = wall / win
        print(f"{label}: {prob.ref.N + prob.ref.ncol} unknowns")
        print(f"  residual {tr * 1e3:.1f} ms, Jacobian assembly {tj * 1e3:.1f} ms, "
              f"LU {tl * 1e3:.1f} ms (fill {fill:.1f}x), back-substitution {tsolve * 1e3:.1f} ms")
        print(f"  window t = 0..{win:g}: {ts.nstep} steps, {s['newton_iterations']} Newton "
              f"iterations, {s['jacobians']} Jacobians, {s['rejected']} rejected, {s['cuts']} cuts")
        print(f"  time per Newton iteration (all work / iterations) {wall / its:.3f} s; per step "
              f"{wall / ts.nstep:.3f} s; steps per time unit {ts.nstep / win:.2f}; wall "
              f"per time unit {wall / win:.2f} s")
    if len(results) == 2:
        a, b = list(results.values())
        print(f"P2 / P1 wall per time unit at equal accuracy: {b / a:.2f}")
    # baseline in the same process: the Newton of release 0.x (extrapolated start, no
    # Anderson acceleration) on the same window
    prob, st = setup(400.0, 800, 50, 1, 100.0)
    base, wb = window(prob, st, args.window, anderson=0, start="extrapolation")
    new, wn = window(prob, st, args.window)
    for label, ts, wall in (("baseline (extrapolated start, no Anderson)", base, wb),
                            ("default (auto start, Anderson 5)", new, wn)):
        s = ts.stats
        print(f"  {label}: {wall:.1f} s, {ts.nstep} steps, {s['newton_iterations']} iterations, "
              f"{s['jacobians']} Jacobians, {s['cuts']} cuts, {s['travelling_starts']} "
              "travelling starts")
    print(f"  window t = 0..{args.window:g}, P1 800 x 50: default / baseline wall = {wn / wb:.2f}")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak memory (this process): {peak:.0f} MB")
    if args.full:
        prob, st = setup(400.0, 800, 50, 1, 100.0)
        ts, wall = window(prob, st, 1000.0)
        print(f"whole paper case to t = 1000 (P1 800 x 50, no stationarity stop): {wall:.0f} s, "
              f"{ts.nstep} steps, {ts.stats['newton_iterations']} Newton iterations, "
              f"{ts.stats['cuts']} cuts")
    else:
        est = results["P1 800 x 50"] * 1000.0
        print(f"whole paper case to t = 1000, EXTRAPOLATED from the transient window: <= {est:.0f}"
              " s (the wave phase takes larger steps; run with --full to measure)")


if __name__ == "__main__":
    main()
