r"""The reference domain of a 3-D layer, :math:`(x, y, s)\in[0, L_x]\times[0, L_y]\times
[0, 1]`: the bed's columns times the 2-D solver's levels.

The physical layer :math:`0 < z < h(x, y, t)` is the image of the reference domain
under :math:`z = s\,h(x, y, t)`, as in 2-D (:mod:`pft_fem.avalanche.mesh`).  The mesh is
the tensor product of column positions in ``x`` (graded at a front as in 2-D:
:func:`~pft_fem.avalanche.mesh.front_graded_vertices`), in ``y`` (uniform or graded) and
levels in ``s``, cut into hexahedra (scikit-fem's ``MeshHex``, Q1 or Q2).  Its degrees of
freedom form a grid of columns x levels, as the 2-D mesh's do; a column is a node of the
bed mesh (``MeshQuad`` on ``(x, y)``), which carries ``h(x, y)``.

Across the slope the domain is

* ``"periodic"``: the dofs on ``y = L_y`` are those on ``y = 0`` (a plane infinite
  across the slope, or a y-periodic perturbation);
* ``"symmetry"``: both sides kept, a symmetry plane at ``y = 0`` and at ``y = L_y``
  (half of an avalanche symmetric about its centreline: zero normal flux of ``h`` and
  zero normal derivative of ``rho`` there, both natural conditions of the weak forms);
* ``"wall"``: both sides kept, a side wall at each (the condition the solver then
  imposes there: no flux through it).

Along the slope the domain is periodic or open, as in 2-D.
"""

from __future__ import annotations

import numpy as np
import skfem as fem

from ..fem.assembly import Assembler
from .mesh import MeshError, trapezoid_weights

__all__ = ["ReferenceMesh3D", "Y_BOUNDARIES", "MAX_UNKNOWNS_3D", "extruded_mesh"]

#: the lateral boundaries a 3-D domain can have
Y_BOUNDARIES = ("periodic", "symmetry", "wall")
#: the most unknowns of rho a 3-D mesh may have (what a Krylov solve on one machine
#: handles: about 1.5 GB for its Jacobian and preconditioner at Q1)
MAX_UNKNOWNS_3D = 2_000_000


def _vertices(name, v, length):
    v = np.asarray(v, dtype=float)
    if v.ndim != 1 or v.size < 2 or not np.all(np.isfinite(v)) or np.any(np.diff(v) <= 0):
        raise MeshError(f"{name} must be at least 2 increasing finite values")
    if abs(v[0]) > 1e-12 or (length is not None and abs(v[-1] - length) > 1e-9 * max(length, 1)):
        raise MeshError(f"{name} must run from 0 to {length if length is not None else 'L'}")
    return v


def line_derivative(vertices, positions, degree: int, periodic: bool):
    r"""The lumped :math:`L^2` projection of :math:`d/dx` on the 1-D P1/P2 space of a line
    with ``vertices``, on the dofs at ``positions`` (periodic: the last vertex is the
    first position): ``diag(1 / sum_j M_ij) B``, :math:`B_{ij} = \int\phi_i\phi_j'`, as
    the 2-D problem's slope of ``h``."""
    import scipy.sparse as sp

    m = fem.MeshLine(np.asarray(vertices, float))
    b = fem.Basis(m, fem.ElementLineP1() if degree == 1 else fem.ElementLineP2(),
                  intorder=2 * degree + 2)
    dof = ReferenceMesh3D._index(np.asarray(b.doflocs[0]), positions, len(positions) -
                                 (1 if periodic else 0), periodic, "x")
    asm = Assembler(b, dof_map=dof)
    lumped = np.asarray(asm.matrix(mass=1.0).sum(axis=1)).ravel()
    return (sp.diags(1.0 / lumped) @ asm.matrix(advection=np.ones((1,) + asm.dx.shape))).tocsr()


def _positions(vertices, degree):
    """The dof positions along one direction: the vertices, and the midpoints for Q2."""
    if degree == 1:
        return vertices.copy()
    mid = 0.5 * (vertices[:-1] + vertices[1:])
    out = np.empty(2 * vertices.size - 1)
    out[0::2], out[1::2] = vertices, mid
    return out


class ReferenceMesh3D:
    """A hexahedral mesh of the reference layer, its columns and levels.

    Attributes
    ----------
    mesh, basis
        scikit-fem ``MeshHex`` on ``(x, y, s)`` and its Q1/Q2 basis.
    dof_map
        The reduced unknown of each of the basis's dofs (periodic directions identify
        their last plane with their first).
    N, ncol, nlev
        Unknowns of rho (``ncol * nlev``), columns, levels.
    grid
        ``(ncol, nlev)``: the unknown of column ``c``, level ``k``; columns numbered
        ``ix * ncy + iy``.
    ncx, ncy
        Columns along and across the slope; ``x_col``, ``y_col`` their positions.
    col, lev
        The column and level of each unknown.
    ix, iy
        The position indices of each column along and across the slope.
    bed, surface
        The unknowns on ``s = 0`` and ``s = 1`` (one per column).
    bed_mesh, bed_basis, bed_map
        The bed's ``MeshQuad`` on ``(x, y)`` with the Q1/Q2 basis of ``h`` and the
        column of each of its dofs.
    asm, bed_asm
        The pattern-reusing :class:`~pft_fem.fem.assembly.Assembler` of rho (on the
        reduced unknowns) and of ``h`` (on the columns).
    x_dof, y_dof, s_dof
        Reference coordinates of each unknown; ``x_q, y_q, s_q`` of the quadrature points.
    L, area, periodic
        The length along the slope, the bed's area and whether ``x`` is periodic (the
        names the time stepper reads on 2-D and 3-D meshes alike).
    inflow
        The unknowns of the column plane ``x = L_x`` on an open domain (None if periodic).
    """

    def __init__(self, x_vertices, y_vertices, s_vertices, degree: int = 1, *,
                 periodic_x: bool = False, y_boundary: str = "periodic",
                 intorder: int | None = None):
        if degree not in (1, 2):
            raise MeshError(f"degree must be 1 or 2, got {degree!r}")
        if y_boundary not in Y_BOUNDARIES:
            raise MeshError(f"unknown y boundary {y_boundary!r}; valid: "
                            f"{', '.join(map(repr, Y_BOUNDARIES))}")
        xv = _vertices("x_vertices", x_vertices, None)
        yv = _vertices("y_vertices", y_vertices, None)
        sv = _vertices("s_vertices", s_vertices, 1.0)
        self.Lx, self.Ly = float(xv[-1]), float(yv[-1])
        self.degree = degree
        self.periodic_x = bool(periodic_x)
        self.y_boundary = y_boundary
        self.periodic_y = y_boundary == "periodic"
        if (xv.size < 3 and self.periodic_x) or (yv.size < 3 and self.periodic_y):
            raise MeshError("a periodic direction needs at least 2 cells")
        xs, ys, ss = (_positions(v, degree) for v in (xv, yv, sv))
        ncx = xs.size - 1 if self.periodic_x else xs.size
        ncy = ys.size - 1 if self.periodic_y else ys.size
        nlev = ss.size
        if ncx * ncy * nlev > MAX_UNKNOWNS_3D:
            raise MeshError(f"the 3-D mesh would have {ncx * ncy * nlev:,} unknowns of rho "
                            f"({ncx} x {ncy} columns x {nlev} levels); at most "
                            f"{MAX_UNKNOWNS_3D:,} fit one machine's memory")
        self.x_vertices, self.y_vertices, self.s_vertices = xv, yv, sv
        self.mesh = fem.MeshHex.init_tensor(xv, yv, sv)
        elem = fem.ElementHex1() if degree == 1 else fem.ElementHex2()
        self.basis = fem.Basis(self.mesh, elem, intorder=intorder or 2 * degree)
        X = np.asarray(self.basis.doflocs)
        ix = self._index(X[0], xs, ncx, self.periodic_x, "x")
        iy = self._index(X[1], ys, ncy, self.periodic_y, "y")
        il = self._index(X[2], ss, nlev, False, "s")
        self.ncx, self.ncy, self.nlev = ncx, ncy, nlev
        self.ncol = ncx * ncy
        self.N = self.ncol * nlev
        self.dof_map = (ix * ncy + iy) * nlev + il
        self.x_col, self.y_col, self.s_lev = xs[:ncx], ys[:ncy], ss
        self.grid = np.arange(self.N).reshape(self.ncol, nlev)
        self.col = np.repeat(np.arange(self.ncol), nlev)
        self.lev = np.tile(np.arange(nlev), self.ncol)
        self.ix, self.iy = np.divmod(np.arange(self.ncol), ncy)
        self.bed = self.grid[:, 0].copy()
        self.surface = self.grid[:, -1].copy()
        self.bed_mesh = fem.MeshQuad.init_tensor(xv, yv)
        belem = fem.ElementQuad1() if degree == 1 else fem.ElementQuad2()
        self.bed_basis = fem.Basis(self.bed_mesh, belem, intorder=2 * degree + 2)
        B = np.asarray(self.bed_basis.doflocs)
        self.bed_map = (self._index(B[0], xs, ncx, self.periodic_x, "x") * ncy
                        + self._index(B[1], ys, ncy, self.periodic_y, "y"))
        self.asm = Assembler(self.basis, dof_map=self.dof_map)
        self.bed_asm = Assembler(self.bed_basis, dof_map=self.bed_map)
        self.L, self.area, self.periodic = self.Lx, self.Lx * self.Ly, self.periodic_x
        self.x_dof = self.x_col[self.ix][self.col]
        self.y_dof = self.y_col[self.iy][self.col]
        self.s_dof = self.s_lev[self.lev]
        self.x_q, self.y_q, self.s_q = np.asarray(self.basis.global_coordinates())
        self.inflow = (None if self.periodic_x
                       else self.grid[self.ix == ncx - 1].ravel().copy())

    @staticmethod
    def _index(values, positions, count, periodic, name):
        """The index among ``positions`` of each dof coordinate (periodic: the last
        position is the first)."""
        tol = 1e-9 * max(float(positions[-1] - positions[0]), 1.0)
        i = np.clip(np.searchsorted(positions, values - tol), 0, positions.size - 1)
        if np.any(np.abs(positions[i] - values) > tol):
            raise MeshError(f"the dofs do not lie on a tensor grid in {name}")
        return np.where(i == count, 0, i) if periodic else i

    def column_weights(self):
        """Weights ``w`` (one per column) with ``sum(w * f(x_col, y_col))`` the
        tensor trapezoid rule of ``f`` over the bed: the mass ``sum(w * h)``, as in 2-D
        (:meth:`ReferenceMesh.column_weights`) times the width."""
        wx = trapezoid_weights(self.x_col, self.Lx, self.periodic_x)
        wy = trapezoid_weights(self.y_col, self.Ly, self.periodic_y)
        return np.outer(wx, wy).ravel()

    def band_order(self, thickness: bool = True):
        """The unknowns column by column, each column's levels then (with ``thickness``)
        its ``h`` (numbered ``N + column``), the order of
        :meth:`ReferenceMesh.band_order`."""
        if not thickness:
            return self.grid.ravel().copy()
        return np.column_stack([self.grid, self.N + np.arange(self.ncol)]).ravel()

    def column_blocks(self, thickness: bool = True):
        """The column of each unknown (rho, then with ``thickness`` h): the blocks of
        :func:`pft_fem.nonlinear.krylov.krylov`."""
        cols = self.col if not thickness else np.concatenate([self.col, np.arange(self.ncol)])
        return cols.copy()

    def row_blocks(self, thickness: bool = True):
        """The row of columns along the slope (``iy``) of each unknown (rho, then with
        ``thickness`` h): blocks of :func:`pft_fem.nonlinear.krylov.krylov` that each hold
        a 2-D slab ``x``-``s`` at one ``y``, exact for everything that runs along the
        slope (the advection by the flow, the front), with only the transverse coupling
        left to the Krylov iteration."""
        return self.iy[self.column_blocks(thickness)]

    def slope_operators(self):
        """``(Px, Py)``: the column values of ``h`` to its slopes along and across the slope
        at the columns, the 1-D lumped projection of :func:`line_derivative` along each row
        (and each line across) of columns, so that every row's slope along ``x`` is the
        2-D problem's of that row, whatever the other rows hold (a lumped projection on
        the bed's quadrilaterals would average the rows with the consistent mass across
        the slope, a factor (2 + cos k dy)/3 on a mode of wavenumber k)."""
        import scipy.sparse as sp

        xs, ys = (_positions(v, self.degree) for v in (self.x_vertices, self.y_vertices))
        Dx = line_derivative(self.x_vertices, xs, self.degree, self.periodic_x)
        Dy = line_derivative(self.y_vertices, ys, self.degree, self.periodic_y)
        return (sp.kron(Dx, sp.identity(self.ncy)).tocsr(),
                sp.kron(sp.identity(self.ncx), Dy).tocsr())

    def centreline(self, h):
        """The thickness along the row of columns at ``y = 0`` (the centreline of an
        avalanche symmetric about the plane ``y = 0``), shape ``(ncx,)``."""
        return np.asarray(h).reshape(self.ncx, self.ncy)[:, 0]

    def y_uniform(self, rho2d, h2d):
        """Fields uniform across the slope from 2-D ones on the columns ``x_col`` with the
        same levels: ``rho2d`` of shape ``(ncx, nlev)``, ``h2d`` of ``(ncx,)``."""
        rho2d = np.asarray(rho2d, dtype=float)
        h2d = np.asarray(h2d, dtype=float)
        if rho2d.shape != (self.ncx, self.nlev) or h2d.shape != (self.ncx,):
            raise MeshError(f"2-D fields must be ({self.ncx}, {self.nlev}) and "
                            f"({self.ncx},), got {rho2d.shape} and {h2d.shape}")
        return rho2d[self.ix].ravel(), h2d[self.ix]

    def describe(self) -> str:
        el = "Q1" if self.degree == 1 else "Q2"
        return (f"{self.x_vertices.size - 1} x {self.y_vertices.size - 1} x "
                f"{self.s_vertices.size - 1} hex cells, {el}, {self.N} dofs ({self.ncx} x "
                f"{self.ncy} columns x {self.nlev} levels), "
                f"{'periodic' if self.periodic_x else 'open'} in x, {self.y_boundary} in y")


def extruded_mesh(ref2d, y_vertices, y_boundary: str = "periodic") -> ReferenceMesh3D:
    """The 3-D mesh of a 2-D :class:`~pft_fem.avalanche.mesh.ReferenceMesh`'s columns and
    levels, extruded across the slope on ``y_vertices``; a y-uniform field on it is the
    2-D one (:meth:`ReferenceMesh3D.y_uniform`)."""
    return ReferenceMesh3D(ref2d.x_vertices, y_vertices, ref2d.s_vertices, ref2d.degree,
                           periodic_x=ref2d.periodic, y_boundary=y_boundary)
