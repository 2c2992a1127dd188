r"""Solitary avalanches as travelling waves: the steady problem in the wave's frame.

In the frame :math:`\xi = x - c\,t` a solitary wave is steady: :math:`\rho(\xi, s)`,
:math:`h(\xi)` on the open domain :math:`0 \le \xi \le L` of
:mod:`pft_fem.avalanche` (the jammed bed, :math:`\rho = 1`, :math:`h = h_{bed}`,
enters at :math:`\xi = L`; the deposit leaves at :math:`\xi = 0`), with the wave speed
``c`` an unknown.  The equations are exactly those of the time-dependent co-moving
problem (:class:`~pft_fem.avalanche.problem.AvalancheProblem` with a frame speed)
with the time derivatives set to zero, so a travelling wave is a fixed point of
the co-moving time stepper and its stability is the spectrum of the same discrete
operator (:mod:`pft_fem.travelling.spectrum`).

**The thickness equation** is kept in conservation form,
:math:`\int -(J - c\,h)\,\phi_\xi + \ldots = 0` with the outflow flux at
:math:`\xi = 0` and :math:`h = h_{bed}` at :math:`\xi = L`: summing its rows,
:math:`F(0) = J(0) - c\,h(0) = -c\,h_{bed}` holds exactly, i.e. the flux leaving
behind equals the bed entering ahead; on P1 elements every element average of
:math:`J - c\,h` (with the upwind term of the moving frame) equals :math:`-c\,h_{bed}`,
the discrete form of :math:`J = c(h - h_{bed})`.  A jammed deposit (:math:`J = 0`)
leaving the domain therefore has exactly :math:`h(0) = h_{bed}`.

**The phase condition** fixes the translation: :math:`h = h_{bed} + \Delta` at the
column nearest :math:`\xi_p` (``phase``, default :math:`0.85 L`; ``threshold``
:math:`\Delta`), i.e. the front of the diagnostics sits at :math:`\xi_p`.

**Unknowns and constraints.**  ``x = [rho; h; c]`` at a given bed thickness; or
with ``fixed = "excess_mass"`` the bed thickness is an unknown too,
``x = [rho; h; c; h_bed]``, and the excess mass :math:`\int(h - h_{bed})\,d\xi`
over the domain is prescribed.  Newton's method uses the exact Jacobian (with
the velocity's dependence on rho) bordered by :math:`\partial R/\partial c` (a
central difference of the residual), the phase row and the constraint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from ..avalanche.diagnostics import WaveTracker, column_profiles_of
from ..avalanche.frame import front_position
from ..avalanche.problem import AvalancheProblem, AvalancheState, StepContext
from ..nonlinear import (
    BORDERED,
    Anderson,
    BorderedLU,
    ConvergenceError,
    KeptFactorization,
    LineSearch,
    NewtonResult,
    ResidualTest,
    newton,
    newton_direct,
    splu,
)
from ..params import Material, ParameterError
from ..steady.thresholds import first_integral

__all__ = ["TravellingWaveProblem", "TravellingWave", "PARAMETERS", "transfer", "place_on",
           "vanishes", "chord_solve", "CHORD"]

#: what a travelling-wave problem can be continued in
PARAMETERS = ("h_bed", "excess_mass", "slope",
              *(k for k, (spec, _) in Material.specs().items() if spec.kind == "float"),
              "l_over_d", "tau")
#: the material's choices, which :meth:`TravellingWaveProblem.set_parameters` sets too
#: (a wave is not continued in them)
CHOICES = tuple(k for k, (spec, _) in Material.specs().items() if spec.kind == "choice")


#: the chord iteration of :meth:`TravellingWaveProblem.solve` (``chord=True``): the kept
#: LU is refreshed when an iteration contracts the residual by less than
#: ``refresh_contraction`` (or twice the rate after its last refresh) or the line search
#: fails with it; the Anderson depth; the iteration limit; ``factorizations``: a chord
#: solve that needs more LUs gives up.  Measured on the paper's wave mesh: Anderson depth
#: 5 and 10 with refresh at 0.5 took 28-33 iterations and 2-3 LUs per slope step of
#: 0.016 near 32.3 deg, refresh at 0.7-0.8 up to 9 LUs; on the 1300-grain mesh a step
#: from 33.0 to 33.75 deg took 15 LUs (57 s), its two halves 7 + 2 (34 s)
CHORD = {"refresh_contraction": 0.5, "anderson": 8, "iterations": 80, "factorizations": 5}


class _ChordTooCostly(Exception):
    """Raised inside a chord solve's factorization when it has used its share."""


def chord_solve(residual, jacobian, x0, lu, atol, xtol, what, factorize):
    """Chord iterations for ``residual(x) = 0`` with the kept LU ``lu`` (None: of
    ``jacobian(x0, None)``), refreshed as :data:`CHORD` says, Anderson-accelerated;
    ``(NewtonResult, last LU)``.  Raises :class:`~pft_fem.nonlinear.ConvergenceError`
    when they fail or need more than ``CHORD["factorizations"]`` new LUs.
    ``factorize(A)``: the LU of a Jacobian (:meth:`TravellingWaveProblem.lu_of`)."""
    count = [0]

    def counted(A):
        count[0] += 1
        if count[0] > CHORD["factorizations"]:
            raise _ChordTooCostly
        return factorize(A)

    kept = KeptFactorization(jacobian, refresh_contraction=CHORD["refresh_contraction"],
                             factorize=counted)
    kept.lu = lu
    try:
        res = newton(residual, kept, x0, criterion=ResidualTest(atol, 0.0, xtol),
                     search=LineSearch(), maxiter=CHORD["iterations"],
                     anderson=Anderson(CHORD["anderson"]), what=f"{what}, chord iteration")
    except _ChordTooCostly:
        raise ConvergenceError(f"{what}: the chord iteration needed more than "
                               f"{CHORD['factorizations']} factorizations (the start is too "
                               "far from the solution for it)") from None
    return res, kept.lu

#: a wave whose highest column is within this of the bed has vanished (a family ends)
VANISH_MARGIN = 0.2


def vanishes(h_max: float, h_bed: float) -> str | None:
    """Why a family ends at a wave of height ``h_max`` on ``h_bed`` (None: it does not)."""
    if h_max <= h_bed + VANISH_MARGIN:
        return f"vanishes (h_max within {VANISH_MARGIN:g} of the bed)"
    return None


@dataclass
class TravellingWave:
    """A converged travelling wave."""

    rho: np.ndarray
    h: np.ndarray
    speed: float
    h_bed: float
    problem: AvalancheProblem = field(repr=False)
    newton: NewtonResult | None = field(default=None, repr=False)

    def state(self, t=0.0) -> AvalancheState:
        return AvalancheState(t, self.rho.copy(), self.h.copy())

    def arrays(self) -> dict:
        """What a ``wave.npz`` holds: the state, speed, bed and the mesh's columns and
        levels (so that a wave of another mesh can be interpolated)."""
        ref = self.problem.ref
        return {"rho": self.rho, "h": self.h, "speed": self.speed, "h_bed": self.h_bed,
                "x_col": ref.x_col, "s_lev": ref.s_lev}

    @property
    def h_stop(self) -> float:
        p = self.problem
        return first_integral(p.slope, p.material, p.scales).fold()[0]

    def measures(self, threshold: float = 0.1, window: float | None = None) -> dict:
        """Speed, excess mass, height, widths, deposit, static layer under the peak,
        fluidized fraction (as the time-dependent diagnostics define them); with
        ``window``, ``window_mass``: the whole mass (bed included) over the ``window``
        grains behind the front (``nan`` if the domain behind the front is shorter)."""
        p = self.problem
        hs = self.h_stop
        tr = WaveTracker(p, self.h_bed, hs, threshold=threshold)
        st = self.state()
        cols = column_profiles_of(p, st)
        ctx = StepContext.steady(p.ref.N, p.ref.ncol, frame=self.speed)
        inflow, outflow = p.boundary_rates(self.rho, self.h, ctx)
        snap = tr.observe(st, cols, (0.0, self.speed, p.mass(self.h), inflow, outflow))
        ip = int(np.argmax(self.h))
        w = p.ref.column_weights()
        return {
            "speed": self.speed, "h_bed": self.h_bed, "h_stop": hs,
            "h_bed_over_h_stop": self.h_bed / hs, "slope": p.slope, "mu0": p.material.mu0,
            "excess_mass": float(np.sum(w * (self.h - self.h_bed))),
            "excess_mass_wave": snap.excess_mass, "h_max": snap.h_max, "width": snap.width,
            "width_no_tail": snap.width_no_tail, "deposit": float(self.h[0]),
            "deposit_minus_bed": float(self.h[0]) - self.h_bed,
            "static_layer_peak": float(cols["static_layer"][ip]),
            "fluidized_fraction": snap.fluidized_fraction,
            "surface_velocity_max": snap.surface_velocity_max,
            "inflow": inflow, "outflow": outflow, "x_front": snap.x_front,
            **({} if window is None else
               {"window_mass": window_mass(p.ref.x_col, self.h, snap.x_front - window,
                                           snap.x_front)}),
        }


def window_mass(x, h, a, b) -> float:
    """The integral of the piecewise-linear ``h(x)`` over ``[a, b]`` (exact; ``nan`` if
    ``[a, b]`` is not inside ``[x[0], x[-1]]``)."""
    x, h = np.asarray(x, float), np.asarray(h, float)
    if not (x[0] <= a <= b <= x[-1]):
        return math.nan
    inside = (x > a) & (x < b)
    xs = np.concatenate([[a], x[inside], [b]])
    hs = np.interp(xs, x, h)
    return float(np.sum(0.5 * (hs[1:] + hs[:-1]) * np.diff(xs)))


def transfer(rho, h, x_col, s_lev, ref):
    """A state on the tensor grid ``x_col x s_lev`` (the columns and levels of its
    reference mesh) interpolated onto the reference mesh ``ref`` (linear in ``x`` and
    ``s``; the same ``L``): ``(rho, h)`` on ``ref``.  Used to start a wave on a finer
    or coarser mesh from one computed before."""
    from scipy.interpolate import RegularGridInterpolator

    x_col, s_lev = np.asarray(x_col, float), np.asarray(s_lev, float)
    grid = np.asarray(rho, float).reshape(len(x_col), len(s_lev))
    if abs(x_col[-1] - ref.L) > 1e-9 * ref.L or abs(x_col[0]) > 1e-9 * ref.L:
        raise ParameterError(f"the state spans [{x_col[0]:g}, {x_col[-1]:g}], the mesh "
                             f"[0, {ref.L:g}]: transfer needs the same open domain")
    f = RegularGridInterpolator((x_col, s_lev), grid)
    pts = np.stack([np.clip(ref.x_dof, x_col[0], x_col[-1]), ref.s_dof], axis=1)
    # (linear interpolation keeps the state's bounds: a wave whose order parameter
    # overshoots 1 at its front keeps that overshoot, so that it restarts converged)
    return f(pts), np.interp(ref.x_col, x_col, np.asarray(h, float))


def place_on(ref, rho, h, x_col, s_lev):
    """A wave state on columns ``x_col`` (any open domain ``[0, L0]``) put on the open
    mesh ``ref``: the inflow ends aligned (the front keeps its distance from the bed
    entering), the deposit behind extended with the state's first column (x = 0; or the
    state cut) where the lengths differ; then interpolated (:func:`transfer`)."""
    x_col = np.asarray(x_col, float)
    grid = np.asarray(rho, float).reshape(len(x_col), -1)
    h = np.asarray(h, float)
    xs = x_col + (ref.L - x_col[-1])
    if xs[0] > 0.0:
        xs, grid, h = (np.concatenate([[0.0], xs]), np.vstack([grid[:1], grid]),
                       np.concatenate([h[:1], h]))
    elif xs[0] < 0.0:
        keep = xs > 0.0
        h0 = np.interp(0.0, xs, h)
        g0 = np.array([np.interp(0.0, xs, grid[:, j]) for j in range(grid.shape[1])])
        xs, grid, h = (np.concatenate([[0.0], xs[keep]]), np.vstack([g0, grid[keep]]),
                       np.concatenate([[h0], h[keep]]))
    return transfer(grid.ravel(), h, xs, s_lev, ref)


class TravellingWaveProblem:
    """The discrete travelling-wave problem on an open
    :class:`~pft_fem.avalanche.problem.AvalancheProblem`.

    ``fixed = "h_bed"`` (unknowns ``[rho; h; c]``) or ``"excess_mass"`` (unknowns
    ``[rho; h; c; h_bed]`` with the excess mass ``mass`` prescribed)."""

    def __init__(self, problem: AvalancheProblem, phase: float | None = None,
                 threshold: float = 0.1, fixed: str = "h_bed", mass: float | None = None):
        if problem.ref.periodic:
            raise ParameterError("a travelling wave needs an open domain (the bed enters ahead "
                                 "and the deposit leaves behind): [avalanche] domain = 'open'")
        if fixed not in ("h_bed", "excess_mass"):
            raise ParameterError(f"fixed = {fixed!r} is not valid; valid values: 'h_bed', "
                                 "'excess_mass'")
        if fixed == "excess_mass" and mass is None:
            raise ParameterError("fixed = 'excess_mass' needs the excess mass")
        self.problem = problem
        self.threshold = float(threshold)
        self.fixed = fixed
        self.mass = None if mass is None else float(mass)
        ref = problem.ref
        self.set_phase(0.85 * ref.L if phase is None else float(phase))
        self.N, self.nc = ref.N, ref.ncol
        self.weights = ref.column_weights()
        problem.velocity_jacobian = True  # the exact Jacobian
        self.last_lu = None  # the LU the last solve ended with (see solve)

    # -- unknowns and parameters ----------------------------------------------------
    def set_phase(self, xi: float):
        """Put the phase condition (the front) at the column nearest ``xi``."""
        self.phase_col = int(np.argmin(np.abs(self.problem.ref.x_col - xi)))

    @property
    def h_bed(self) -> float:
        return self.problem.inflow_thickness

    @property
    def n_unknowns(self) -> int:
        return self.N + self.nc + (2 if self.fixed == "excess_mass" else 1)

    def pack(self, rho, h, c, h_bed=None):
        x = [rho, h, [c]]
        if self.fixed == "excess_mass":
            x.append([self.h_bed if h_bed is None else h_bed])
        return np.concatenate(x)

    def split(self, x):
        """``(rho, h, c, h_bed)`` of an unknown vector (setting the bed thickness if
        it is an unknown)."""
        rho, h, c = x[: self.N], x[self.N: self.N + self.nc], float(x[self.N + self.nc])
        if self.fixed == "excess_mass":
            self.problem.inflow_thickness = float(x[-1])
        return rho, h, c, self.h_bed

    def parameter(self, name: str) -> float:
        p = self.problem
        if name == "h_bed":
            return self.h_bed
        if name == "excess_mass":
            return self.mass
        if name == "slope":
            return p.slope
        if name in ("l_over_d", "tau"):
            return getattr(p.scales, name)
        return getattr(p.material, name)

    def set_parameter(self, name: str, value: float):
        """Change a parameter (a new problem on the same mesh where needed)."""
        self.set_parameters(**{name: value})

    def set_parameters(self, **values):
        """Change several parameters at once (among :data:`PARAMETERS`): one new problem
        on the same mesh for all of them."""
        unknown = [k for k in values if k not in PARAMETERS + CHOICES]
        if unknown:
            raise ParameterError(f"unknown parameter {unknown[0]!r}; valid: "
                                 f"{', '.join(PARAMETERS + CHOICES)}")
        p = self.problem
        if "h_bed" in values:
            p.inflow_thickness = float(values.pop("h_bed"))
        if "excess_mass" in values:
            self.mass = float(values.pop("excess_mass"))
        if not values:
            return
        slope = float(values.pop("slope", p.slope))
        sc = replace(p.scales, **{k: float(values.pop(k)) for k in ("l_over_d", "tau")
                                  if k in values})
        m = p.material.replace(**{k: v if k in CHOICES else float(v)
                                  for k, v in values.items()}) if values else p.material
        new = p.with_parameters(slope, m, sc)  # the same mesh operators and bed
        new.velocity_jacobian = True
        self.problem = new

    # -- residual and Jacobian ---------------------------------------------------------
    def _ctx(self, c):
        return StepContext.steady(self.N, self.nc, frame=c)

    def steady_residual(self, rho, h, c):
        """Residual of both equations with the time derivatives zero."""
        p = self.problem
        F, ctx, Ihat = self._fields(rho, h, c)
        return np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)])

    def residual(self, x):
        rho, h, c, hb = self.split(x)
        parts = [self.steady_residual(rho, h, c), [h[self.phase_col] - hb - self.threshold]]
        if self.fixed == "excess_mass":
            parts.append([float(self.weights @ (h - hb)) - self.mass])
        return np.concatenate(parts)

    def steady_jacobian(self, rho, h, c, rate: float = 0.0):
        """Jacobian of :meth:`steady_residual` (``rate``: of the co-moving time-dependent
        problem at a time derivative coefficient ``rate``; its part proportional to
        ``rate`` is the mass matrix of the stability problem)."""
        F, ctx, Ihat = self._fields(rho, h, c, rate)
        return self.problem.coupled_jacobian(rho, h, F, ctx, Ihat)

    def _fields(self, rho, h, c, rate=0.0):
        """``(fields, context, I-hat)`` of the linearization at ``(rho, h, c)``."""
        p = self.problem
        ctx = (self._ctx(c) if rate == 0.0 else
               StepContext(0.0, 1.0, rate, -rate * rho, -rate * h, frame=c))
        Q, Psi, Ihat = p.column_integrals(rho)
        return p.fields(rho, h, ctx, Q, Psi), ctx, Ihat

    def dresidual_dc(self, rho, h, c, eps=1e-6, fields=None):
        """``dR/dc`` of :meth:`steady_residual`, exact
        (:meth:`~pft_fem.avalanche.problem.AvalancheProblem.frame_derivative`; ``fields``:
        :meth:`_fields` at the point, if computed); at ``c = 0`` a central difference
        of step ``eps``."""
        if c:
            F, ctx, Ihat = fields or self._fields(rho, h, c)
            return self.problem.frame_derivative(rho, h, F, ctx, Ihat)
        e = eps * max(1.0, abs(c))
        return (self.steady_residual(rho, h, c + e) - self.steady_residual(rho, h, c - e)) / (2 * e)

    def jacobian(self, x):
        """The bordered Jacobian (CSC): ``[[J, dR/dc (, dR/dh_bed)], [phase row], [mass row]]``."""
        rho, h, c, hb = self.split(x)
        f = self._fields(rho, h, c)
        J = self.problem.coupled_jacobian(rho, h, *f)
        n = J.shape[0]
        cols = [self.dresidual_dc(rho, h, c, fields=f).reshape(-1, 1)]
        rows = [np.zeros((1, n))]
        rows[0][0, self.N + self.phase_col] = 1.0
        corner = [[0.0]]
        if self.fixed == "excess_mass":
            dhb = np.zeros(n)
            dhb[self.N + self.problem.h_in_col] = -1.0  # the inflow row h = h_bed
            cols.append(dhb.reshape(-1, 1))
            mrow = np.zeros((1, n))
            mrow[0, self.N: self.N + self.nc] = self.weights
            rows.append(mrow)
            corner = [[0.0, -1.0], [0.0, -float(np.sum(self.weights))]]
        B = sp.csr_matrix(np.hstack(cols))
        C = sp.csr_matrix(np.vstack(rows))
        return sp.bmat([[J, B], [C, sp.csr_matrix(np.array(corner))]], format="csc")

    # -- solving -----------------------------------------------------------------------
    def factorize(self, x):
        """The LU of the bordered Jacobian at ``x`` (a preconditioner that
        :meth:`solve` can be given with ``chord=True``)."""
        return self.lu_of(self.jacobian(x))

    def lu_of(self, A):
        """The LU of a matrix of this problem's unknowns followed by a border (its
        Jacobian, that bordered again by continuation, or the unbordered one): on a P1
        mesh the unknowns column by column and the border last
        (:class:`~pft_fem.nonlinear.BorderedLU`: 2.5-2.8x faster than COLAMD on the
        Fig. 11 wave mesh), else COLAMD (:data:`~pft_fem.nonlinear.BORDERED`)."""
        ref = self.problem.ref
        if ref.degree == 1 and not ref.periodic:
            return BorderedLU(A, ref.band_order())
        return splu(A, BORDERED)

    def solve(self, x0, maxiter: int = 30, atol: float = 1e-10, chord: bool = False,
              lu=None) -> TravellingWave:
        """Newton from ``x0`` (see :meth:`pack`); raises
        :class:`~pft_fem.nonlinear.ConvergenceError` with its residual history.

        ``chord = True``: a kept factorization instead of a fresh Jacobian every
        iteration -- ``lu`` (e.g. of the previous wave of a family, see
        :meth:`factorize`) or the Jacobian at ``x0`` --, refreshed when the iteration
        slows down (contraction above 0.5), with Anderson acceleration of depth 8
        (:data:`CHORD`); the same residual test, at most ``CHORD["iterations"]``
        iterations and ``CHORD["factorizations"]`` LUs.  On the paper's wave mesh an
        iteration costs a residual and a triangular solve (0.1 s) against 1.5 s for a
        Newton iteration with its Jacobian and LU: a continuation step in the slope
        0.016 took 33 chord iterations and 3 factorizations (8 s) against 12 Newton
        iterations (20 s), to the same wave within 1e-9.

        Either way ``last_lu`` is then the factorization the iteration ended with
        (Newton's: of the Jacobian one step before the solution; None if it took no
        step)."""
        what = f"travelling wave (h_bed = {self.h_bed:.6g})"
        x0 = np.asarray(x0, float)
        if not chord:
            def solve(A, r):
                self.last_lu = self.lu_of(A)
                return self.last_lu.solve(r)

            self.last_lu = None
            res = newton_direct(self.residual, self.jacobian, x0, atol=atol, xtol=1e-12,
                                maxiter=maxiter, solve=solve, what=what)
            return self.wave(res.x, res)
        res, last = chord_solve(self.residual, lambda y, aux: self.jacobian(y), x0, lu,
                                atol, 1e-12, what, factorize=self.lu_of)
        wave = self.wave(res.x, res)
        self.last_lu = last  # the factorization the iteration ended with
        return wave

    def wave(self, x, newton_result=None) -> TravellingWave:
        rho, h, c, hb = self.split(x)
        if float(np.max(h)) <= hb + self.threshold + 1e-9 or not math.isfinite(c):
            raise ConvergenceError("the travelling-wave Newton converged to the uniform bed, "
                                   "not a wave", newton_result.residuals if newton_result
                                   else [], [], x)
        return TravellingWave(rho.copy(), h.copy(), c, hb, self.problem, newton_result)

    def start_from(self, rho, h, c, h_bed: float | None = None):
        """Unknowns from a state (e.g. of a co-moving run, or a wave computed before:
        give its ``h_bed``), with the phase condition moved to the state's front."""
        if h_bed is not None:
            self.problem.inflow_thickness = float(h_bed)
        xf = front_position(self.problem.ref.x_col, h, self.h_bed, self.threshold)
        if math.isfinite(xf):
            self.set_phase(xf)
        return self.pack(rho, h, c)
