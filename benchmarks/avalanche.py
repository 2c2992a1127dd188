"""Benchmark of the avalanche solver on the paper's case (prints figures; not a test).

    python benchmarks/avalanche.py [--window 20] [--no-full]

1. Paper case, 800 x 50 P1 triangles (slope 0.633, mu0 = 2, bump on the bed
   at h_stop; the time settings of cases/solitary_32deg.toml): a window of
   ``--window`` time units from t = 0 (the transient, the most expensive
   part) -- time per Newton iteration (all Newton work divided by the
   iterations), per time step, steps and wall time per simulated time unit;
   the cost of one residual, one Jacobian assembly and one LU factorization
   measured separately; peak memory (each configuration runs in its own
   process).
2. The P2 equivalent at equal accuracy: on a short domain (L = 60) the error
   of h at t = 10 against a fine P2 reference picks the coarsest P2 mesh whose
   error is at most that of P1 at the paper's cell size; that mesh is then
   timed at the paper's scale on the same window, and the ratio printed.
3. Baseline in the same run: the same window with the Newton of the first
   release (start by extrapolation, no Anderson acceleration, no front CFL
   cap, factorization not translated), and the ratio of wall times.
4. The whole paper case to t = 1000 without the stop at stationarity (a few
   minutes; ``--no-full`` skips it).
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

    from pft_fem.app.runner import load_case

    t = load_case(Path(__file__).resolve().parents[1] / "cases" / "solitary_32deg.toml")
    t = t.section("time")
    keys = ("rtol", "atol", "dt_max", "dt_min", "newton_tol", "newton_max", "jacobian_age",
            "error_norm", "anderson", "front_cfl")
    out = {k: t[k] for k in keys}
    out["newton_start"] = t["newton_start"]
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


BASELINE = {"newton_start": "extrapolation", "anderson": 0, "front_cfl": 0.0, "translate_lu": False}


def _measure(label, nx, nz, degree, t_end, overrides):
    """One configuration in its own process (so that its peak memory is its own)."""
    from pft_fem.threads import keep_freed_memory, limit_blas_threads

    limit_blas_threads()  # as `pft run` does (PFT_BLAS_THREADS, default 1)
    keep_freed_memory()  # as `pft run` does (PFT_MALLOC_TUNE, default 1)
    prob, st = setup(400.0, nx, nz, degree, 100.0)
    out = {"label": label, "unknowns": prob.ref.N + prob.ref.ncol, "t_end": t_end}
    if not overrides:
        out["kernels"] = kernels(prob, st)
    ts, wall = window(prob, st, t_end, **overrides)
    out.update(wall=wall, steps=ts.nstep, **ts.stats,
               peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    return out


def _report(r):
    its = max(r["newton_iterations"], 1)
    lines = [f"{r['label']}: {r['unknowns']} unknowns, t = 0..{r['t_end']:g}"]
    if "kernels" in r:
        tr, tj, tl, tsolve, fill = r["kernels"]
        lines.append(f"  residual {tr * 1e3:.1f} ms, Jacobian assembly {tj * 1e3:.1f} ms, LU "
                     f"{tl * 1e3:.1f} ms (fill {fill:.1f}x), back-substitution "
                     f"{tsolve * 1e3:.1f} ms")
    lines.append(f"  {r['wall']:.1f} s: {r['steps']} steps, {r['newton_iterations']} Newton "
                 f"iterations, {r['jacobians']} factorizations "
                 f"({r['translated_factorizations']} steps on a translated one), "
                 f"{r['rejected']} rejected, {r['cuts']} cuts, {r['travelling_starts']} "
                 "travelling starts")
    lines.append(f"  per Newton iteration (all work / iterations) {r['wall'] / its:.3f} s; per "
                 f"step {r['wall'] / r['steps']:.3f} s; steps per time unit "
                 f"{r['steps'] / r['t_end']:.2f}; wall per time unit "
                 f"{r['wall'] / r['t_end']:.3f} s; peak memory {r['peak_mb']:.0f} MB")
    print("\n".join(lines), flush=True)


def main():
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from pft_fem.threads import limit_blas_threads

    limit_blas_threads()
    ap = argparse.ArgumentParser()
    ap.add_argument("--window", type=float, default=20.0)
    ap.add_argument("--no-full", action="store_true", help="skip the whole paper case")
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

    win = args.window
    jobs = [("P1 800 x 50", 800, 50, 1, win, {})]
    if best:
        nx, nz = 800 // factor, max(50 // factor, 2)
        jobs.append((f"P2 {nx} x {nz}", nx, nz, 2, win, {}))
    jobs.append(("P1 800 x 50, baseline Newton (extrapolated start, no Anderson, no front "
                 "CFL cap, LU not translated)", 800, 50, 1, win, BASELINE))
    if not args.no_full:
        jobs.append(("P1 800 x 50, whole paper case (no stop at stationarity)", 800, 50, 1,
                     1000.0, {}))
    res = {}
    for job in jobs:  # a fresh process each, so that each peak memory is its own
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            res[job[0]] = r = pool.submit(_measure, *job).result()
        _report(r)
    p1 = res["P1 800 x 50"]
    if best:
        p2 = res[jobs[1][0]]
        print(f"P2 / P1 wall per time unit at equal accuracy (t = 0..{win:g}): "
              f"{p2['wall'] / p1['wall']:.2f}")
    base = res[jobs[2 if best else 1][0]]
    print(f"P1 800 x 50, t = 0..{win:g}: default / baseline wall = {p1['wall'] / base['wall']:.2f}")
    if args.no_full:
        print("whole paper case skipped (--no-full)")


if __name__ == "__main__":
    main()
