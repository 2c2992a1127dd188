r"""Steady flowing profiles: :func:`steady_profile`, :class:`SteadyProfile`, and
the continuation of profiles through depths (:func:`profiles_along`).

Velocities follow from Eqs. (26)-(28) (:mod:`pft_fem.steady.velocity`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..nonlinear import ConvergenceError, NewtonResult
from ..params import Material, ParameterError, Scales, SoftGrainLaw, angle_from_slope, check_slope
from .problem import ChuteProblem, default_elements
from .thresholds import FirstIntegral, NoFlowError, first_integral

__all__ = [
    "SteadyProfile",
    "steady_profile",
    "profiles_along",
    "package_profile",
    "solve_on_branch",
    "BRANCHES",
    "NoFlowError",
]

BRANCHES = ("fluidized", "weak")
SEED_XTOL = 1e-7  # the surface value of a Newton seed need not be exact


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


def package_profile(problem: ChuteProblem, rho, h, branch: str | None,
                    result: NewtonResult | None = None,
                    static_fraction: float = 0.1) -> SteadyProfile:
    """Package a solution as a :class:`SteadyProfile` with all derived quantities."""
    cols = problem.columns.evaluate(rho, h, problem.slope)
    vv = cols["v_vertices"]
    sd = problem.s[problem.order]
    vel = problem.columns.velocity_at(rho, sd, h, problem.slope, vv, cache_key="dofs")
    Vs = float(vv[-1])
    Uf = float(cols["mean"])
    z_stat = problem.columns.static_layer(rho, h, problem.slope, vv, static_fraction)
    cos_phi = cols["cos_phi"]
    return SteadyProfile(
        h=float(h), slope=problem.slope, material=problem.material, scales=problem.scales,
        degree=problem.degree, n_elements=problem.n_elements, branch=branch,
        z=sd * h, rho=np.asarray(rho)[problem.order].copy(), velocity=vel,
        surface_value=float(rho[problem.top]), flux=float(cols["flux"]), mean_velocity=Uf,
        surface_velocity=Vs, velocity_ratio=Uf / Vs if Vs > 0 else math.nan,
        static_layer=float(z_stat), froude=Uf / math.sqrt(h * cos_phi),
        fluid_law=problem.law.name, newton=result, _problem=problem, _dofs=np.array(rho),
    )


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
        :math:`\tan\varphi` (see :func:`~pft_fem.params.slope_from_angle`).
    material, scales
        Model parameters.
    degree, n_elements
        P1/P2 and the number of elements (default :func:`default_elements`).
    branch
        ``"fluidized"`` (default; the stable branch, smaller surface value) or
        ``"weak"`` (the other nontrivial branch, unstable).
    fluid_law
        ``None`` for Eq. (26), a :class:`~pft_fem.params.SoftGrainLaw` for Eq. (19).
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
        raise ParameterError(f"h = {h!r} is out of range: valid range is (0, inf) grains")
    h = float(h)
    if branch not in BRANCHES:
        raise ParameterError(f"unknown branch {branch!r}; valid branches: {', '.join(BRANCHES)}")
    n_elements = n_elements or default_elements(h, degree, scales.l_over_d)
    problem = ChuteProblem(slope, material, degree, n_elements, scales, fluid_law)
    fi = first_integral(slope, material, scales)
    rb, prof = fi.seed(h, branch, SEED_XTOL)  # raises NoFlowError below h_stop
    if guess is not None:
        x0 = np.asarray(guess.rho_at(problem.s * guess.h), dtype=float)
    else:
        x0 = problem.dof_values_from(lambda s: prof(s * h))
    return solve_on_branch(problem, h, x0, branch, rb, fi)


def solve_on_branch(problem: ChuteProblem, h, x0, branch, rb_expected, fi: FirstIntegral):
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
    return package_profile(problem, rho, h, branch, res)


def profiles_along(problem: ChuteProblem, depths, first: SteadyProfile, branch: str,
                   fi: FirstIntegral | None = None):
    """Continue a profile through increasing or decreasing ``depths``.

    Each profile seeds the next: a tangent predictor from the first profile,
    then Lagrange extrapolation in ``h`` through the last two or three (the
    mesh is scaled with ``h``, so dof vectors of different depths compare).
    Yields :class:`SteadyProfile` objects in the order of ``depths``.
    """
    hist = [(first.h, first._dofs)]  # the last three solutions
    fi = fi or first_integral(problem.slope, problem.material, problem.scales)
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
            prof = solve_on_branch(problem, h, x0, branch, True, fi)
        except ConvergenceError:
            # restart from the first-integral profile
            rb, pr = fi.seed(h, branch, SEED_XTOL)
            x0 = problem.dof_values_from(lambda s, pr=pr, h=h: pr(s * h))
            prof = solve_on_branch(problem, h, x0, branch, rb, fi)
        hist = (hist + [(h, prof._dofs)])[-3:]
        yield prof


