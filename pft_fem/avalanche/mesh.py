r"""The reference domain :math:`(x, s)\in[0, L]\times[0, 1]` and its meshes.

The physical domain :math:`0 < z < h(x, t)` is the image of the reference
domain under :math:`z = s\,h(x, t)`: the mesh follows the free surface and the
solver works on the fixed reference mesh (so bases and sparsity patterns are
built once).  The mesh must be *columnar*: its nodes lie on vertical lines
shared by all levels, every cell spans one interval between neighbouring
vertex lines, and every vertex line carries the same set of ``s`` levels (a
tensor product of an ``x`` and an ``s`` distribution, possibly graded).  Then
the degrees of freedom of P1/P2 (triangles) or Q1/Q2 (quadrilaterals) form a
tensor grid of columns x levels, on which the velocity column integrals of
Eq. (27) are taken.

Periodicity in ``x`` (``periodic=True``, default) is imposed by renumbering:
the dofs on ``x = L`` are the dofs on ``x = 0``.  An open domain
(``periodic=False``) keeps both end columns: the inflow column ``x = L`` (where
the jammed bed enters a frame moving down the slope) and the outflow column
``x = 0`` (see :class:`~pft_fem.avalanche.problem.OpenBoundaries`).

The columns may be graded in ``x`` (:func:`front_graded_vertices`: fine at a
front, coarse ahead of it and in the tail); the levels may be graded in ``s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import skfem as fem

from ..fem.assembly import Assembler

__all__ = ["ReferenceMesh", "structured_mesh", "load_reference_mesh", "MeshError", "ThicknessMesh",
           "front_graded_vertices", "trapezoid_weights"]


class MeshError(ValueError):
    """A reference mesh that the solver cannot use."""


def _cluster(values, tol):
    """Sorted distinct values of ``values`` (within ``tol``) and the index of each."""
    order = np.argsort(values, kind="stable")
    v = values[order]
    new = np.concatenate([[True], np.diff(v) > tol])
    ids_sorted = np.cumsum(new) - 1
    ids = np.empty_like(ids_sorted)
    ids[order] = ids_sorted
    centers = np.array([v[ids_sorted == k].mean() for k in range(ids_sorted[-1] + 1)])
    return centers, ids


def _elements(kind: str, degree: int):
    if degree not in (1, 2):
        raise MeshError(f"degree must be 1 or 2, got {degree!r}")
    if kind == "tri":
        return fem.ElementTriP1() if degree == 1 else fem.ElementTriP2()
    if kind == "quad":
        return fem.ElementQuad1() if degree == 1 else fem.ElementQuad2()
    raise MeshError(f"unknown cell kind {kind!r}; valid kinds: 'tri', 'quad'")


@dataclass
class ThicknessMesh:
    """1-D mesh of ``[0, L)`` (periodic) or ``[0, L]`` carrying ``h`` (same degree
    as rho)."""

    basis: object
    asm: Assembler
    dof_map: np.ndarray
    x: np.ndarray  # positions of the reduced dofs
    N: int


class ReferenceMesh:
    """A columnar mesh of the reference domain with its periodic dof structure.

    Attributes
    ----------
    mesh, basis, asm
        scikit-fem mesh and basis on ``(x, s)``, and the periodic
        :class:`~pft_fem.assembly.Assembler`.
    N
        Number of (periodic) dofs.
    grid
        ``(ncol, nlev)`` array: reduced dof index of column ``c``, level ``k``.
    x_col, s_lev
        Column positions in ``[0, L)`` and level values in ``[0, 1]``.
    col, lev
        Column and level of each reduced dof.
    bed, surface
        Reduced dofs on ``s = 0`` and ``s = 1``.
    thickness
        :class:`ThicknessMesh` whose dofs coincide with the columns.
    """

    def __init__(self, mesh, L: float, degree: int = 1, intorder: int | None = None,
                 source: str = "structured", periodic: bool = True):
        self.L = float(L)
        self.degree = degree
        self.source = source
        self.periodic = bool(periodic)
        kind = "tri" if isinstance(mesh, fem.MeshTri) else (
            "quad" if isinstance(mesh, fem.MeshQuad) else None)
        if kind is None:
            raise MeshError(f"reference mesh must be triangles or quadrilaterals, got "
                            f"{type(mesh).__name__}")
        self.kind = kind
        p = mesh.p
        tol = 1e-9 * max(self.L, 1.0)
        if abs(p[0].min()) > tol or abs(p[0].max() - self.L) > tol:
            raise MeshError(f"reference mesh must span 0 <= x <= L = {self.L:g}; it spans "
                            f"[{p[0].min():g}, {p[0].max():g}]")
        if abs(p[1].min()) > 1e-9 or abs(p[1].max() - 1.0) > 1e-9:
            raise MeshError(f"reference mesh must span 0 <= s <= 1 in its second coordinate; "
                            f"it spans [{p[1].min():g}, {p[1].max():g}]")
        # vertex columns and levels; every cell within one column interval
        xv, vcol = _cluster(p[0], tol)
        sv, vlev = _cluster(p[1], 1e-9)
        if len(xv) * len(sv) != p.shape[1] or len(np.unique(vcol * len(sv) + vlev)) != p.shape[1]:
            raise MeshError("reference mesh is not columnar: its vertices do not form a tensor "
                            f"grid of vertical lines x levels ({len(xv)} x-positions, "
                            f"{len(sv)} s-levels, {p.shape[1]} vertices)")
        cc = vcol[mesh.t]
        if np.any(cc.max(axis=0) - cc.min(axis=0) != 1):
            raise MeshError("reference mesh is not columnar: some cells do not span exactly one "
                            "interval between neighbouring vertical lines")
        self.mesh = mesh.with_boundaries({"bed": lambda x: x[1] < 1e-9,
                                          "surface": lambda x: x[1] > 1 - 1e-9})
        self.x_vertices = xv
        self.s_vertices = sv
        self.Nx, self.Nz = len(xv) - 1, len(sv) - 1
        elem = _elements(kind, degree)
        self.basis = fem.Basis(self.mesh, elem, intorder=intorder or 2 * degree)
        X = np.asarray(self.basis.doflocs)
        xc, dcol = _cluster(X[0], tol)
        sl, dlev = _cluster(X[1], 1e-9)
        if len(xc) * len(sl) != X.shape[1]:
            raise MeshError("the degrees of freedom of this mesh do not form a tensor grid")
        if self.periodic:  # identify the last column with the first
            ncol = len(xc) - 1
            dcol = np.where(dcol == ncol, 0, dcol)
        else:
            ncol = len(xc)
        red = dcol * len(sl) + dlev  # reduced index ordered column-major
        self.dof_map = red
        self.N = ncol * len(sl)
        self.ncol, self.nlev = ncol, len(sl)
        self.x_col = xc[:-1] if self.periodic else xc
        self.s_lev = sl
        self.grid = np.arange(self.N).reshape(ncol, len(sl))
        self.col = np.repeat(np.arange(ncol), len(sl))
        self.lev = np.tile(np.arange(len(sl)), ncol)
        self.asm = Assembler(self.basis, dof_map=red)
        self.bed = self.grid[:, 0].copy()
        self.surface = self.grid[:, -1].copy()
        self.inflow = None if self.periodic else self.grid[-1].copy()  # the column x = L
        self.s_dof = self.s_lev[self.lev]
        self.x_dof = self.x_col[self.col]
        X_q = np.asarray(self.basis.global_coordinates())  # (2, ne, nq), not wrapped
        self.x_q = X_q[0]
        self.s_q = X_q[1]
        self.thickness = self._thickness_mesh()

    def band_order(self, thickness: bool = True) -> np.ndarray:
        """The unknowns column by column: each column's ``rho`` levels, then (with
        ``thickness``) its ``h`` (numbered ``N + column``).  On an open P1 domain this
        makes the avalanche Jacobian a band about three columns wide (P2: five; a periodic one
        couples the last column to the first as well)."""
        if not thickness:
            return self.grid.ravel().copy()
        return np.column_stack([self.grid, self.N + np.arange(self.ncol)]).ravel()

    def _thickness_mesh(self) -> ThicknessMesh:
        m = fem.MeshLine(self.x_vertices)
        elem = fem.ElementLineP1() if self.degree == 1 else fem.ElementLineP2()
        b = fem.Basis(m, elem, intorder=2 * self.degree + 2)
        X = np.asarray(b.doflocs[0])
        tol = 1e-9 * max(self.L, 1.0)
        # map each 1-D dof to the column at the same x (periodic: x = L -> column 0)
        idx = np.clip(np.searchsorted(self.x_col, X - tol), 0, self.ncol - 1)
        at_end = (np.abs(X - self.L) < tol) & self.periodic
        idx = np.where(at_end, 0, idx)
        if np.any(np.abs(self.x_col[idx] - np.where(at_end, 0.0, X)) > tol):
            raise MeshError("thickness dofs do not coincide with the mesh columns")
        asm = Assembler(b, dof_map=idx)
        return ThicknessMesh(b, asm, idx, self.x_col.copy(), self.ncol)

    @property
    def area(self) -> float:
        """The bed's measure, ``L`` (the name the time stepper reads on 2-D and 3-D
        meshes alike)."""
        return self.L

    @property
    def dx(self):
        """The mean column spacing (the spacing of a uniform mesh)."""
        return self.L / self.Nx

    @property
    def uniform(self) -> bool:
        """Uniformly spaced vertex columns."""
        d = np.diff(self.x_vertices)
        return bool(np.allclose(d, d.mean(), rtol=1e-9, atol=0.0))

    def column_weights(self):
        """Weights ``w`` with ``sum(w * f(x_col))`` the trapezoid rule of ``f`` over the
        domain (periodic: wrapping)."""
        return trapezoid_weights(self.x_col, self.L, self.periodic)

    def physical_points(self, h_col):
        """Physical (x, z) of every reduced dof for column thicknesses ``h_col``."""
        return self.x_dof, self.s_dof * h_col[self.col]

    def describe(self) -> str:
        el = {("tri", 1): "P1", ("tri", 2): "P2", ("quad", 1): "Q1", ("quad", 2): "Q2"}
        d = np.diff(self.x_vertices)
        grading = "" if self.uniform else f", dx {d.min():.3g}..{d.max():.3g}"
        return (f"{self.Nx} x {self.Nz} {self.kind} cells, {el[(self.kind, self.degree)]}, "
                f"{self.N} dofs ({self.ncol} columns x {self.nlev} levels), "
                f"{'periodic' if self.periodic else 'open'}{grading}, {self.source}")


def trapezoid_weights(x, length: float, periodic: bool) -> np.ndarray:
    """Weights of the trapezoid rule on the increasing points ``x`` of ``[0, length]``
    (``periodic``: ``x`` in ``[0, length)``, the last interval wrapping to the first)."""
    if periodic:
        d = np.diff(np.append(x, length))
        return 0.5 * (d + np.roll(d, 1))
    d = np.diff(x)
    w = np.zeros(len(x))
    w[:-1] += 0.5 * d
    w[1:] += 0.5 * d
    return w


def front_graded_vertices(L: float, front: float, dx_front: float, dx_far: float,
                          behind: float, ahead: float, growth: float = 1.1):
    """Vertex positions on ``[0, L]``: spacing ``dx_front`` on
    ``[front - behind, front + ahead]``, growing by the factor ``growth`` per cell away
    from it up to ``dx_far``.  The spacings are scaled slightly so that the vertices
    end exactly on 0 and ``L``."""
    if not (0 < dx_front <= dx_far) or growth < 1.0:
        raise MeshError(f"front grading needs 0 < dx_front <= dx_far and growth >= 1, got "
                        f"dx_front = {dx_front:g}, dx_far = {dx_far:g}, growth = {growth:g}")
    a, b = max(front - behind, 0.0), min(front + ahead, L)
    if not 0.0 <= a < b <= L:
        raise MeshError(f"the fine window [{a:g}, {b:g}] is not inside [0, {L:g}]")

    def side(length):
        """Spacings from the window outwards over ``length``."""
        out, d, total = [], dx_front, 0.0
        while total < length - 1e-12:
            d = min(d * growth, dx_far)
            out.append(d)
            total += d
        if out:
            out = list(np.array(out) * length / total)
        return out

    n_mid = max(1, int(round((b - a) / dx_front)))
    mid = [(b - a) / n_mid] * n_mid
    steps = side(a)[::-1] + mid + side(L - b)
    x = np.concatenate([[0.0], np.cumsum(steps)])
    x[-1] = L
    return x


def structured_mesh(L: float, Nx: int, Nz: int, kind: str = "tri", degree: int = 1,
                    s_levels=None, intorder=None, periodic: bool = True,
                    x_vertices=None) -> ReferenceMesh:
    """Structured ``Nx x Nz`` reference mesh; ``s_levels`` (increasing, 0 to 1) grades it
    in depth, ``x_vertices`` (increasing, 0 to L; replaces ``Nx``) along the slope."""
    if x_vertices is not None:
        xs = np.asarray(x_vertices, float)
        if abs(xs[0]) > 1e-12 or abs(xs[-1] - L) > 1e-9 * max(L, 1) or np.any(np.diff(xs) <= 0):
            raise MeshError(f"x_vertices must increase from 0 to L = {L:g}")
        Nx = len(xs) - 1
    if Nx < 2 or Nz < 1:
        raise MeshError(f"need Nx >= 2 and Nz >= 1, got Nx = {Nx}, Nz = {Nz}")
    if x_vertices is None:
        xs = np.linspace(0.0, L, Nx + 1)
    ss = np.linspace(0.0, 1.0, Nz + 1) if s_levels is None else np.asarray(s_levels, float)
    if ss[0] != 0.0 or ss[-1] != 1.0 or np.any(np.diff(ss) <= 0):
        raise MeshError("s_levels must increase from 0 to 1")
    if kind == "tri":
        m = fem.MeshTri.init_tensor(xs, ss)
    elif kind == "quad":
        m = fem.MeshQuad.init_tensor(xs, ss)
    else:
        raise MeshError(f"unknown cell kind {kind!r}; valid kinds: 'tri', 'quad'")
    return ReferenceMesh(m, L, degree, intorder, source=f"structured {kind}", periodic=periodic)


def _read_meshio(path: Path):
    """``meshio.read(path)``, or a :class:`MeshError` naming the file.  meshio reports
    an unreadable file by printing and calling ``sys.exit(1)``: its output is kept for
    the message and the exit is stopped here."""
    import contextlib
    import io

    import meshio

    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            return meshio.read(path)
    except (Exception, SystemExit) as e:  # meshio raises many kinds, or exits
        why = [line.strip().removeprefix("Error:").strip()
               for line in said.getvalue().splitlines() if line.strip()]
        if not isinstance(e, SystemExit) and str(e).strip():
            why.append(f"{type(e).__name__}: {' '.join(str(e).split())}")
        text = "; ".join(dict.fromkeys(why)) or type(e).__name__
        text = text if len(text) <= 300 else text[:297] + "..."
        raise MeshError(f"cannot read mesh file {path}: {text} (not a mesh meshio can read, "
                        "or a damaged copy)") from None


def _mesh_file(path: Path) -> Path:
    """``path`` if it is a regular file, else a :class:`MeshError` saying what it is."""
    from ..io import regular_file

    regular_file(path, "mesh file", MeshError)
    return path


def _mesh_arrays(mio, path: Path):
    """``(points (n, 2), cell type, cells)`` of a meshio mesh: finite points in at least
    two coordinates and triangles or quads that index them; else a :class:`MeshError`."""
    try:
        pts = np.array(mio.points, dtype=float)
    except (TypeError, ValueError) as e:
        raise MeshError(f"{path}: its points are not numbers ({e})") from None
    if pts.ndim != 2 or pts.shape[0] == 0 or pts.shape[1] < 2:
        raise MeshError(f"{path}: no points in two coordinates (points of shape "
                        f"{pts.shape})")
    pts = pts[:, :2].copy()
    if not np.all(np.isfinite(pts)):
        raise MeshError(f"{path}: some point coordinates are not finite numbers")
    cells = [c for c in mio.cells if c.type in ("triangle", "quad")]
    if not cells:
        raise MeshError(f"{path}: no triangle or quad cells")
    data = np.asarray(cells[0].data)
    if (data.ndim != 2 or data.size == 0 or not np.issubdtype(data.dtype, np.integer)
            or data.min() < 0 or data.max() >= len(pts)):
        raise MeshError(f"{path}: its {cells[0].type} cells do not index its {len(pts)} "
                        "points")
    return pts, cells[0].type, data


def _check_edges(pts, cells, path: Path):
    """Each edge of the cells is shared by two cells, or lies on the rectangle's side
    and belongs to one: an edge of three cells is an overlap, an inner edge of one a
    hole (together they can keep the areas' sum)."""
    edges = np.sort(np.stack([cells, np.roll(cells, -1, axis=1)], axis=2).reshape(-1, 2),
                    axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    if np.any(count > 2):
        raise MeshError(f"{path}: an edge shared by {int(count.max())} cells: the cells "
                        "overlap (a damaged mesh)")
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    tol = 1e-9 * np.maximum(hi - lo, 1e-300)
    ends = pts[uniq[count == 1]]  # (edges, 2 ends, 2 coordinates)
    on_side = np.zeros(len(ends), bool)
    for d in range(2):
        for v in (lo[d], hi[d]):
            on_side |= np.all(np.abs(ends[:, :, d] - v) <= tol[d], axis=1)
    if not np.all(on_side):
        x, y = ends[~on_side][0].mean(axis=0)
        raise MeshError(f"{path}: an inner edge of a single cell near ({x:.6g}, {y:.6g}): "
                        "the cells leave a hole or overlap there (a damaged mesh)")


def _check_cover(pts, cells, path: Path):
    """The cells cover their bounding rectangle once: no cell repeated, none of zero
    area, their areas summing to the rectangle's (a cell missing leaves a hole, one
    repeated or overlapping counts twice); else a :class:`MeshError`."""
    key = np.sort(cells, axis=1)
    n_unique = len(np.unique(key, axis=0))
    if n_unique < len(cells):
        raise MeshError(f"{path}: {len(cells) - n_unique} cell(s) repeated (the same "
                        "vertices listed twice): a damaged mesh")
    x, y = pts[cells, 0], pts[cells, 1]  # (cells, corners): the shoelace formula
    area = 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y,
                               axis=1))
    box = np.ptp(pts[:, 0]) * np.ptp(pts[:, 1])
    if not box > 0 or np.any(area <= 1e-12 * box):
        raise MeshError(f"{path}: a cell of zero area (or all points on one line): a "
                        "damaged mesh")
    _check_edges(pts, cells, path)
    total = float(np.sum(area))
    if abs(total - box) > 1e-9 * box:
        what = "leave holes" if total < box else "overlap"
        raise MeshError(f"{path}: the cells {what}: their areas sum to {total:.10g}, the "
                        f"domain's is {box:.10g} (a cell missing, or listed twice, or "
                        "points moved): a damaged mesh")


def load_reference_mesh(path, L: float, degree: int = 1, intorder=None,
                        periodic: bool = True, max_cells: int | None = None) -> ReferenceMesh:
    """Read a reference mesh file with meshio (triangles or quads).

    The file's first coordinate may span ``[0, 1]`` (scaled to ``[0, L]``) or
    ``[0, L]``; the second coordinate is ``s`` in ``[0, 1]``.  A file that is missing,
    not a regular file, unreadable, damaged, without usable cells or with more than
    ``max_cells`` is a :class:`MeshError` naming it.
    """
    import meshio
    from skfem.io.meshio import from_meshio

    path = _mesh_file(Path(path))
    pts, kind, data = _mesh_arrays(_read_meshio(path), path)
    if max_cells is not None and len(data) > max_cells:
        raise MeshError(f"{path}: {len(data):,} cells, more than the limit of {max_cells:,}")
    xmax = pts[:, 0].max()
    if abs(xmax - 1.0) < 1e-9 and abs(L - 1.0) > 1e-9:
        pts[:, 0] *= L
    _check_cover(pts, data, path)
    mio = meshio.Mesh(pts, [(kind, data)])
    try:
        m = from_meshio(mio)
    except Exception as e:
        raise MeshError(f"{path}: cannot convert to a scikit-fem mesh: {e}") from None
    return ReferenceMesh(m, L, degree, intorder, source=f"file {path.name}", periodic=periodic)
