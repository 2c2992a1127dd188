"""The linear solve a 3-D layer needs: GMRES preconditioned by the exact solve of each
column (:func:`pft_fem.nonlinear.krylov.krylov`) against the sparse LU, on a
convection-diffusion-reaction operator of the size and shape of a 3-D time step.

The operator: ``u v / dt + c du/dx v + grad u . grad v + 0.1 u v`` with Q1 hexahedra
on a layer 10 grains deep with 20 levels (0.5 grain apart) on a plane 60 x 30 grains
(dt = 1, c = 1: the 2-D stepper's regime).  GMRES to a relative residual 1e-8 from a
random right-hand side (seeded).

* the iteration count with columns 2 grains apart (30 x 15 columns, 10 416 unknowns)
  and 1 grain apart (60 x 30, 39 711 unknowns), and their ratio: flat under this
  refinement in x and y (it grows once the columns come closer than about twice the
  levels' spacing: block Jacobi leaves the horizontal coupling to GMRES);
* the LU (SuperLU, COLAMD) on the 30 x 15 mesh against the preconditioner's set-up and
  GMRES on the same operator (ratio), and the fill of each;
* full only: GMRES on a plane 120 x 60 grains, 1 grain apart (155 001 unknowns), and
  the LU on the 60 x 30 mesh (its fill and time grow with the cross-section).
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks.benchlib import accuracy, at_most, info, ratio, seconds
from pft_fem.nonlinear.krylov import krylov
from pft_fem.nonlinear.linear import splu

NAME = "linear_solvers"
DESCRIPTION = "GMRES with column-block preconditioning against the sparse LU, 3-D Q1 operator"
RTOL = 1e-8
FIGURES = {
    "unknowns_coarse": info("", "unknowns of the 30 x 15 x 20 mesh (columns 2 grains apart)"),
    "unknowns_fine": info("", "unknowns of the 60 x 30 x 20 mesh (1 grain apart)"),
    "iterations_coarse": accuracy(0.2, "", "GMRES iterations, 30 x 15 columns"),
    "iterations_fine": accuracy(0.2, "", "GMRES iterations, 60 x 30 columns (same plane)"),
    "iterations_fine_over_coarse": accuracy(0.2, "", "their ratio (flat: 1)"),
    "residual_fine": at_most(10 * RTOL, "", "relative residual |b - A x| / |b|, 60 x 30"),
    "lu_over_gmres": ratio(0.5, "LU (factorization + solve) / (block set-up + GMRES), "
                                "30 x 15 columns"),
    "lu_fill_over_blocks": accuracy(0.05, "", "fill of the LU / fill of the column blocks, "
                                              "30 x 15 columns"),
    "gmres_fine_s": seconds("block set-up + GMRES, 60 x 30 columns"),
    "assembly_fine_s": seconds("scikit-fem assembly of the operator, 60 x 30 columns"),
    "iterations_155k": accuracy(0.2, "", "full only: GMRES iterations, 120 x 60 columns "
                                         "(155 001 unknowns)", optional=True),
    "gmres_155k_s": seconds("full only: block set-up + GMRES, 120 x 60 columns",
                            optional=True),
    "lu_fine_s": seconds("full only: the LU, 60 x 30 columns", optional=True),
    "lu_fill_fine": info("", "full only: fill of that LU", optional=True),
}


def operator(nx: int, ny: int, nz: int = 20, depth: float = 10.0, spacing: float = 1.0):
    """The operator's matrix on ``nx x ny`` columns ``spacing`` grains apart and ``nz``
    levels over ``depth`` grains, each unknown's column, and the assembly time."""
    import skfem as fem
    from skfem.helpers import dot, grad

    mesh = fem.MeshHex.init_tensor(np.linspace(0.0, nx * spacing, nx + 1),
                                   np.linspace(0.0, ny * spacing, ny + 1),
                                   np.linspace(0.0, depth, nz + 1))
    basis = fem.Basis(mesh, fem.ElementHex1())

    @fem.BilinearForm
    def form(u, v, w):
        return u * v + u.grad[0] * v + dot(grad(u), grad(v)) + 0.1 * u * v

    t = time.perf_counter()
    A = form.assemble(basis).tocsr()
    assembly = time.perf_counter() - t
    ix = np.rint(mesh.p[0] / spacing).astype(np.int64)
    iy = np.rint(mesh.p[1] / spacing).astype(np.int64)
    return A, ix * (ny + 1) + iy, assembly


def gmres(A, columns, rhs):
    t = time.perf_counter()
    solver = krylov(columns, rtol=RTOL)(A)
    x = solver.solve(rhs)
    wall = time.perf_counter() - t
    res = float(np.linalg.norm(rhs - A @ x) / np.linalg.norm(rhs))
    return solver, wall, res


def lu(A, rhs):
    t = time.perf_counter()
    f = splu(A, "COLAMD")
    f.solve(rhs)
    return f, time.perf_counter() - t


def run(quick: bool) -> dict:
    rng = np.random.default_rng(0)
    out = {}
    A, cols, _ = operator(30, 15, spacing=2.0)
    b = rng.standard_normal(A.shape[0])
    coarse, t_gm, _ = gmres(A, cols, b)
    f, t_lu = lu(A, b)
    out.update(unknowns_coarse=A.shape[0], iterations_coarse=coarse.iterations[0],
               lu_over_gmres=t_lu / t_gm, lu_fill_over_blocks=f.nnz / coarse.nnz)
    A, cols, t_as = operator(60, 30)
    b = rng.standard_normal(A.shape[0])
    fine, t_gm, res = gmres(A, cols, b)
    out.update(unknowns_fine=A.shape[0], iterations_fine=fine.iterations[0],
               iterations_fine_over_coarse=fine.iterations[0] / coarse.iterations[0],
               residual_fine=res, gmres_fine_s=t_gm, assembly_fine_s=t_as)
    if not quick:
        f, t_lu = lu(A, b)
        out.update(lu_fine_s=t_lu, lu_fill_fine=f.nnz)
        A, cols, _ = operator(120, 60)
        b = rng.standard_normal(A.shape[0])
        big, t_gm, _ = gmres(A, cols, b)
        out.update(iterations_155k=big.iterations[0], gmres_155k_s=t_gm)
    return out
