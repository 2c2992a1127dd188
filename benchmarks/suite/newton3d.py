"""One Newton step of the 3-D avalanche problem (:mod:`pft_fem.avalanche.problem3d`): the
residual, the coupled Jacobian, the preconditioner's set-up and the GMRES solve, on a
bump finite across the slope (slope 0.633, the default material, a Gaussian of height 4
and half-width about 20 grains on a bed at h_stop), a BDF step of dt = 1, Q1 hexahedra
with 20 levels, periodic along the slope and a symmetry plane across it.

* the iteration count of GMRES (to 1e-8) on a plane 60 x 30 grains with columns 2 grains
  apart and 1 grain apart, and their ratio (flat under refinement in x and y: 1), for
  each preconditioner (:data:`~pft_fem.avalanche.problem3d.PRECONDITIONERS`, each
  followed by the exact solve of the thickness plane): the rows of columns along the
  slope (the default), each column alone, the rows and then the lines across the slope;
* the step's parts on the finer mesh (about 40 000 unknowns) with the default and, full
  only, on a plane 120 x 60 grains (161 040 unknowns) with the default and with each
  column alone, the same plane open in x in a frame moving at 0.9 (162 382 unknowns, the
  shipped case's configuration: the frame's terms, the outflow, the inflow plane) with
  the default, and the process's peak memory.

Each part's time from the fastest of three steps after a first one (the operators are
built once per mesh; on a shared machine one step's time varies by up to 30 %).
"""

from __future__ import annotations

import resource
import time

import numpy as np

from benchmarks.benchlib import accuracy, at_most, info, seconds
from pft_fem.avalanche.mesh3d import ReferenceMesh3D
from pft_fem.avalanche.problem import StepContext
from pft_fem.avalanche.problem3d import AvalancheProblem3D

NAME = "newton3d"
PASSES = 3  # timed steps after the first (on a shared machine one step varies by 30 %)
DESCRIPTION = "one Newton step of the 3-D problem: residual, Jacobian, preconditioner, GMRES"
PRECONDITIONERS = ("rows", "columns", "lines")
FIGURES = {
    "unknowns_coarse": info("", "unknowns, plane 60 x 30 grains, columns 2 grains apart"),
    "unknowns_fine": info("", "unknowns, the same plane, columns 1 grain apart"),
    **{f"iterations_{pc}_{m}": accuracy(0.25, "", f"GMRES iterations ({pc}, plane), {m}")
       for pc in PRECONDITIONERS for m in ("coarse", "fine")},
    **{f"iterations_{pc}_fine_over_coarse": accuracy(0.25, "", f"their ratio, {pc} (flat: 1)")
       for pc in PRECONDITIONERS},
    "residual_fine": at_most(1e-7, "", "relative residual of the fine solve"),
    "residual_s": seconds("residual (both equations), fine"),
    "jacobian_s": seconds("coupled Jacobian, fine"),
    "preconditioner_s": seconds("preconditioner set-up (LU of the rows and the plane), fine"),
    "gmres_s": seconds("GMRES solve, fine"),
    "newton_step_s": seconds("their sum, fine"),
    "unknowns_161k": info("", "full only: unknowns, plane 120 x 60 grains",
                          optional=True),
    "iterations_161k": accuracy(0.25, "", "full only: GMRES iterations, 120 x 60",
                                optional=True),
    "newton_step_161k_s": seconds("full only: one Newton step, 120 x 60", optional=True),
    "jacobian_161k_s": seconds("full only: the Jacobian's part of it", optional=True),
    "iterations_161k_columns": accuracy(0.25, "", "full only: GMRES iterations, 120 x 60, "
                                        "each column alone", optional=True),
    "newton_step_161k_columns_s": seconds("full only: one Newton step, 120 x 60, each "
                                          "column alone", optional=True),
    "newton_step_161k_open_s": seconds("full only: one Newton step, 120 x 60, open in x in a "
                                       "frame moving at 0.9 (as the shipped case)",
                                       optional=True),
    "jacobian_161k_open_s": seconds("full only: the Jacobian's part of it", optional=True),
    "iterations_161k_open": accuracy(0.25, "", "full only: GMRES iterations, 120 x 60, open "
                                     "in x", optional=True),
    "peak_memory_gb": info("GB", "full only: the process's peak resident memory",
                           optional=True),
}


def _setup(nx: int, ny: int, spacing: float, preconditioner: str, open_bed: bool = False):
    """The problem on ``nx x ny`` columns ``spacing`` grains apart, the bump's state and
    the step's context; ``open_bed``: open in x, in a frame moving at 0.9 (the shipped
    case's configuration: the frame's terms, the outflow and the inflow plane)."""
    Lx, Ly = nx * spacing, ny * spacing
    ref = ReferenceMesh3D(np.linspace(0.0, Lx, nx + 1), np.linspace(0.0, Ly, ny + 1),
                          np.linspace(0.0, 1.0, 21), 1, periodic_x=not open_bed,
                          y_boundary="symmetry")
    p = AvalancheProblem3D(ref, 0.633, preconditioner=preconditioner,
                           inflow_thickness=5.78 if open_bed else None)
    X, Y = ref.x_col[ref.ix], ref.y_col[ref.iy]
    h = 5.78 + 4.0 * np.exp(-((X - 0.5 * Lx) / 10.0) ** 2 - (Y / 20.0) ** 2)
    rho = 1.0 - 0.8 * np.maximum(h[ref.col] - 5.78, 0.0) / 4.0 * np.sin(np.pi * ref.s_dof / 2)
    return p, rho, h, StepContext(1.0, 1.0, 1.5, -2.0 * rho, -2.0 * h,
                                  frame=0.9 if open_bed else 0.0)


def jacobian_of(nx: int, ny: int, spacing: float, preconditioner: str = "rows"):
    """``(problem, Jacobian, residual)`` of the benchmark's state (for tests)."""
    p, rho, h, ctx = _setup(nx, ny, spacing, preconditioner)
    Q, Psi, Ihat = p.column_integrals(rho)
    F = p.fields(rho, h, ctx, Q, Psi)
    R = np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)])
    return p, p.coupled_jacobian(rho, h, F, ctx, Ihat), R


def step(nx: int, ny: int, spacing: float, preconditioner: str = "rows",
         open_bed: bool = False) -> dict:
    """One Newton step on ``nx x ny`` columns ``spacing`` grains apart: the parts' wall
    times (of the fastest of ``PASSES`` steps after a first one), the unknowns,
    iterations and residual."""
    p, rho, h, ctx = _setup(nx, ny, spacing, preconditioner, open_bed)
    times = {}
    for k in range(1 + PASSES):  # the first pass builds the operators; then the fastest
        parts = {}
        t = time.perf_counter()
        Q, Psi, Ihat = p.column_integrals(rho)
        F = p.fields(rho, h, ctx, Q, Psi)
        R = np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)])
        parts["residual_s"] = time.perf_counter() - t
        t = time.perf_counter()
        J = p.coupled_jacobian(rho, h, F, ctx, Ihat)
        parts["jacobian_s"] = time.perf_counter() - t
        t = time.perf_counter()
        solver = p.factorizer()(J)
        parts["preconditioner_s"] = time.perf_counter() - t
        t = time.perf_counter()
        x = solver.solve(R)
        parts["gmres_s"] = time.perf_counter() - t
        parts["newton_step_s"] = sum(parts.values())
        if k and (not times or parts["newton_step_s"] < times["newton_step_s"]):
            times = parts
    res = float(np.linalg.norm(R - J @ x) / np.linalg.norm(R))
    return {**times, "unknowns": R.size, "iterations": solver.iterations[-1], "residual": res}


def run(quick: bool) -> dict:
    out = {}
    for pc in PRECONDITIONERS:
        coarse, fine = step(30, 15, 2.0, pc), step(60, 30, 1.0, pc)
        out.update({f"iterations_{pc}_coarse": coarse["iterations"],
                    f"iterations_{pc}_fine": fine["iterations"],
                    f"iterations_{pc}_fine_over_coarse": (fine["iterations"]
                                                          / coarse["iterations"])})
        if pc == "rows":
            out.update(unknowns_coarse=coarse["unknowns"], unknowns_fine=fine["unknowns"],
                       residual_fine=fine["residual"],
                       **{k: fine[k] for k in ("residual_s", "jacobian_s", "preconditioner_s",
                                               "gmres_s", "newton_step_s")})
    if not quick:
        big, cols = step(120, 60, 1.0), step(120, 60, 1.0, "columns")
        opened = step(120, 60, 1.0, open_bed=True)
        out.update(newton_step_161k_open_s=opened["newton_step_s"],
                   jacobian_161k_open_s=opened["jacobian_s"],
                   iterations_161k_open=opened["iterations"])
        out.update(unknowns_161k=big["unknowns"], iterations_161k=big["iterations"],
                   newton_step_161k_s=big["newton_step_s"], jacobian_161k_s=big["jacobian_s"],
                   iterations_161k_columns=cols["iterations"],
                   newton_step_161k_columns_s=cols["newton_step_s"],
                   peak_memory_gb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6)
    return out
