r"""An iterative linear solve behind the interface of the sparse LU: GMRES preconditioned
by exact solves of blocks of columns, and of the thickness plane, one after the other.

In a depth-resolved granular layer the unknowns of one column (the levels of
:math:`\rho` and the column's thickness) are coupled strongly through the vertical
diffusion :math:`l^2 \partial_z^2 \rho` over a few grains, and weakly to the next
columns, a column spacing (half a grain to several grains) away.  A sparse LU of the
whole Jacobian costs little in 2-D (a band of about three columns), but in 3-D its
fill grows with the cross-section: measured on a 120 x 60 x 20 Q1 hexahedral mesh
(155 000 unknowns) of a convection-diffusion-reaction operator, the LU took 119 s with
4.7e8 fill entries.  A preconditioner that factorizes each column alone
(:class:`ColumnBlocks`: block Jacobi over the columns, an LU of a block-diagonal matrix
whose fill stays inside the blocks) captures the strong coupling, and GMRES takes care
of the weak one; its iteration count depends on the columns' coupling (a Courant number
of the advection and the horizontal diffusion over a column spacing, per time step), not
on the number of columns.

Block solves drop the coupling between blocks; where one field couples every block
strongly (a layer's thickness ``h``, whose equation diffuses it across the slope with a
coefficient that grows as :math:`h^{5/2}`), the exact solve of that field alone
(:class:`Subspace`, a 2-D sparse LU of one unknown per column) after the blocks
(:class:`Multiplicative`) restores it: on a 3-D avalanche Jacobian of 161 040 unknowns
(``benchmarks/run.py newton3d``) the iterations fell from 28 to 16 with the rows of
columns as blocks (18 once the rows leave out their periodic ring's closing couplings,
:class:`ColumnBlocks`) and from 36 to 20 with the columns.  A second set of blocks, the lines
of columns across the slope, after the rows brings them to 10.

:func:`krylov` returns a ``factorize(matrix)`` callable that
:class:`~pft_fem.nonlinear.linear.KeptFactorization` and
:class:`~pft_fem.nonlinear.newton.DirectSolve` take in place of
:func:`~pft_fem.nonlinear.linear.splu`: the object it returns has the LU's
``solve(rhs)``, so a Newton iteration does not know which one it uses.  A GMRES solve
that does not reach its tolerance raises :class:`LinearSolveError` (a
:class:`~pft_fem.nonlinear.newton.ConvergenceError`) with its residual history and
iteration count; it never returns an unconverged solution.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .newton import ConvergenceError

__all__ = ["ColumnBlocks", "KrylovSolver", "LinearSolveError", "Multiplicative", "Subspace",
           "krylov", "column_blocks"]


class LinearSolveError(ConvergenceError):
    """A Krylov solve did not reach its tolerance: ``residuals`` holds the residual
    norms of its iterations (preconditioned, relative to the right-hand side's),
    ``iterations`` their count."""


def column_blocks(order, block_size: int) -> np.ndarray:
    """The block of each unknown from an ordering that lists the unknowns block by
    block, ``block_size`` at a time (e.g. :meth:`ReferenceMesh.band_order`, each
    column's levels and then its thickness): ``blocks[order[i]] = i // block_size``."""
    order = np.asarray(order)
    if block_size < 1 or order.size % block_size:
        raise ValueError(f"{order.size} unknowns do not split into blocks of {block_size}")
    blocks = np.empty(order.size, dtype=np.int64)
    blocks[order] = np.arange(order.size) // block_size
    return blocks


class ColumnBlocks:
    """Block Jacobi over the columns: the exact solve of each block's diagonal matrix
    ``A[b][:, b]``, the coupling between blocks dropped.

    ``blocks``: the block of each unknown (:func:`column_blocks`).  The diagonal blocks
    are gathered into one block-diagonal matrix (the unknowns sorted by block) and
    factorized once by SuperLU with its natural ordering, so its fill stays inside each
    block (a column of L levels fills at most L^2 entries) and the memory of the
    preconditioner grows with the number of unknowns, not with the cross-section.
    ``order``: the order of the unknowns within each block (default their numbering):
    a block of several columns listed column by column
    (:meth:`~pft_fem.avalanche.mesh3d.ReferenceMesh3D.band_order`) is a band, whose
    fill stays within a few columns.

    ``band``: drop the entries of a block between unknowns more than ``band`` apart in
    its order.  A row of columns on a domain periodic along it closes into a ring, whose
    closing couplings (the last columns to the first) make SuperLU fill a frame along
    the last rows and columns of the band: dropping them (a band of the unknowns of
    columns at most four apart keeps every other coupling of a Q1 or Q2 layer; on a ring
    of few columns some closing couplings stay inside it) halves the fill, and GMRES
    restores them.  Measured on the 3-D avalanche Jacobian of 161 040 unknowns
    (``benchmarks/run.py newton3d``, rows of 120 columns periodic in x): fill 19.1 ->
    9.2 million, LU 0.58 -> 0.28 s, GMRES 1.18 -> 0.80 s with 16 -> 18 iterations."""

    def __init__(self, matrix, blocks, order=None, band: int | None = None):
        A = sp.csr_matrix(matrix)
        n = A.shape[0]
        blocks = np.asarray(blocks)
        if A.shape != (n, n) or blocks.shape != (n,):
            raise ValueError(f"blocks must give the block of each of the {n} unknowns")
        if order is None:
            self.order = np.argsort(blocks, kind="stable")
        else:
            order = np.asarray(order)
            if order.shape != (n,) or not np.array_equal(np.sort(order), np.arange(n)):
                raise ValueError(f"order must be a permutation of the {n} unknowns")
            self.order = order[np.argsort(blocks[order], kind="stable")]
        # the entries inside the blocks, renumbered (no permuted copy of the whole matrix)
        rows = np.repeat(np.arange(n), np.diff(A.indptr))
        keep = blocks[rows] == blocks[A.indices]
        where = np.empty(n, dtype=np.int64)
        where[self.order] = np.arange(n)
        if band is not None:
            keep &= np.abs(where[rows] - where[A.indices]) <= band
        D = sp.csc_matrix((A.data[keep],
                           (where[rows[keep]], where[A.indices[keep]])), shape=(n, n))
        self.count = int(np.unique(blocks).size)
        self.lu = spla.splu(D, permc_spec="NATURAL", diag_pivot_thresh=0.1,
                            options={"SymmetricMode": True})
        self.shape = (n, n)

    @property
    def nnz(self) -> int:
        return self.lu.nnz

    def solve(self, rhs):
        rhs = np.asarray(rhs)
        x = np.empty_like(rhs, dtype=np.result_type(rhs, float))
        x[self.order] = self.lu.solve(rhs[self.order])
        return x

    def operator(self) -> spla.LinearOperator:
        return spla.LinearOperator(self.shape, matvec=self.solve, dtype=float)


class Subspace:
    """The exact solve on a subset of the unknowns, ``index``: the LU of
    ``A[index][:, index]`` (SuperLU, COLAMD), its correction zero elsewhere.  On the
    thickness plane of a 3-D layer (one unknown per column, a 2-D sparse matrix) it
    carries the coupling of ``h`` across every column that a block preconditioner
    drops: the thickness equation's diffusion across the slope, large where the layer
    flows."""

    def __init__(self, matrix, index):
        A = sp.csr_matrix(matrix)
        self.index = np.asarray(index)
        self.lu = spla.splu(A[self.index][:, self.index].tocsc(), permc_spec="COLAMD")
        self.shape = A.shape
        self.count = 1

    @property
    def nnz(self) -> int:
        return self.lu.nnz

    def solve(self, rhs):
        rhs = np.asarray(rhs)
        x = np.zeros_like(rhs, dtype=np.result_type(rhs, float))
        x[self.index] = self.lu.solve(rhs[self.index])
        return x

    def correct(self, z, rhs, rows):
        """``z`` plus this stage's correction of the residual ``rhs - A z``, of which
        only its own rows are formed (``rows``: ``A[index]``, a fraction of ``A``)."""
        z = z.copy()
        z[self.index] += self.lu.solve(rhs[self.index] - rows @ z)
        return z


class Multiplicative:
    """Stages applied one after the other, each to the residual the previous ones left
    (multiplicative Schwarz): ``z = B1 r``, then ``z += B2 (r - A z)``, ...  E.g. the
    rows of columns along the slope, then the lines of columns across it, then the
    thickness plane (:class:`Subspace`): each stage solves exactly a coupling the others
    drop."""

    def __init__(self, matrix, stages):
        self.matrix = sp.csr_matrix(matrix)
        self.stages = list(stages)
        if not self.stages:
            raise ValueError("a multiplicative preconditioner needs at least one stage")
        self.shape = self.matrix.shape
        self.count = self.stages[0].count
        # a subspace stage needs the residual on its own rows only
        self._rows = [self.matrix[b.index] if isinstance(b, Subspace) else None
                      for b in self.stages]

    @property
    def nnz(self) -> int:
        return sum(b.nnz for b in self.stages)

    def solve(self, rhs):
        rhs = np.asarray(rhs)
        z = self.stages[0].solve(rhs)
        for b, rows in zip(self.stages[1:], self._rows[1:], strict=True):
            z = b.correct(z, rhs, rows) if rows is not None else z + b.solve(rhs - self.matrix @ z)
        return z

    def operator(self) -> spla.LinearOperator:
        return spla.LinearOperator(self.shape, matvec=self.solve, dtype=float)


@dataclass
class KrylovSolver:
    """``solve(rhs)`` by restarted GMRES (scipy's, left-preconditioned), to
    ``|rhs - A x| <= rtol |rhs|``, at most ``max_iterations`` iterations;
    ``iterations`` and ``histories`` record each solve's count and the norms GMRES
    minimizes (the preconditioned residual, relative to ``|rhs|``)."""

    matrix: sp.spmatrix
    preconditioner: ColumnBlocks | Multiplicative
    rtol: float = 1e-10
    restart: int = 60
    max_iterations: int = 600
    iterations: list = field(default_factory=list)
    histories: list = field(default_factory=list)

    @property
    def nnz(self) -> int:
        return self.preconditioner.nnz

    def solve(self, rhs):
        rhs = np.asarray(rhs, dtype=float)
        if rhs.ndim == 2:
            return np.column_stack([self.solve(col) for col in rhs.T])
        norm = float(np.linalg.norm(rhs))
        if norm == 0.0:
            self.iterations.append(0)
            self.histories.append([0.0])
            return np.zeros_like(rhs)
        history = [float(np.linalg.norm(self.preconditioner.solve(rhs))) / norm]
        M = self.preconditioner.operator()
        cycles = -(-self.max_iterations // self.restart)
        x, info = spla.gmres(self.matrix, rhs, rtol=self.rtol, atol=0.0, M=M,
                             restart=self.restart, maxiter=cycles,
                             callback=history.append, callback_type="pr_norm")
        true = float(np.linalg.norm(rhs - self.matrix @ x)) / norm
        self.iterations.append(len(history) - 1)
        self.histories.append(history)
        if info != 0 or not np.isfinite(true) or true > 10.0 * self.rtol:
            why = ("did not converge" if info > 0 else "broke down") if info else \
                "stopped with a true residual above its tolerance"
            raise LinearSolveError(
                f"GMRES {why}: relative residual {true:.3e} > {self.rtol:.1e} after "
                f"{len(history) - 1} iterations ({self.matrix.shape[0]} unknowns, "
                f"{self.preconditioner.count} column blocks)",
                residuals=history, iterations=len(history) - 1, last=12)
        return x


def krylov(blocks, rtol: float = 1e-10, restart: int = 60, max_iterations: int = 600,
           order=None, lines=None, subspace=None, band: int | None = None):
    """A ``factorize(matrix)`` callable (the interface of
    :func:`~pft_fem.nonlinear.linear.splu`) that returns a :class:`KrylovSolver`
    preconditioned by :class:`ColumnBlocks` over ``blocks`` (in ``order`` within each),
    followed (:class:`Multiplicative`), if given, by :class:`ColumnBlocks` over
    ``lines`` (a second set of blocks, e.g. the lines of columns across the slope, in
    the same ``order``) and
    by the exact solve on the unknowns ``subspace`` (:class:`Subspace`); ``band``: the
    blocks' band (:class:`ColumnBlocks`)."""
    blocks = np.asarray(blocks)
    if not 0.0 < rtol < 1.0:
        raise ValueError(f"rtol = {rtol} must lie in (0, 1)")

    def factorize(matrix):
        A = sp.csr_matrix(matrix)
        stages = [ColumnBlocks(A, blocks, order, band)]
        if lines is not None:
            stages.append(ColumnBlocks(A, lines, order, band))
        if subspace is not None:
            stages.append(Subspace(A, subspace))
        M = stages[0] if len(stages) == 1 else Multiplicative(A, stages)
        return KrylovSolver(A, M, rtol=rtol, restart=restart, max_iterations=max_iterations)

    return factorize
