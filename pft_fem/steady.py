r"""Steady chute flow: the 1-D finite-element problem and its profiles.

The order-parameter equation (21) is solved on the scaled depth
:math:`s = z/h \in [0, 1]` (see :mod:`pft_fem.forms`) with P1 or P2 elements
on a scikit-fem ``MeshLine`` and Newton's method.  The depth ``h`` enters as
a parameter, so profiles can be continued in ``h`` (:mod:`pft_fem.continuation`).

Velocities follow from Eqs. (26)-(28) (:mod:`pft_fem.velocity`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.linalg as sla
import skfem as fem

from .assembly import Assembler
from .forms import steady_jacobian_terms, steady_residual_terms
from .material import Material, Scales, SoftGrainLaw, angle_from_slope, check_slope
from .newton import ConvergenceError, NewtonResult, newton
from .stability import FirstIntegral, NoFlowError
from .velocity import ColumnIntegrals, LineFunction, make_fluid_law

__all__ = [
    "ChuteProblem",
    "SteadyProfile",
    "steady_profile",
    "default_elements",
    "BRANCHES",
]

BRANCHES = ("fluidized", "weak")


def default_elements(h: float, degree: int = 2, l_over_d: float = 1.0) -> int:
    """Number of elements for a profile of depth ``h`` (grains).

    P2: element size 0.06 l (``U_f`` within 1e-8 of a 4x finer mesh over the
    Fig. 7 family, see
    ``benchmarks/steady.py``); P1: 0.05 l.  At least 16 elements.
    """
    dz = (0.06 if degree == 2 else 0.05) * l_over_d
    return max(16, int(math.ceil(h / dz)))


def _check_int(name, value, low):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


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
        ``None`` for Eq. (26) or a :class:`~pft_fem.material.SoftGrainLaw` for Eq. (19).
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
        if degree not in (1, 2):
            raise ValueError(f"degree must be 1 or 2, got {degree!r}")
        self.degree = degree
        self.n_elements = _check_int("n_elements", n_elements, 2)
        self.lam2 = self.scales.l_over_d ** 2
        self.fluid_law_params = fluid_law
        self.law = make_fluid_law(self.material, fluid_law)
        self.source = source
        self.vertices = np.linspace(0.0, 1.0, self.n_elements + 1)
        mesh = fem.MeshLine(self.vertices).with_boundaries(
            {"bed": lambda x: x[0] < 1e-12, "surface": lambda x: x[0] > 1.0 - 1e-12})
        elem = fem.ElementLineP1() if degree == 1 else fem.ElementLineP2()
        self.basis = fem.Basis(mesh, elem, intorder=intorder or 2 * degree + 2)
        self.asm = Assembler(self.basis)
        self.N = self.asm.N
        self.bed = int(np.asarray(self.basis.get_dofs("bed")).ravel()[0])
        self.top = int(np.asarray(self.basis.get_dofs("surface")).ravel()[0])
        self.s = np.asarray(self.basis.doflocs[0], dtype=float)
        self.order = np.argsort(self.s, kind="stable")
        self.s_q = self.asm.values(self.s)
        self.free = np.setdiff1d(np.arange(self.N), [self.bed])
        loc_K = self.asm.local_matrices(diffusion=self.lam2)
        self._loc_K = loc_K
        self._loc_M = self.asm.local_matrices(mass=1.0)
        row = slice(self.asm._indptr[self.bed], self.asm._indptr[self.bed + 1])
        cols = self.asm._indices[row]
        self._bed_row = row
        self._bed_diag = row.start + int(np.nonzero(cols == self.bed)[0][0])
        self.line = LineFunction(self.vertices, self.basis.element_dofs, degree)
        self.columns = ColumnIntegrals(self.line, self.material, self.law)
        # banded storage of the Jacobian in the natural (sorted in s) ordering
        inv = np.empty(self.N, dtype=np.int64)
        inv[self.order] = np.arange(self.N)
        self._inv = inv
        # element matrices scattered straight into banded storage
        d = inv[self.asm.dofs]  # (ne, nloc) natural indices
        self._band = u = int(np.max(d.max(axis=1) - d.min(axis=1)))
        ei = np.broadcast_to(d[:, :, None], d.shape + (d.shape[1],))
        ej = np.broadcast_to(d[:, None, :], d.shape + (d.shape[1],))
        self._band_local = ((u + ei - ej) * self.N + ej).ravel()
        ib = inv[self.bed]
        self._band_bed_row = np.array([(u + ib - j) * self.N + j
                                       for j in range(max(0, ib - u), min(self.N, ib + u + 1))])
        self._band_bed_diag = u * self.N + ib

    # -- residual and Jacobian -----------------------------------------------
    def _source_q(self, h):
        if self.source is None:
            return None
        return np.asarray(self.source(self.s_q * h, h), dtype=float)

    def residual(self, rho, h):
        rq = self.asm.values(rho)
        dq = self.asm.gradients(rho)[0]
        val, grd = steady_residual_terms(rq, dq, h, self.slope, self.material, self.lam2,
                                         self._source_q(h))
        R = self.asm.vector(value=val, grad=grd[None])
        R[self.bed] = rho[self.bed] - 1.0
        return R

    def jacobian(self, rho, h):
        rq = self.asm.values(rho)
        mass, _ = steady_jacobian_terms(rq, h, self.slope, self.material, self.lam2)
        loc = self._loc_K + self.asm.local_matrices(mass=mass)
        J = self.asm.from_local(loc)
        J.data[self._bed_row] = 0.0
        J.data[self._bed_diag] = 1.0
        return J

    def dresidual_dh(self, rho, h, eps: float = 0.0):
        r""":math:`\partial R/\partial h` (zero in the Dirichlet row).

        Exact for problems without a source; with a source it is taken by a
        central difference of step ``eps`` (default ``1e-6 h``)."""
        rq = self.asm.values(rho)
        if self.source is None:
            from .forms import steady_dh_terms

            R = self.asm.vector(value=steady_dh_terms(rq, h, self.slope, self.material))
        else:
            e = eps or 1e-6 * h
            R = (self.residual(rho, h + e) - self.residual(rho, h - e)) / (2 * e)
        R[self.bed] = 0.0
        return R

    def banded_jacobian(self, rho, h):
        """The Jacobian in LAPACK banded storage of the natural ordering."""
        rq = self.asm.values(rho)
        mass, _ = steady_jacobian_terms(rq, h, self.slope, self.material, self.lam2)
        loc = self._loc_K + self.asm.local_matrices(mass=mass)
        u = self._band
        ab = np.bincount(self._band_local, loc.ravel(), minlength=(2 * u + 1) * self.N)
        ab[self._band_bed_row] = 0.0
        ab[self._band_bed_diag] = 1.0
        return ab.reshape(2 * u + 1, self.N)

    def _banded_solve(self, ab, rhs):
        x = sla.solve_banded((self._band, self._band), ab, rhs[self.order],
                             overwrite_ab=True, check_finite=False)
        return x[self._inv]

    def solve(self, h, guess, **newton_options) -> NewtonResult:
        """Newton solve at depth ``h`` from the dof vector ``guess``."""
        x0 = np.array(guess, dtype=float)
        x0[self.bed] = 1.0
        opts = {"atol": 1e-12, "xtol": 1e-13, "maxiter": 40, "solve": self._banded_solve}
        opts.update(newton_options)
        return newton(lambda x: self.residual(x, h), lambda x: self.banded_jacobian(x, h), x0,
                      what=f"steady profile (slope {self.slope:g}, h = {h:g})", **opts)

    def tangent(self, rho, h):
        r""":math:`d\rho/dh` along the branch through ``(rho, h)``."""
        return self._banded_solve(self.banded_jacobian(rho, h), -self.dresidual_dh(rho, h))

    # -- analysis --------------------------------------------------------------
    def mass_matrix(self):
        return self.asm.from_local(self._loc_M)

    def eigenvalues(self, rho, h, k: int = 1):
        r"""Leading ``k`` eigenvalues of the linearized operator
        :math:`\lambda^2\partial_z^2 - \partial_\rho[(\rho-1)f]` about ``rho``
        (with :math:`\phi(0)=0`, :math:`\phi'(h)=0`), in units of :math:`1/\tau`,
        largest first."""
        rq = self.asm.values(rho)
        mass, _ = steady_jacobian_terms(rq, h, self.slope, self.material, self.lam2)
        A = self.asm.from_local(self._loc_K + self.asm.local_matrices(mass=mass))
        M = self.mass_matrix() * (h * h)
        f = self.free
        Af = A[f][:, f].toarray()
        Mf = M[f][:, f].toarray()
        w = sla.eigh(Af, Mf, eigvals_only=True, subset_by_index=[0, k - 1])
        return -w

    def dof_values_from(self, func):
        """Dof vector of the nodal interpolant of ``func(s)``."""
        return np.asarray(func(self.s), dtype=float)

    def profile(self, rho, h, branch: str | None, result: NewtonResult | None = None,
                static_fraction: float = 0.1) -> SteadyProfile:
        """Package a solution as a :class:`SteadyProfile` with all derived quantities."""
        cols = self.columns.evaluate(rho, h, self.slope)
        vv = cols["v_vertices"]
        sd = self.s[self.order]
        vel = self.columns.velocity_at(rho, sd, h, self.slope, vv, cache_key="dofs")
        Vs = float(vv[-1])
        Uf = float(cols["mean"])
        z_stat = self.columns.static_layer(rho, h, self.slope, vv, static_fraction)
        cos_phi = cols["cos_phi"]
        return SteadyProfile(
            h=float(h), slope=self.slope, material=self.material, scales=self.scales,
            degree=self.degree, n_elements=self.n_elements, branch=branch,
            z=sd * h, rho=np.asarray(rho)[self.order].copy(), velocity=vel,
            surface_value=float(rho[self.top]), flux=float(cols["flux"]), mean_velocity=Uf,
            surface_velocity=Vs, velocity_ratio=Uf / Vs if Vs > 0 else math.nan,
            static_layer=float(z_stat), froude=Uf / math.sqrt(h * cos_phi),
            fluid_law=self.law.name, newton=result, _problem=self, _dofs=np.array(rho),
        )


@dataclass(frozen=True, eq=False)
class SteadyProfile:
    r"""A steady flowing profile and its derived quantities.

    Lengths are in grains, velocities in :math:`\sqrt{gd}`.

    Attributes
    ----------
    z, rho, velocity
        Depth coordinates of the dofs (sorted, ``0`` at the bed), order
        parameter and downslope velocity there.
    surface_value
        :math:`\bar\rho = \rho(h)`.
    flux, mean_velocity, surface_velocity, velocity_ratio
        :math:`J`, :math:`U_f = J/h`, :math:`V_s = v(h)`, :math:`r = U_f/V_s`.
    static_layer
        :math:`z_{stat}` where :math:`v = 0.1\,V_s` (Sec. IV.B).
    froude
        :math:`Fr = U_f/\sqrt{h\cos\varphi}`.
    newton
        The :class:`~pft_fem.newton.NewtonResult` of the solve (iterations,
        residual history).
    eigenvalue, stable
        Leading eigenvalue of the linearized operator (units of :math:`1/\tau`,
        computed on first access) and whether it is negative.
    """

    h: float
    slope: float
    material: Material
    scales: Scales
    degree: int
    n_elements: int
    branch: str | None
    z: np.ndarray
    rho: np.ndarray
    velocity: np.ndarray
    surface_value: float
    flux: float
    mean_velocity: float
    surface_velocity: float
    velocity_ratio: float
    static_layer: float
    froude: float
    fluid_law: str = "rigid"
    newton: NewtonResult | None = None
    _problem: ChuteProblem | None = field(default=None, repr=False)
    _dofs: np.ndarray | None = field(default=None, repr=False)

    @property
    def angle(self) -> float:
        """Inclination angle in degrees."""
        return angle_from_slope(self.slope)

    @cached_property
    def eigenvalue(self) -> float:
        return float(self._problem.eigenvalues(self._dofs, self.h, 1)[0])

    @property
    def stable(self) -> bool:
        return self.eigenvalue < 0.0

    def rho_at(self, z):
        """Order parameter of the finite-element solution at depths ``z``."""
        return self._problem.line(self._dofs, np.asarray(z, dtype=float) / self.h)

    def velocity_at(self, z):
        """Velocity at depths ``z`` (Eq. 27 integrated to each point)."""
        p = self._problem
        vv = p.columns.evaluate(self._dofs, self.h, self.slope)["v_vertices"]
        return p.columns.velocity_at(self._dofs, np.asarray(z, dtype=float) / self.h,
                                     self.h, self.slope, vv)

    def summary(self) -> dict:
        """Scalar results as a dict (for CSV rows and printing)."""
        return {
            "slope": self.slope, "angle_deg": self.angle, "h": self.h,
            "branch": self.branch, "surface_value": self.surface_value, "flux": self.flux,
            "mean_velocity": self.mean_velocity, "surface_velocity": self.surface_velocity,
            "velocity_ratio": self.velocity_ratio, "static_layer": self.static_layer,
            "froude": self.froude,
        }


def _trivial(rho) -> bool:
    return float(np.max(np.abs(np.asarray(rho) - 1.0))) < 1e-8


def steady_profile(h, slope, material: Material | None = None, degree: int = 2,
                   n_elements: int | None = None, branch: str = "fluidized",
                   scales: Scales | None = None, fluid_law: SoftGrainLaw | None = None,
                   guess: SteadyProfile | None = None) -> SteadyProfile:
    r"""Steady flowing profile of depth ``h`` (grains) on a chute of slope ``slope``.

    Parameters
    ----------
    h
        Flow depth in grains; must be at least ``h_stop(slope)``.
    slope
        :math:`\tan\varphi` (see :func:`~pft_fem.material.slope_from_angle`).
    material, scales
        Model parameters.
    degree, n_elements
        P1/P2 and the number of elements (default :func:`default_elements`).
    branch
        ``"fluidized"`` (default; the stable branch, smaller surface value) or
        ``"weak"`` (the other nontrivial branch, unstable).
    fluid_law
        ``None`` for Eq. (26), a :class:`~pft_fem.material.SoftGrainLaw` for Eq. (19).
    guess
        A profile to start Newton from (continuation); by default Newton starts
        from the semi-analytic profile of the first integral.

    Raises
    ------
    NoFlowError
        If ``h < h_stop`` (the message gives ``h_stop``) or the slope is below
        :math:`\delta_{stop}`.
    ConvergenceError
        If Newton fails (with its residual history), or converges to the jammed
        state or to the other branch.
    """
    material = material or Material()
    scales = scales or Scales()
    slope = check_slope(slope)
    if isinstance(h, bool) or not isinstance(h, (int, float, np.floating)) or not h > 0 \
            or not math.isfinite(h):
        raise ValueError(f"h = {h!r} is out of range: valid range is (0, inf) grains")
    h = float(h)
    if branch not in BRANCHES:
        raise ValueError(f"unknown branch {branch!r}; valid branches: {', '.join(BRANCHES)}")
    n_elements = n_elements or default_elements(h, degree, scales.l_over_d)
    problem = ChuteProblem(slope, material, degree, n_elements, scales, fluid_law)
    fi = FirstIntegral(slope, material, scales)
    rb = fi.rho_bar_for_height(h, branch)  # raises NoFlowError below h_stop
    if guess is not None:
        x0 = np.asarray(guess.rho_at(problem.s * guess.h), dtype=float)
    else:
        _, prof = fi.profile(rb)
        x0 = problem.dof_values_from(lambda s: prof(np.clip(s * h, 0.0, h)))
    return _solve_checked(problem, h, x0, branch, rb, fi)


def _solve_checked(problem: ChuteProblem, h, x0, branch, rb_expected, fi: FirstIntegral):
    try:
        res = problem.solve(h, x0)
    except ConvergenceError:
        hs, _ = fi.fold()
        if abs(h - hs) <= 1e-6 * hs:
            raise ConvergenceError(
                f"Newton failed at h = {h:.10g}, within 1e-6 of the fold h_stop = {hs:.10g} "
                "where the two branches merge and the Jacobian is singular") from None
        raise
    rho = res.x
    if _trivial(rho):
        raise ConvergenceError(
            f"Newton converged to the jammed state rho = 1 at h = {h:g} instead of a flowing "
            "profile", res.residuals, res.steps, rho)
    rb = float(rho[problem.top])
    if rb_expected is not None:
        hs, rb_s = fi.fold()
        on_fluid = rb < rb_s
        if (branch == "fluidized") != on_fluid and abs(rb - rb_s) > 1e-6:
            raise ConvergenceError(
                f"Newton converged to the other branch (surface value {rb:.6g}, fold at "
                f"{rb_s:.6g}) at h = {h:g}", res.residuals, res.steps, rho)
    return problem.profile(rho, h, branch, res)


def profiles_along(problem: ChuteProblem, depths, first: SteadyProfile, branch: str,
                   fi: FirstIntegral | None = None):
    """Continue a profile through increasing or decreasing ``depths``.

    Each profile seeds the next: a tangent predictor from the first profile,
    then Lagrange extrapolation in ``h`` through the last two or three (the
    mesh is scaled with ``h``, so dof vectors of different depths compare).
    Yields :class:`SteadyProfile` objects in the order of ``depths``.
    """
    hist = [(first.h, first._dofs)]  # the last three solutions
    fi = fi or FirstIntegral(problem.slope, problem.material, problem.scales)
    for h in depths:
        h = float(h)
        hs = [p[0] for p in hist]
        if len(hist) >= 2 and len(set(hs)) == len(hs):
            # Lagrange extrapolation through the last two or three solutions
            x0 = np.zeros_like(hist[-1][1])
            for i, (hi, xi) in enumerate(hist):
                w = 1.0
                for j, hj in enumerate(hs):
                    if j != i:
                        w *= (h - hj) / (hi - hj)
                x0 += w * xi
        elif h != hist[-1][0]:
            x0 = hist[-1][1] + (h - hist[-1][0]) * problem.tangent(hist[-1][1], hist[-1][0])
        else:
            x0 = hist[-1][1]
        try:
            prof = _solve_checked(problem, h, x0, branch, True, fi)
        except ConvergenceError:
            # restart from the first-integral profile
            rb = fi.rho_bar_for_height(h, branch)
            _, pr = fi.profile(rb)
            x0 = problem.dof_values_from(lambda s, pr=pr, h=h: pr(np.clip(s * h, 0.0, h)))
            prof = _solve_checked(problem, h, x0, branch, rb, fi)
        hist = (hist + [(h, prof._dofs)])[-3:]
        yield prof


__all__ += ["profiles_along", "NoFlowError"]
