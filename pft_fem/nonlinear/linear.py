"""Linear solves of the Newton iterations: a kept sparse LU and bordered systems."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["KeptFactorization", "OrderedLU", "BorderedLU", "bordered_solve", "splu", "BORDERED"]


def splu(matrix, ordering: str = "MMD_AT_PLUS_A", order=None, single: bool = False):
    """SuperLU with threshold pivoting 0.1 and the column ordering measured best on
    each problem: MMD on A^T + A (symmetric mode) for the time stepper on a periodic
    domain (COLAMD and MMD on A^T A fill 15-18x where this fills 7.5x on the paper's
    avalanche); ``"COLAMD"`` for the bordered travelling-wave Jacobians with the exact
    velocity coupling (dense column blocks and a dense border: on the paper's wave mesh,
    25 482 unknowns, COLAMD factorizes in 0.85 s with fill 4.3, MMD on A^T + A in 2.97 s
    with fill 5.1).

    ``order`` (a permutation of the unknowns) factorizes ``A[order][:, order]`` with
    SuperLU's natural ordering instead (:class:`OrderedLU`): the time stepper on an open
    P1 domain passes its unknowns column by column (:meth:`ReferenceMesh.band_order`),
    which makes the Jacobian a band about three columns wide (on the open paper case, 25 480
    unknowns: 0.29 s against 0.41-1.04 s for MMD on A^T + A, whose fill grows as the
    wave develops).  ``single`` (with ``order``): the factorization in single precision
    (:class:`OrderedLU`)."""
    if order is not None:  # ``ordering`` is then SuperLU's natural one
        return OrderedLU(matrix, order, single=single)
    return spla.splu(sp.csc_matrix(matrix), permc_spec=ordering, diag_pivot_thresh=0.1,
                     options={"SymmetricMode": ordering == "MMD_AT_PLUS_A"})


class OrderedLU:
    """LU of ``A[order][:, order]`` (SuperLU, natural column ordering, threshold
    pivoting 0.1); :meth:`solve` takes and returns vectors in the original numbering.

    ``single``: factorize and solve in single precision (the solution is returned in
    double).  For a factorization kept as Newton's linearization this is enough: the
    residual stays in double, so the converged solution does not change beyond the
    Newton tolerance, and a single solve's relative error (4e-6 on the open paper
    case, 25 480 unknowns) is far below the kept Jacobian's own.  Measured there:
    factorization 196 -> 125 ms, solve 6.7 -> 5.4 ms (half the memory traffic)."""

    def __init__(self, matrix, order, single: bool = False):
        self.order = np.asarray(order)
        n = matrix.shape[0]
        if (self.order.shape != (n,) or not np.issubdtype(self.order.dtype, np.integer)
                or not np.array_equal(np.sort(self.order), np.arange(n))):
            raise ValueError(f"order must be a permutation of the {n} unknowns")
        A = sp.csr_matrix(matrix)[self.order][:, self.order].tocsc()
        self.dtype = np.float32 if single else None
        if single:
            A = A.astype(np.float32)
        self.lu = spla.splu(A, permc_spec="NATURAL", diag_pivot_thresh=0.1,
                            options={"SymmetricMode": True})
        self.shape = matrix.shape

    @property
    def nnz(self) -> int:
        return self.lu.nnz

    def solve(self, rhs):
        rhs = np.asarray(rhs)
        b = rhs[self.order]
        if self.dtype is not None:
            b = b.astype(self.dtype)
        y = self.lu.solve(b)
        x = np.empty(y.shape, dtype=rhs.dtype if self.dtype is not None else y.dtype)
        x[self.order] = y
        return x


class BorderedLU(OrderedLU):
    """LU of a bordered system ``[[J, B], [C, D]]`` whose border (the unknowns and
    equations after the first ``len(inner_order)``, e.g. a wave's speed, bed thickness,
    phase and mass conditions, an arclength row) is numbered last: ``J`` in
    ``inner_order`` (a band: :meth:`ReferenceMesh.band_order`), then the border, with
    SuperLU's natural ordering and threshold pivoting 0.1.

    A border row is dense (the mass condition weighs every column's ``h``), so threshold
    pivoting would take it as a pivot row wherever its entry beats ten times the
    diagonal, and every such swap fills the band: the border rows are scaled to
    ``border_scale`` times the smallest diagonal entry of ``J`` (an exact equilibration:
    :meth:`solve` scales the right-hand side the same way; a pivot of the band 1e4
    times smaller than that entry could still swap one in, which costs fill, not
    accuracy), then one step of iterative refinement with the unscaled matrix restores
    the accuracy the scaling costs in the border rows (none without a border: the
    spectrum's unbordered pencils).  On the Fig. 11 wave mesh (41 082 unknowns, 50
    levels, slope 0.83) the LU took 0.55 s with fill 2.2 against 1.78 s and fill 5.8 for
    COLAMD (2.7 s unscaled, fill 5.3), the refined residual 4e-10 against COLAMD's
    1e-9."""

    def __init__(self, matrix, inner_order, border_scale: float = 1e-3):
        A = sp.csr_matrix(matrix)
        n = A.shape[0]
        inner = np.asarray(inner_order)
        m = len(inner)
        if m > n or not np.array_equal(np.sort(inner), np.arange(m)):
            raise ValueError(f"inner_order must be a permutation of the first {m} of "
                             f"the {n} unknowns")
        d = np.abs(A.diagonal()[:m])
        dmin = float(d[d > 1e-8 * d.max()].min()) if d.max() > 0 else 1.0
        rmax = np.asarray(abs(A[m:]).max(axis=1).todense()).ravel()
        self.row_scale = np.ones(n)
        self.row_scale[m:] = np.where(rmax > 0, border_scale * dmin / np.where(
            rmax > 0, rmax, 1.0), 1.0)
        self.matrix = A if m < n else None  # the refinement's (only with a border)
        super().__init__(sp.diags(self.row_scale) @ A, np.concatenate([inner, np.arange(m, n)]))

    def solve(self, rhs):
        rhs = np.asarray(rhs)
        D = self.row_scale if rhs.ndim == 1 else self.row_scale[:, None]
        x = super().solve(D * rhs)
        if self.matrix is None:
            return x
        return x + super().solve(D * (rhs - self.matrix @ x))


#: the column ordering of the bordered travelling-wave systems (see :func:`splu`)
BORDERED = "COLAMD"


class KeptFactorization:
    """A sparse LU kept across Newton iterations (and time steps) and refreshed
    when the iteration it preconditions converges slower than right after the
    last refresh (contraction above ``max(refresh_contraction, 2 theta_fresh)``),
    or when its owner invalidates it.

    ``jacobian(x, aux)`` assembles the matrix to factorize.  ``conjugation``,
    if set to ``(forward, backward)``, applies the factorization in another
    frame: ``solve(r) = backward(LU^-1 forward(r))`` (the avalanche stepper uses
    it to move the LU with a travelling wave).  ``on_refresh`` is called after
    each factorization."""

    kept = True

    def __init__(self, jacobian: Callable, refresh_contraction: float = 0.3,
                 factorize: Callable = splu, on_refresh: Callable | None = None):
        self.jacobian = jacobian
        self.refresh_contraction = refresh_contraction
        self.factorize = factorize
        self.on_refresh = on_refresh
        self.lu = None
        self.theta_fresh = 0.0  # contraction observed right after the last refresh
        self.conjugation = None
        self.count = 0

    @property
    def ready(self) -> bool:
        return self.lu is not None

    def needs_refresh(self) -> bool:
        return self.lu is None

    def invalidate(self):
        self.lu = None

    def refresh(self, x, aux=None):
        self.lu = None
        self.lu = self.factorize(self.jacobian(x, aux))
        self.conjugation = None  # the new factorization is of the current state
        self.count += 1
        if self.on_refresh is not None:
            self.on_refresh()

    def solve(self, r):
        if self.conjugation is None:
            return self.lu.solve(r)
        forward, backward = self.conjugation
        return backward(self.lu.solve(forward(r)))

    def observe(self, contraction: float, fresh: bool):
        if fresh:
            self.theta_fresh = contraction
        elif contraction > max(self.refresh_contraction, 2.0 * self.theta_fresh):
            self.lu = None  # slower than a fresh Jacobian was: refresh next iteration


def bordered_solve(J, b, c, d, rhs_top, rhs_bottom):
    """Solve ``[[J, b], [c^T, d]] [x; y] = [rhs_top; rhs_bottom]`` (``J`` sparse,
    ``b`` and ``c`` vectors or ``(n, k)`` blocks, ``d`` scalar or ``(k, k)``)."""
    n = J.shape[0]
    b = np.asarray(b, dtype=float).reshape(n, -1)
    k = b.shape[1]
    c = np.asarray(c, dtype=float).reshape(k, n) if np.ndim(c) == 2 else \
        np.asarray(c, dtype=float).reshape(1, n)
    d = np.asarray(d, dtype=float).reshape(k, k)
    A = sp.bmat([[J, sp.csr_matrix(b)], [sp.csr_matrix(c), sp.csr_matrix(d)]], format="csc")
    sol = spla.spsolve(A, np.concatenate([rhs_top, np.atleast_1d(rhs_bottom)]))
    if k == 1:
        return sol[:n], float(sol[n])
    return sol[:n], sol[n:]
