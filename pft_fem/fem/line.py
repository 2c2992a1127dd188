r"""The 1-D finite-element space on the scaled depth :math:`s\in[0, 1]`.

Every steady problem (and the dispersion analysis) of a given degree and
element count shares one mesh, basis, assembler, sparsity pattern and band
structure, so :func:`line_space` builds them once and keeps them (a cold
call of :func:`~pft_fem.steady.profile.steady_profile` then only assembles).

Point evaluation (:class:`PointEvaluator`) uses the element's own reference
basis (``Element.lbasis``, sampled once and stored as polynomial coefficients)
with the element found by bisection on the sorted vertices: scikit-fem's
``CellBasis.probes`` does the same for any mesh but costs about a millisecond
per call to locate the points, too slow for the static-layer iteration that
evaluates one point at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import skfem as fem

from .assembly import Assembler

__all__ = ["LineSpace", "line_space", "PointEvaluator"]


class PointEvaluator:
    """Values at points ``s`` of finite-element functions on a :class:`LineSpace`.

    ``PointEvaluator(space, s)(x)`` evaluates the function with dofs ``x`` at the
    fixed points ``s`` (any shape); build it once and apply it many times."""

    def __init__(self, space: LineSpace, s):
        s = np.asarray(s, dtype=float)
        self.shape = s.shape
        flat = s.ravel()
        v = space.vertices
        e = np.clip(np.searchsorted(v, flat, side="right") - 1, 0, space.n_elements - 1)
        a, b = space.p0[e], space.p1[e]
        xi = (flat - a) / (b - a)
        C = space.shape_coeffs  # Horner in xi, all local functions at once
        w = np.broadcast_to(C[:, -1], (len(xi), C.shape[0])).copy()
        for k in range(C.shape[1] - 2, -1, -1):
            w *= xi[:, None]
            w += C[:, k]
        self.idx = space.element_dofs[e]  # (npts, nloc)
        self.w = w
        self.flat_idx = self.idx.reshape(self.shape + (space.nloc,))
        self.flat_w = w.reshape(self.shape + (space.nloc,))

    def __call__(self, x):
        return np.sum(np.asarray(x)[self.flat_idx] * self.flat_w, axis=-1)


@dataclass(frozen=True, eq=False)
class LineSpace:
    r"""P1/P2 space on ``n_elements`` equal elements of :math:`s\in[0, 1]`.

    Attributes: the scikit-fem ``mesh``, ``basis`` and ``element``, the
    :class:`~pft_fem.fem.assembly.Assembler` ``asm``, the bed and surface dofs,
    the dof positions ``s`` and their sorted ``order``, the unit stiffness and
    mass element matrices, and the banded layout of the natural ordering."""

    degree: int
    n_elements: int
    vertices: np.ndarray
    mesh: object
    element: object
    basis: object
    asm: Assembler
    bed: int
    top: int
    s: np.ndarray
    order: np.ndarray
    inverse: np.ndarray
    free: np.ndarray
    loc_stiffness: np.ndarray  # int phi_i' phi_j' ds per element
    loc_mass: np.ndarray  # int phi_i phi_j ds per element
    s_q: np.ndarray
    band: int
    band_local: np.ndarray
    band_bed_row: np.ndarray
    band_bed_diag: int
    bed_positions: tuple
    p0: np.ndarray
    p1: np.ndarray
    element_dofs: np.ndarray
    nloc: int
    shape_coeffs: np.ndarray  # (nloc, degree + 1): reference basis as polynomials in xi
    cache: dict = field(default_factory=dict, repr=False)  # rules built on this space

    @property
    def N(self) -> int:
        return self.asm.N

    def evaluator(self, s) -> PointEvaluator:
        return PointEvaluator(self, s)

    def __call__(self, x, s):
        """Values of the function with dofs ``x`` at the points ``s``."""
        return PointEvaluator(self, s)(x)

    def banded(self, loc) -> np.ndarray:
        """Element matrices ``(ne, nloc, nloc)`` in LAPACK banded storage of the
        natural ordering, with the bed row replaced by the identity row."""
        u, N = self.band, self.N
        ab = np.bincount(self.band_local, loc.ravel(), minlength=(2 * u + 1) * N)
        ab[self.band_bed_row] = 0.0
        ab[self.band_bed_diag] = 1.0
        return ab.reshape(2 * u + 1, N)


@lru_cache(maxsize=64)
def line_space(degree: int, n_elements: int, intorder: int | None = None) -> LineSpace:
    """The (cached) space of ``degree`` 1 or 2 on ``n_elements`` elements of [0, 1]."""
    if degree not in (1, 2):
        raise ValueError(f"degree must be 1 or 2, got {degree!r}")
    vertices = np.linspace(0.0, 1.0, n_elements + 1)
    mesh = fem.MeshLine(vertices).with_boundaries(
        {"bed": lambda x: x[0] < 1e-12, "surface": lambda x: x[0] > 1.0 - 1e-12})
    elem = fem.ElementLineP1() if degree == 1 else fem.ElementLineP2()
    basis = fem.Basis(mesh, elem, intorder=intorder or 2 * degree + 2)
    asm = Assembler(basis)
    N = asm.N
    bed = int(np.asarray(basis.get_dofs("bed")).ravel()[0])
    top = int(np.asarray(basis.get_dofs("surface")).ravel()[0])
    s = np.asarray(basis.doflocs[0], dtype=float)
    order = np.argsort(s, kind="stable")
    inv = np.empty(N, dtype=np.int64)
    inv[order] = np.arange(N)
    d = inv[asm.dofs]  # (ne, nloc) natural indices
    u = int(np.max(d.max(axis=1) - d.min(axis=1)))
    ei = np.broadcast_to(d[:, :, None], d.shape + (d.shape[1],))
    ej = np.broadcast_to(d[:, None, :], d.shape + (d.shape[1],))
    band_local = ((u + ei - ej) * N + ej).ravel()
    ib = inv[bed]
    band_bed_row = np.array([(u + ib - j) * N + j for j in range(max(0, ib - u),
                                                                  min(N, ib + u + 1))])
    t = mesh.t
    p = mesh.p[0]
    xs = np.linspace(0.0, 1.0, degree + 1)
    vander = xs[:, None] ** np.arange(degree + 1)[None, :]
    samples = np.stack([elem.lbasis(xs[None], i)[0] for i in range(asm.nloc)])  # (nloc, p+1)
    shape_coeffs = np.linalg.solve(vander, samples.T).T
    return LineSpace(
        degree=degree, n_elements=n_elements, vertices=vertices, mesh=mesh, element=elem,
        basis=basis, asm=asm, bed=bed, top=top, s=s, order=order, inverse=inv,
        free=np.setdiff1d(np.arange(N), [bed]),
        loc_stiffness=asm.local_matrices(diffusion=1.0), loc_mass=asm.local_matrices(mass=1.0),
        s_q=asm.values(s), band=u, band_local=band_local, band_bed_row=band_bed_row,
        band_bed_diag=int(u * N + ib), bed_positions=asm.row_positions([bed]),
        p0=p[t[0]], p1=p[t[1]], element_dofs=np.asarray(basis.element_dofs).T.copy(),
        nloc=asm.nloc, shape_coeffs=shape_coeffs)
