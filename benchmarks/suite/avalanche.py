"""The avalanche solver on the paper's periodic case (slope 0.633, mu0 = 2, the bump on
the bed at h_stop, 800 x 50 P1 triangles, the time settings of
cases/solitary_32deg.toml), over a window from t = 0 (the transient, the most expensive
part): 20 time units, ``--quick`` 10.

* the default solver: wall time per time unit, per step and per Newton iteration, the
  steps and Newton iterations per time unit, peak memory; the cost of one residual,
  one Jacobian assembly and one LU factorization measured apart;
* the baseline in the same run: the same window with the Newton of the first release
  (start by extrapolation, no Anderson acceleration, no front CFL cap, factorization
  not translated); the ratio of wall times;
* without ``--quick``, P2 at the accuracy of P1: on a short domain (L = 60) the error of
  h at t = 10 against a fine P2 reference picks the coarsest P2 mesh whose error is at
  most P1's at the paper's cell size; that mesh is timed on the same window.

Each configuration runs in a fresh process of its own (so that its peak memory is its
own), one after the other.
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from benchmarks.benchlib import ROOT, accuracy, info, ratio, seconds
from pft_fem import Material
from pft_fem.app.builder import stepper_options
from pft_fem.app.runner import load_case
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, StepContext
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.nonlinear.linear import splu

NAME = "avalanche"
DESCRIPTION = "the paper's periodic case, 800 x 50 P1, a window from t = 0: costs, baseline"
FIGURES = {
    "unknowns": info("", "unknowns (rho and h)"),
    "wall_s": seconds("the window's wall time, default solver"),
    "wall_per_time_unit_s": seconds("wall time per simulated time unit"),
    "per_step_s": seconds("wall time per step"),
    "per_newton_iteration_s": seconds("wall time per Newton iteration (all work / iterations)"),
    "residual_s": seconds("one residual"),
    "jacobian_s": seconds("one Jacobian assembly"),
    "lu_s": seconds("one LU factorization (MMD on A^T + A)"),
    "lu_over_residual": ratio(0.5, "one LU / one residual"),
    "jacobian_over_residual": ratio(0.5, "one Jacobian assembly / one residual"),
    "lu_fill": accuracy(1e-3, "", "nnz(LU) / nnz(J)"),
    "steps_per_time_unit": accuracy(0.05, "1/sqrt(d/g)", "accepted steps per time unit"),
    "newton_per_step": accuracy(0.05, "", "Newton iterations per step"),
    "h_max_end": accuracy(1e-3, "d", "largest thickness at the window's end"),
    "peak_mb": info("MB", "peak resident memory of the default run's process"),
    "baseline_wall_s": seconds("the window, baseline Newton"),
    "baseline_over_default": ratio(0.3, "baseline wall / default wall (same window)"),
    "baseline_steps_per_time_unit": accuracy(0.05, "1/sqrt(d/g)", "baseline steps per time "
                                                                 "unit"),
    "p1_error_h": accuracy(0.02, "d", "full only: P1 120 x 12 on L = 60, max |h - h_ref| at "
                                      "t = 10", optional=True),
    "p2_coarsening": accuracy(1e-9, "", "full only: cells per direction P2 can drop at "
                                        "P1's error (0: none)", optional=True),
    "p2_over_p1": ratio(0.3, "full only: P2 at P1's accuracy, wall / P1 wall (window)",
                        optional=True),
}

M = Material()
SLOPE = 0.633
CASE = ROOT / "cases" / "solitary_32deg.toml"
BASELINE = {"newton_start": "extrapolation", "anderson": 0, "front_cfl": 0.0,
            "translate_lu": False}


def setup(L, nx, nz, degree, center, width=20.0, height=6.0):
    ref = structured_mesh(L, nx, nz, "tri", degree)
    prob = AvalancheProblem(ref, SLOPE, M, surface_condition="dn")  # (its reference figures)
    return prob, initial_state(prob, None, height, width, center)


def options(**overrides):
    """The ``[time]`` settings of the paper's case file, with ``overrides``."""
    opts = stepper_options(load_case(CASE))
    return opts.replace(**overrides) if overrides else opts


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
    tl, lu = timeit(lambda: splu(J))
    return {"residual_s": tr, "jacobian_s": tj, "lu_s": tl, "lu_fill": lu.nnz / J.nnz}


def window(prob, st, t_end, **overrides):
    ts = TimeStepper(prob, st, options=options(**overrides))
    t = time.perf_counter()
    for _ in ts.advance(t_end):
        pass
    return ts, time.perf_counter() - t


def measure(L, nx, nz, degree, t_end, overrides, with_kernels):
    """One configuration (run in its own process)."""
    from pft_fem.threads import keep_freed_memory, limit_blas_threads

    limit_blas_threads()
    keep_freed_memory()
    prob, st = setup(L, nx, nz, degree, 100.0)
    out = {"unknowns": prob.ref.N + prob.ref.ncol}
    if with_kernels:
        out.update(kernels(prob, st))
    ts, wall = window(prob, st, t_end, **overrides)
    out.update(wall=wall, steps=ts.nstep, newton=ts.stats["newton_iterations"],
               h_max=float(np.max(ts.state.h)),
               peak_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    return out


def in_process(*args):
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        return pool.submit(measure, *args).result()


def p2_accuracy(nx_p1=120, nz_p1=12):
    """Error of h at t = 10 on L = 60 against a fine P2 reference: P1's, and P2's on
    meshes 1-4 times coarser per direction."""
    def run_(nx, nz, deg):
        prob, st = setup(60.0, nx, nz, deg, 15.0, width=6.0, height=5.0)
        ts, _ = window(prob, st, 10.0, rtol=1e-4, atol=1e-4)
        return prob, ts.state

    pr, sr = run_(4 * nx_p1, 4 * nz_p1, 2)
    xr = pr.ref.x_col

    def err(prob, s):
        return float(np.max(np.abs(np.interp(xr, prob.ref.x_col, s.h, period=60.0) - sr.h)))

    e1 = err(*run_(nx_p1, nz_p1, 1))
    coarsest = 0
    for f in (1, 2, 3, 4):
        if err(*run_(nx_p1 // f, max(nz_p1 // f, 2), 2)) <= e1:
            coarsest = f
    return e1, coarsest


def run(quick: bool) -> dict:
    win = 10.0 if quick else 20.0
    d = in_process(400.0, 800, 50, 1, win, {}, True)
    b = in_process(400.0, 800, 50, 1, win, BASELINE, False)
    its = max(d["newton"], 1)
    out = {"unknowns": d["unknowns"], "wall_s": d["wall"], "wall_per_time_unit_s": d["wall"] / win,
           "per_step_s": d["wall"] / d["steps"], "per_newton_iteration_s": d["wall"] / its,
           "residual_s": d["residual_s"], "jacobian_s": d["jacobian_s"], "lu_s": d["lu_s"],
           "lu_over_residual": d["lu_s"] / d["residual_s"],
           "jacobian_over_residual": d["jacobian_s"] / d["residual_s"],
           "lu_fill": d["lu_fill"], "steps_per_time_unit": d["steps"] / win,
           "newton_per_step": d["newton"] / d["steps"], "h_max_end": d["h_max"],
           "peak_mb": d["peak_mb"], "baseline_wall_s": b["wall"],
           "baseline_over_default": b["wall"] / d["wall"],
           "baseline_steps_per_time_unit": b["steps"] / win}
    if not quick:
        e1, f = p2_accuracy()
        out.update(p1_error_h=e1, p2_coarsening=f)
        if f:
            p2 = in_process(400.0, 800 // f, max(50 // f, 2), 2, win, {}, False)
            out["p2_over_p1"] = p2["wall"] / d["wall"]
    return out
