r"""Steady chute flow: the discretized 1-D problem at one slope.

The order-parameter equation (21) is solved on the scaled depth
:math:`s = z/h \in [0, 1]` (see :mod:`pft_fem.fem.forms.steady`) with P1 or P2
elements of the cached :func:`~pft_fem.fem.line.line_space` and Newton's
method.  The depth ``h`` enters as a parameter, so profiles can be continued
in ``h`` (:mod:`pft_fem.steady.continuation`).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg as sla

from ..fem import line_space, set_dirichlet_rows
from ..fem.forms.steady import steady_dh_terms, steady_jacobian_terms, steady_residual_terms
from ..nonlinear import NewtonResult, newton_direct
from ..params import (
    Material,
    ParameterError,
    Scales,
    SoftGrainLaw,
    Spec,
    check_slope,
    check_value,
)
from .velocity import ColumnIntegrals, make_fluid_law

__all__ = ["ChuteProblem", "default_elements", "MAX_ELEMENTS"]

#: above this many unknowns the stability eigenvalue is found by sparse shift-invert
#: Lanczos (dense eigh needs 16 n^2 bytes, 6.4 GB at n = 20 000, and seconds from n = 3000;
#: the two agree to 1e-9: tests/test_steady_deep.py)
DENSE_EIGEN_MAX = 1000
MAX_ELEMENTS = 200_000  # a 1-D profile with more elements is a typo, not a request


def default_elements(h: float, degree: int = 2, l_over_d: float = 1.0) -> int:
    """Number of elements for a profile of depth ``h`` (grains).

    P2: element size at most 0.06 l (``U_f`` within 1e-8 of a 4x finer mesh over
    the Fig. 7 family: ``python benchmarks/run.py steady``); P1: 0.05 l.  At least 16,
    rounded up to a multiple of 16 (of 32 above 128, of 64 above 512) so that
    profiles of similar depths share one cached space (:func:`~pft_fem.fem.line_space`)."""
    dz = (0.06 if degree == 2 else 0.05) * l_over_d
    n = max(16, int(math.ceil(h / dz)))
    step = 16 if n <= 128 else (32 if n <= 512 else 64)
    return int(math.ceil(n / step) * step)


class ChuteProblem:
    r"""The discretized steady problem at one slope.

    Parameters
    ----------
    slope
        :math:`\tan\varphi`.
    material, scales
        Model parameters (defaults: the paper's sand on velvet, ``l = d``).
    degree
        1 or 2 (P1 or P2 Lagrange elements).
    n_elements
        Elements on ``[0, 1]`` in the scaled depth ``s = z/h``.
    fluid_law
        ``None`` for Eq. (26) or a :class:`~pft_fem.params.SoftGrainLaw` for Eq. (19).
    source
        Optional ``source(z, h) -> array`` added to Eq. (21) as
        :math:`\lambda^2\rho'' - (\rho-1)f = -S` (manufactured solutions).
    """

    def __init__(self, slope, material: Material | None = None, degree: int = 2,
                 n_elements: int = 64, scales: Scales | None = None,
                 fluid_law: SoftGrainLaw | None = None, source=None, intorder: int | None = None):
        self.slope = check_slope(slope)
        self.material = material or Material()
        self.scales = scales or Scales()
        if degree not in (1, 2) or isinstance(degree, bool):
            raise ParameterError(f"degree must be 1 or 2, got {degree!r}")
        self.degree = int(degree)
        self.n_elements = check_value("", "n_elements", n_elements,
                                      Spec("int", 2, MAX_ELEMENTS))
        self.lam2 = self.scales.l_over_d ** 2
        self.fluid_law_params = fluid_law
        self.law = make_fluid_law(self.material, fluid_law)
        self.source = source
        sp_ = line_space(self.degree, self.n_elements, intorder)
        self.space = sp_
        self.asm = sp_.asm
        self.basis = sp_.basis
        self.N = sp_.N
        self.bed, self.top = sp_.bed, sp_.top
        self.s, self.order, self.s_q, self.free = sp_.s, sp_.order, sp_.s_q, sp_.free
        self.vertices = sp_.vertices
        self._loc_K = self.lam2 * sp_.loc_stiffness
        self.columns = ColumnIntegrals(sp_, self.material, self.law)

    @property
    def line(self):
        """Point evaluation of dof vectors: ``problem.line(x, s)``."""
        return self.space

    # -- residual and Jacobian -----------------------------------------------
    def _source_q(self, h):
        if self.source is None:
            return None
        return np.asarray(self.source(self.s_q * h, h), dtype=float)

    def _local_jacobian(self, rho, h):
        rq = self.asm.values(rho)
        mass, _ = steady_jacobian_terms(rq, h, self.slope, self.material, self.lam2)
        return self._loc_K + self.asm.local_matrices(mass=mass)

    def residual(self, rho, h):
        rq = self.asm.values(rho)
        dq = self.asm.gradients(rho)[0]
        val, grd = steady_residual_terms(rq, dq, h, self.slope, self.material, self.lam2,
                                         self._source_q(h))
        R = self.asm.vector(value=val, grad=grd[None])
        R[self.bed] = rho[self.bed] - 1.0
        return R

    def jacobian(self, rho, h):
        """The Jacobian as a CSR matrix (bed row: identity)."""
        return set_dirichlet_rows(self.asm.from_local(self._local_jacobian(rho, h)),
                                  self.space.bed_positions)

    def banded_jacobian(self, rho, h):
        """The Jacobian in LAPACK banded storage of the natural ordering."""
        return self.space.banded(self._local_jacobian(rho, h))

    def dresidual_dh(self, rho, h, eps: float = 0.0):
        r""":math:`\partial R/\partial h` (zero in the Dirichlet row).

        Exact for problems without a source; with a source it is taken by a
        central difference of step ``eps`` (default ``1e-6 h``)."""
        rq = self.asm.values(rho)
        if self.source is None:
            R = self.asm.vector(value=steady_dh_terms(rq, h, self.slope, self.material))
        else:
            e = eps or 1e-6 * h
            R = (self.residual(rho, h + e) - self.residual(rho, h - e)) / (2 * e)
        R[self.bed] = 0.0
        return R

    def _banded_solve(self, ab, rhs):
        sp_ = self.space
        x = sla.solve_banded((sp_.band, sp_.band), ab, rhs[sp_.order], overwrite_ab=True,
                             check_finite=False)
        return x[sp_.inverse]

    def solve(self, h, guess, **newton_options) -> NewtonResult:
        """Newton solve at depth ``h`` from the dof vector ``guess``."""
        x0 = np.array(guess, dtype=float)
        x0[self.bed] = 1.0
        opts = {"atol": 1e-12, "xtol": 1e-13, "maxiter": 40, "solve": self._banded_solve}
        opts.update(newton_options)
        return newton_direct(lambda x: self.residual(x, h), lambda x: self.banded_jacobian(x, h),
                             x0, what=f"steady profile (slope {self.slope:g}, h = {h:g})",
                             **opts)

    def tangent(self, rho, h):
        r""":math:`d\rho/dh` along the branch through ``(rho, h)``."""
        return self._banded_solve(self.banded_jacobian(rho, h), -self.dresidual_dh(rho, h))

    # -- analysis --------------------------------------------------------------
    def mass_matrix(self):
        return self.asm.from_local(self.space.loc_mass)

    def eigenvalues(self, rho, h, k: int = 1):
        r"""Leading ``k`` eigenvalues of the linearized operator
        :math:`\lambda^2\partial_z^2 - \partial_\rho[(\rho-1)f]` about ``rho``
        (with :math:`\phi(0)=0`, :math:`\phi'(h)=0`), in units of :math:`1/\tau`,
        largest first."""
        A = self.asm.from_local(self._local_jacobian(rho, h))
        M = self.mass_matrix() * (h * h)
        f = self.free
        Af, Mf = A[f][:, f], M[f][:, f]
        if len(f) <= DENSE_EIGEN_MAX:
            w = sla.eigh(Af.toarray(), Mf.toarray(), eigvals_only=True,
                         subset_by_index=[0, k - 1])
            return -w
        return -self._lowest_sparse(Af.tocsc(), Mf.tocsc(), rho, h, k)

    def _lowest_sparse(self, A, M, rho, h, k):
        """The ``k`` lowest eigenvalues of ``A x = w M x`` by shift-invert Lanczos about
        a shift below them all: the stiffness part is positive and the reaction part's
        Rayleigh quotient is at least its least quadrature value (the mass matrix uses
        the same quadrature), so ``w >= min c`` and the eigenvalues nearest a shift
        below that are the lowest."""
        from scipy.sparse.linalg import eigsh

        reaction, _ = steady_jacobian_terms(self.asm.values(rho), h, self.slope,
                                            self.material, self.lam2)
        low = float(np.min(reaction)) / (h * h)
        shift = low - max(1.0, 0.1 * abs(low))
        w = eigsh(A, k=k, M=M, sigma=shift, which="LM", return_eigenvectors=False)
        return np.sort(w)

    def dof_values_from(self, func):
        """Dof vector of the nodal interpolant of ``func(s)``."""
        return np.asarray(func(self.s), dtype=float)
