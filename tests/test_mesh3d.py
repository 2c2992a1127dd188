"""The 3-D reference mesh (pft_fem.avalanche.mesh3d): columns x levels as in 2-D, the
lateral boundaries, the mass weights against exact integrals, and the y-uniform
reduction to the 2-D mesh (a 3-D operator applied to a y-uniform field is the 2-D one
times the weights across the slope)."""

import numpy as np
import pytest
import scipy.sparse as sp
import skfem as fem
from skfem.helpers import dot, grad

from pft_fem.avalanche.mesh import MeshError, structured_mesh
from pft_fem.avalanche.mesh3d import ReferenceMesh3D, extruded_mesh
from pft_fem.nonlinear.krylov import krylov


def _reduced(basis, dof_map, n, form):
    """``P^T A P``: the form assembled on the basis, its dofs summed into the reduced
    unknowns (periodic identification)."""
    A = form.assemble(basis)
    P = sp.csr_matrix((np.ones(dof_map.size), (np.arange(dof_map.size), dof_map)),
                      shape=(dof_map.size, n))
    return (P.T @ A @ P).tocsr()


@fem.BilinearForm
def _laplace_mass(u, v, w):
    return dot(grad(u), grad(v)) + u * v


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("periodic,y_boundary", [(True, "periodic"), (False, "symmetry")])
def test_a_y_uniform_field_sees_the_2d_operator(degree, periodic, y_boundary):
    ref = structured_mesh(12.0, 6, 4, "quad", degree, periodic=periodic,
                          s_levels=[0.0, 0.1, 0.3, 0.6, 1.0])
    m3 = extruded_mesh(ref, np.linspace(0.0, 5.0, 6) ** 1.2, y_boundary)
    assert (m3.ncx, m3.nlev) == (ref.ncol, ref.nlev)
    assert np.allclose(m3.x_col, ref.x_col) and np.allclose(m3.s_lev, ref.s_lev)
    rng = np.random.default_rng(degree)
    rho2, h2 = rng.random((ref.ncol, ref.nlev)), 1.0 + rng.random(ref.ncol)
    rho3, h3 = m3.y_uniform(rho2, h2)
    K2 = _reduced(ref.basis, ref.dof_map, ref.N, _laplace_mass)
    K3 = _reduced(m3.basis, m3.dof_map, m3.N, _laplace_mass)
    # the independent computation: 1-D weights across the slope (the integral of each
    # y basis function) times the 2-D operator's action
    wy = _reduced(fem.Basis(fem.MeshLine(m3.y_vertices),
                            fem.ElementLineP1() if degree == 1 else fem.ElementLineP2()),
                  _line_map(m3), m3.ncy, fem.BilinearForm(lambda u, v, w: u * v)) @ \
        np.ones(m3.ncy)
    got = (K3 @ rho3).reshape(m3.ncx, m3.ncy, m3.nlev)
    want = (K2 @ rho2.ravel()).reshape(ref.ncol, 1, ref.nlev) * wy[None, :, None]
    assert np.max(np.abs(got - want)) < 1e-12 * np.max(np.abs(want))
    # the mass across the slope: the 2-D mass times the width
    assert m3.column_weights() @ h3 == pytest.approx(ref.column_weights() @ h2 * m3.Ly,
                                                     rel=1e-13)


def _line_map(m3):
    """The column across the slope of each dof of a 1-D basis on ``y_vertices``."""
    b = fem.Basis(fem.MeshLine(m3.y_vertices),
                  fem.ElementLineP1() if m3.degree == 1 else fem.ElementLineP2())
    y = np.asarray(b.doflocs[0])
    i = np.argmin(np.abs(y[:, None] - np.append(m3.y_col, m3.Ly)[None, :]), axis=1)
    return np.where(i == m3.ncy, 0, i) if m3.periodic_y else i


def _on(coordinate, position, length):
    """Every coordinate at its position or at its periodic image a length away."""
    d = np.abs(coordinate - position)
    return bool(np.all(np.minimum(d, np.abs(d - length)) < 1e-12))


def test_columns_levels_and_the_periodic_identification():
    xv, yv, sv = np.linspace(0, 8, 9), np.linspace(0, 3, 4), np.linspace(0, 1, 6)
    per = ReferenceMesh3D(xv, yv, sv, periodic_x=True, y_boundary="periodic")
    wall = ReferenceMesh3D(xv, yv, sv, periodic_x=False, y_boundary="wall")
    assert (per.ncx, per.ncy, per.nlev, per.N) == (8, 3, 6, 144)
    assert (wall.ncx, wall.ncy, wall.N) == (9, 4, 216)
    for m in (per, wall):
        assert np.array_equal(np.unique(m.dof_map), np.arange(m.N))
        X = np.asarray(m.basis.doflocs)
        k = m.col[m.dof_map]
        # every dof sits at its column's (x, y) (or its periodic image) and its level's s
        assert _on(X[0], m.x_col[m.ix[k]], m.Lx) and _on(X[1], m.y_col[m.iy[k]], m.Ly)
        assert np.allclose(X[2], m.s_lev[m.lev[m.dof_map]])
        assert np.array_equal(m.s_lev[m.lev[m.bed]], np.zeros(m.ncol))
        assert np.array_equal(m.s_lev[m.lev[m.surface]], np.ones(m.ncol))
    # the bed basis's dofs are the columns
    assert np.array_equal(np.unique(per.bed_map), np.arange(per.ncol))


@pytest.mark.parametrize("degree", [1, 2])
def test_mass_weights_integrate_the_thickness_exactly(degree):
    """The weights integrate a bilinear h exactly (the tensor trapezoid rule), and on Q1
    they are the exact integral of the bed basis's interpolant of any h."""
    xv = np.array([0.0, 0.5, 1.5, 3.0, 5.0])
    yv = np.array([0.0, 1.0, 1.5, 4.0])
    m = ReferenceMesh3D(xv, yv, [0.0, 1.0], degree, y_boundary="symmetry")
    X, Y = m.x_col[m.ix], m.y_col[m.iy]
    h = 2.0 + 0.3 * X - 0.2 * Y + 0.05 * X * Y
    exact = (2.0 * 5 * 4 + 0.3 * 12.5 * 4 - 0.2 * 5 * 8 + 0.05 * 12.5 * 8)
    assert m.column_weights() @ h == pytest.approx(exact, rel=1e-14)
    if degree == 1:
        h = np.random.default_rng(3).random(m.ncol)
        fe = fem.Functional(lambda w: w["h"]).assemble(
            m.bed_basis, h=m.bed_basis.interpolate(h[m.bed_map]))
        assert m.column_weights() @ h == pytest.approx(fe, rel=1e-13)


def test_column_blocks_serve_the_krylov_solve():
    m = ReferenceMesh3D(np.linspace(0, 6, 7), np.linspace(0, 4, 5), np.linspace(0, 1, 9),
                        y_boundary="periodic")
    A = _reduced(m.basis, m.dof_map, m.N, _laplace_mass)
    b = np.random.default_rng(4).standard_normal(m.N)
    s = krylov(m.column_blocks(thickness=False), rtol=1e-12)(A)
    assert np.allclose(s.solve(b), sp.linalg.spsolve(A.tocsc(), b), rtol=1e-9, atol=1e-11)
    order = m.band_order()
    assert order.size == m.N + m.ncol and np.array_equal(np.sort(order), np.arange(order.size))
    blocks = m.column_blocks()
    assert np.all(np.diff(blocks[order].reshape(m.ncol, m.nlev + 1), axis=1) == 0)


def test_bad_meshes_are_refused_in_one_line():
    xv, sv = np.linspace(0, 4, 5), np.linspace(0, 1, 3)
    with pytest.raises(MeshError, match="unknown y boundary 'side'.*'periodic', 'symmetry'"):
        ReferenceMesh3D(xv, xv, sv, y_boundary="side")
    with pytest.raises(MeshError, match="s_vertices must run from 0 to 1"):
        ReferenceMesh3D(xv, xv, [0.0, 0.5])
    with pytest.raises(MeshError, match="increasing"):
        ReferenceMesh3D(xv, [0.0, 2.0, 1.0], sv)
    with pytest.raises(MeshError, match="periodic direction needs at least 2 cells"):
        ReferenceMesh3D(xv, [0.0, 1.0], sv, y_boundary="periodic")
    # refused from the counts alone, before a cell is built
    big = np.linspace(0, 1, 3001)
    with pytest.raises(MeshError, match=r"18,012,002 unknowns.*at most 2,000,000"):
        ReferenceMesh3D(big, big, [0.0, 1.0], y_boundary="wall")


@pytest.mark.parametrize("which", ["Q1 hex", "Q2 hex", "P2 tri"])
def test_grouped_trial_is_the_product_with_the_column_sum(which):
    """:class:`~pft_fem.fem.assembly.GroupedTrial` (element matrices with their trial
    functions scaled per dof, summed over each column in the scatter) equals the
    assembled matrices times ``diag(w)`` times the dof-to-column sum, on the factorized
    paths (hexahedra) and the general one (P2 triangles)."""
    from pft_fem.fem import GroupedTrial

    if which == "P2 tri":
        ref = structured_mesh(12.0, 6, 3, degree=2)
    else:
        ref = ReferenceMesh3D(np.linspace(0, 8, 5), np.linspace(0, 4, 3),
                              np.linspace(0, 1, 3), 1 if which == "Q1 hex" else 2)
    asm = ref.asm
    rng = np.random.default_rng(5)
    c, b = rng.standard_normal(asm.dx.shape), rng.standard_normal((asm.dim,) + asm.dx.shape)
    w1, w2 = rng.standard_normal(asm.N), rng.standard_normal(asm.N)
    g = GroupedTrial(asm, ref.col, ref.ncol)
    got = g.matrix(g.locals(mass=c) * g.weights(w1) + g.locals(advection=b) * g.weights(w2))
    S = sp.csr_matrix((np.ones(asm.N), (np.arange(asm.N), ref.col)), shape=(asm.N, ref.ncol))
    want = asm.matrix(mass=c) @ sp.diags(w1) @ S + asm.matrix(advection=b) @ sp.diags(w2) @ S
    assert got.shape == (asm.N, ref.ncol)
    assert abs(got - want).max() <= 1e-12 * abs(want).max()
    M = asm.matrix(advection=b)  # the element matrices assembled without the column sum
    assert abs(g.assembled(g.locals(advection=b)) - M).max() <= 1e-12 * abs(M).max()
    with pytest.raises(ValueError, match="group"):
        GroupedTrial(asm, ref.col[:-1], ref.ncol)
