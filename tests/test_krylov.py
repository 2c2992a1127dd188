"""The Krylov linear solve (GMRES preconditioned by the columns' blocks): the blocks'
exact solve against dense solves of each block, GMRES against SuperLU on a 3-D Q1
operator, an iteration count flat under refinement in x and y, the error of a solve
that does not converge, and the 2-D time stepper run with it in place of the LU."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from benchmarks.suite.linear_solvers import operator
from pft_fem import Material
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.nonlinear import ConvergenceError
from pft_fem.nonlinear.krylov import (
    ColumnBlocks,
    LinearSolveError,
    Multiplicative,
    Subspace,
    column_blocks,
    krylov,
)


def test_column_blocks_solve_each_block_exactly():
    A, cols, _ = operator(4, 3, nz=6)
    rhs = np.random.default_rng(1).standard_normal(A.shape[0])
    x = ColumnBlocks(A, cols).solve(rhs)
    A = A.toarray()
    for c in np.unique(cols):  # the independent computation: one dense solve per column
        i = np.flatnonzero(cols == c)
        assert np.allclose(x[i], np.linalg.solve(A[np.ix_(i, i)], rhs[i]), rtol=1e-12,
                           atol=1e-12)


def test_column_blocks_from_a_column_by_column_order():
    order = np.random.default_rng(2).permutation(12)
    blocks = column_blocks(order, 4)
    assert [sorted(np.flatnonzero(blocks == b)) for b in range(3)] == \
        [sorted(order[4 * b:4 * b + 4]) for b in range(3)]
    with pytest.raises(ValueError, match="blocks of 5"):
        column_blocks(order, 5)


def test_gmres_equals_lu_and_its_iterations_do_not_grow_with_the_columns():
    its = []
    for nx, spacing in [(8, 2.0), (16, 1.0)]:  # one plane 16 x 12 grains, levels 0.5 apart
        A, cols, _ = operator(nx, 3 * nx // 4, nz=20, spacing=spacing)
        rhs = np.random.default_rng(nx).standard_normal(A.shape[0])
        solver = krylov(cols, rtol=1e-10)(A)
        x = solver.solve(rhs)
        exact = spla.splu(A.tocsc()).solve(rhs)
        assert np.linalg.norm(x - exact) <= 1e-8 * np.linalg.norm(exact)
        its.append(solver.iterations[0])
        assert len(solver.histories[0]) == its[-1] + 1
    # the columns twice as close: the count stays (measured 38 -> 34 iterations)
    assert its[1] <= 1.2 * its[0], its
    # the same operator without the preconditioner needs twice as many (measured 70)
    counts = []
    spla.gmres(A, np.ones(A.shape[0]), rtol=1e-10, restart=60, maxiter=20,
               callback=counts.append, callback_type="pr_norm")
    assert len(counts) > 1.8 * its[1]


def test_a_gmres_that_does_not_converge_raises_with_its_history():
    A, cols, _ = operator(8, 6, nz=10)
    solver = krylov(cols, rtol=1e-14, restart=3, max_iterations=3)(A)
    with pytest.raises(LinearSolveError, match="residual history") as err:
        solver.solve(np.ones(A.shape[0]))
    e = err.value
    assert isinstance(e, ConvergenceError)
    assert e.iterations == 3 and len(e.residuals) == 4
    assert "3 iterations" in str(e) and "column blocks" in str(e)
    with pytest.raises(ValueError, match="rtol"):
        krylov(cols, rtol=2.0)


def test_zero_right_hand_side_and_several_columns():
    A = sp.diags([2.0, 3.0, 4.0, 5.0]).tocsr()
    s = krylov(np.array([0, 0, 1, 1]))(A)
    assert np.array_equal(s.solve(np.zeros(4)), np.zeros(4)) and s.iterations == [0]
    X = s.solve(np.eye(4))
    assert np.allclose(X, np.diag([1 / 2, 1 / 3, 1 / 4, 1 / 5]))


def test_the_2d_stepper_with_gmres_equals_the_stepper_with_lu():
    """The interface: the time stepper's kept factorization takes the Krylov solver in
    place of the LU and reaches the same state (to the Newton tolerance)."""
    ref = structured_mesh(40.0, 80, 10, "tri", 1)
    prob = AvalancheProblem(ref, 0.633, Material())
    st = initial_state(prob, None, 4.0, 5.0, 10.0)
    runs = []
    for use_krylov in (False, True):
        ts = TimeStepper(prob, st, "bdf2", dt=0.1, adaptive=False)
        if use_krylov:
            ts.linear.factorize = krylov(column_blocks(ref.band_order(), ref.nlev + 1),
                                         rtol=1e-11)
        for _ in ts.advance(3.0):
            pass
        runs.append(ts.state)
    lu, gm = runs
    assert gm.t == pytest.approx(3.0) and lu.t == pytest.approx(3.0)
    assert np.max(np.abs(gm.h - lu.h)) < 1e-7
    assert np.max(np.abs(gm.rho - lu.rho)) < 1e-7
    assert np.max(np.abs(gm.h - st.h)) > 1e-2  # the bump moved


def test_a_subspace_solve_is_exact_on_its_unknowns_and_zero_elsewhere():
    A, _, _ = operator(4, 3, nz=6)
    n = A.shape[0]
    idx = np.random.default_rng(3).choice(n, size=n // 3, replace=False)
    rhs = np.random.default_rng(4).standard_normal(n)
    x = Subspace(A, idx).solve(rhs)
    D = A.toarray()
    assert np.allclose(x[idx], np.linalg.solve(D[np.ix_(idx, idx)], rhs[idx]), rtol=1e-12,
                       atol=1e-12)
    rest = np.setdiff1d(np.arange(n), idx)
    assert np.all(x[rest] == 0.0)


def test_multiplicative_stages_apply_to_the_residual_left():
    """z = B1 r, z += B2 (r - A z), z += B3 (r - A z), checked with dense inverses of the
    blocks, the independent computation."""
    A, cols, _ = operator(4, 3, nz=6)
    n = A.shape[0]
    D = A.toarray()
    halves = (np.arange(n) % 2).astype(int)
    idx = np.arange(0, n, 3)
    stages = [ColumnBlocks(A, cols), ColumnBlocks(A, halves), Subspace(A, idx)]
    r = np.random.default_rng(5).standard_normal(n)

    def dense(blocks):
        B = np.zeros((n, n))
        for b in np.unique(blocks):
            i = np.flatnonzero(blocks == b)
            B[np.ix_(i, i)] = np.linalg.inv(D[np.ix_(i, i)])
        return B

    B1, B2 = dense(cols), dense(halves)
    B3 = np.zeros((n, n))
    B3[np.ix_(idx, idx)] = np.linalg.inv(D[np.ix_(idx, idx)])
    z = B1 @ r
    z = z + B2 @ (r - D @ z)
    z = z + B3 @ (r - D @ z)
    M = Multiplicative(A, stages)
    assert np.allclose(M.solve(r), z, rtol=1e-10, atol=1e-12)
    assert M.nnz == sum(s.nnz for s in stages) and M.count == stages[0].count


def test_3d_preconditioners_solve_and_the_plane_cuts_the_count():
    """On a 3-D Jacobian (a bump finite across the slope, columns 2 grains apart): each
    choice solves to its tolerance (the true residual, by a product with the matrix);
    the thickness plane's exact solve after the blocks takes fewer iterations than the
    blocks alone (measured: columns 23 -> 15, rows 14 -> 12, the rows' blocks without
    the periodic ring's closing couplings), and the lines across the slope after the
    rows fewer still (9)."""
    from benchmarks.suite.newton3d import jacobian_of

    p, J, R = jacobian_of(30, 15, 2.0)
    ref, counts = p.ref, {}
    for pc in ("columns", "rows", "lines"):
        p.preconditioner = pc
        solver = p.factorizer()(J)
        x = solver.solve(R)
        assert np.linalg.norm(R - J @ x) <= 2 * p.krylov_rtol * np.linalg.norm(R)
        counts[pc] = solver.iterations[-1]
    for pc, blocks in (("columns", ref.column_blocks()), ("rows", ref.row_blocks())):
        alone = krylov(blocks, rtol=p.krylov_rtol, order=ref.band_order(),
                       band=5 * (ref.nlev + 1) - 1)(J)
        alone.solve(R)
        assert counts[pc] < 0.9 * alone.iterations[-1], (pc, counts, alone.iterations)
    assert counts["lines"] < counts["rows"] < counts["columns"], counts


def _bump_jacobian(periodic_x: bool, degree: int):
    """The 3-D Jacobian of a bump on 12 x 3 columns 2 grains apart, 4 levels, in a frame
    moving at 0.5 (both equations' advection in the blocks)."""
    from pft_fem.avalanche.mesh3d import ReferenceMesh3D
    from pft_fem.avalanche.problem import StepContext
    from pft_fem.avalanche.problem3d import AvalancheProblem3D

    nx = 12 // degree
    ref = ReferenceMesh3D(np.linspace(0.0, 24.0, nx + 1), np.linspace(0.0, 6.0, 3),
                          np.linspace(0.0, 1.0, 5 // degree), degree, periodic_x=periodic_x,
                          y_boundary="symmetry")
    p = AvalancheProblem3D(ref, 0.633, inflow_thickness=None if periodic_x else 5.78)
    X, Y = ref.x_col[ref.ix], ref.y_col[ref.iy]
    h = 5.78 + 3.0 * np.exp(-((X - 12.0) / 4.0) ** 2 - (Y / 5.0) ** 2)
    rho = 1.0 - 0.5 * (h[ref.col] - 5.78) / 3.0 * np.sin(np.pi * ref.s_dof / 2)
    ctx = StepContext(1.0, 1.0, 1.5, -2.0 * rho, -2.0 * h, frame=0.5)
    Q, Psi, Ihat = p.column_integrals(rho)
    F = p.fields(rho, h, ctx, Q, Psi)
    return p, p.coupled_jacobian(rho, h, F, ctx, Ihat)


@pytest.mark.parametrize("degree", [1, 2])
def test_the_blocks_band_drops_only_the_closing_couplings_of_a_periodic_row(degree):
    """The band of the rows' blocks (the unknowns of columns at most four apart,
    :meth:`AvalancheProblem3D.factorizer`) keeps every coupling of an open row (Q1 and
    Q2, the slope operators' products included: the LU is the one without a band) and
    on a periodic row drops the ring's closing couplings only: the blocks' solve equals
    dense solves of each row's block without its entries between columns more than four
    apart along the row."""
    rng = np.random.default_rng(3)
    for periodic in (False, True):
        p, J = _bump_jacobian(periodic, degree)
        ref = p.ref
        blocks, order = ref.row_blocks(), ref.band_order()
        banded = p.factorizer()(J).preconditioner.stages[0]
        full = ColumnBlocks(J, blocks, order)
        rhs = rng.standard_normal(J.shape[0])
        x = banded.solve(rhs)
        if not periodic:
            assert banded.nnz == full.nnz
            assert np.allclose(x, full.solve(rhs), rtol=1e-12, atol=1e-12)
            continue
        assert banded.nnz < full.nnz
        A = J.toarray()
        ix = ref.ix[ref.column_blocks()]  # the column along the row of each unknown
        for b in np.unique(blocks):
            i = np.flatnonzero(blocks == b)
            near = np.abs(ix[i][:, None] - ix[i][None, :]) <= 4
            assert np.allclose(x[i], np.linalg.solve(A[np.ix_(i, i)] * near, rhs[i]),
                               rtol=1e-10, atol=1e-10)
