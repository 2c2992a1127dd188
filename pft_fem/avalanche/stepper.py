r"""Implicit time stepping of the coupled (rho, h) system.

**Schemes** (by name, :data:`SCHEMES`): ``backward_euler`` (order 1) and
``bdf2`` (order 2, variable step), both L-stable.  For either, the derivative
at the new time is :math:`\dot y^{n+1} = (a_0 y^{n+1} + \sum_j a_j y^j)/\Delta t`
with the coefficients of the Lagrange polynomial through the step's nodes.

The stepper does step control only: each attempt is one call of the
package's Newton (:func:`~pft_fem.nonlinear.newton` with a
:class:`~pft_fem.nonlinear.KeptFactorization`, the update test and Anderson
acceleration); a :class:`~pft_fem.nonlinear.ConvergenceError` cuts the step.
Options (and their defaults, the same as the case file's ``[time]`` section)
are :class:`~pft_fem.params.StepperOptions`.

**Coupling: Newton on the coupled (rho, h) system.**  Each step solves the
residuals of both equations together with the Jacobian of
:meth:`~pft_fem.avalanche.problem.AvalancheProblem.coupled_jacobian`, which
is exact except for the dependence of the velocity on rho (a column
integral, lagged).  A splitting (thickness solve, then order parameter,
iterated) was tried first and measured unstable: on a uniform layer its
sub-iterations amplified a thickness perturbation 1.5x per iteration at
``dt = 1.4``, so the coupling through geometry, mesh velocity and local
slope is in the Jacobian.  The Newton iteration has a backtracking line
search on the residual norm and limits the thinning of any column to a half
per update; its LU (SuperLU, MMD ordering of A^T + A) is kept across
iterations and steps and refreshed when the contraction is worse than right
after the last refresh, when :math:`a_0/\Delta t` changed by more than 50 %,
or when it is ``jacobian_age`` steps old.  Between refreshes the iteration
with the kept LU converges linearly; Anderson acceleration (depth ``anderson``, default 5,
:class:`~pft_fem.nonlinear.Anderson`) of it removes most of that loss.  It ends when the
max-norm update of rho and the relative update of ``h`` are below
``newton_tol``; ``h`` is then shifted uniformly by the (tolerance-sized) mass
defect so that :math:`\int h\,dx` is conserved to round-off.

**Newton start.**  The predictor (extrapolation through the last steps) is
the natural first iterate, but where a steep front travels it puts the front
where it is not: on the paper's case its residual was ~3 against ~0.05 for
the newest state translated in ``x`` by the wave's own measured speed, and
Newton needed 7-15 iterations and failed one step in five, against 4 and
none.  With ``start = "auto"`` (default) both are evaluated and the one with
the smaller residual is the first iterate; after the translation wins it is
taken for the next 9 steps without the comparison unless its residual grows
4x over the last step's, or a step fails (``"extrapolation"`` and
``"travelling"`` force one).  The start changes only the iterations, not the
discrete equations, and the error estimate always uses the predictor.

**The kept LU moves with the wave.**  On a mesh invariant under a shift by
whole columns (period 1 for P1/Q1, 2 for P2/Q2,
:func:`~pft_fem.avalanche.shift.column_period`), the
Jacobian of a state translated by ``m`` periods is the permuted Jacobian
:math:`S_m J S_m^T`, so a factorization of an earlier state is applied as
:math:`S_m\,(LU)^{-1} S_m^T` with ``m`` the whole columns the wave moved since
(measured speed times elapsed time).  Without it every step of the wave phase
refactorized (the front had moved two cells); with it one factorization
serves up to ``jacobian_age`` steps.

**Adaptive step.**  The local error is estimated from the difference between
the converged solution and the extrapolation of the previous steps (Milne's
device, with the factor for the actual step ratios), scaled by
``atol + rtol |y|`` in the RMS norm over the dofs of rho and of h (or the
max norm, ``error_norm = "max"``), the larger of the two.  Steps with error
above one are rejected; the next step is
:math:`\Delta t\,\min(2, \max(0.2, 0.9\,\mathrm{err}^{-1/(p+1)}))`, kept
unchanged for growth factors below 1.25.  A step whose Newton iteration fails
(no convergence in ``newton_max`` iterations, or less than a tenfold residual
reduction in six) is cut by 4, and the step is then capped at 0.7 of the
failed one, the cap growing by 10 % per accepted step.  Both are logged.
The error norm averages over all dofs, so it barely sees a steep front that
moves several cells per step: the step is also capped so that the measured
translation of the wave (see *Newton start*) moves at most ``front_cfl``
column spacings (default 2).  On the paper's case the front position at
``t = 800`` moved by 0.2 % between steps capped at 1 and at 0.5, and by 3.1 %
with steps of 5 (which the RMS estimate allowed).
Below ``dt_min`` the run stops with :class:`SolverStop` naming the time and
the place of the largest residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..nonlinear import (
    Anderson,
    ContractionRate,
    ConvergenceError,
    KeptFactorization,
    LineSearch,
    UpdateTest,
    newton,
    splu,
)
from ..params import NEWTON_STARTS, StepperOptions
from .problem import AvalancheProblem, AvalancheState, StepContext
from .residual import TwoThreadResidual
from .schemes import SCHEMES, Scheme, extrapolation_weights, scheme_by_name
from .shift import column_period, periodic_shift, translation

STARTS = NEWTON_STARTS

__all__ = ["SCHEMES", "STARTS", "Scheme", "TimeStepper", "StepInfo", "SolverStop",
           "scheme_by_name"]


class SolverStop(RuntimeError):
    """The run cannot continue (NaN, collapsing mesh, failure at dt_min).

    ``time`` and ``place`` (x, z) say where; the message says what."""

    def __init__(self, message, time=math.nan, place=None):
        super().__init__(message)
        self.time = time
        self.place = place


@dataclass
class StepInfo:
    """What one accepted step did."""

    step: int
    t: float
    dt: float
    order: int
    iterations: int
    jacobians: int
    error: float
    rejected: int
    dt_next: float
    messages: list = field(default_factory=list)


@dataclass
class _Attempt:
    """A converged step attempt: the new state, the predictor and the context."""

    rho: np.ndarray
    h: np.ndarray
    rho_pred: np.ndarray
    h_pred: np.ndarray
    order: int
    npred: int
    iterations: int
    jacobians: int
    ctx: StepContext


class TimeStepper:
    """Advance an :class:`AvalancheProblem` in time (a generator of steps).

    ``TimeStepper(problem, state, scheme, **options)``: ``options`` are the
    fields of :class:`~pft_fem.params.StepperOptions` (or pass ``options=``
    a whole :class:`StepperOptions`); ``log`` receives the log messages (step
    cuts, rejections)."""

    def __init__(self, problem: AvalancheProblem, state: AvalancheState, scheme=None, *,
                 options: StepperOptions | None = None, log=None, frame=None, **overrides):
        opts = options or StepperOptions()
        if scheme is not None:
            if isinstance(scheme, Scheme):
                overrides["scheme"] = scheme.name
            else:
                overrides["scheme"] = scheme
        if overrides:
            if "scheme" in overrides:
                scheme_by_name(overrides["scheme"])  # names the valid schemes
            opts = opts.replace(**overrides)
        self.options = o = opts
        self.problem = problem
        self.scheme = scheme_by_name(o.scheme)
        self.history = [(state.t, state.rho.copy(), state.h.copy())]
        self.dt = float(o.dt)
        self.adaptive = o.adaptive
        self.start = o.newton_start
        self.last_start = None
        self._speed_cache = (None, None)
        xc = problem.ref.x_col
        self._dx = problem.ref.L / len(xc)
        # (a travelling start and a translated LU need one row of columns along x)
        self._uniform_columns = bool(getattr(problem.ref, "periodic", True)
                                     and getattr(problem.ref, "ncy", 1) == 1 and np.allclose(
            np.diff(np.append(xc, problem.ref.L)), self._dx, rtol=1e-9, atol=0.0))
        self._period = column_period(problem.ref) if self._uniform_columns else None
        self._lu_t = None  # time of the state whose Jacobian is factorized
        self._trust = 0  # steps the translated start is taken without comparing
        self._rn_start = math.inf  # residual of the last step's first iterate
        self.refresh_on_step_change = True
        self.dt_cap = math.inf  # step cap after a Newton failure
        self.log = log or (lambda msg: None)
        self.nstep = 0
        self.linear = KeptFactorization(self._jacobian, o.refresh_contraction,
                                        factorize=self._factorizer(problem),
                                        on_refresh=self._on_refresh)
        self._lu_key = None
        self._lu_step = -10**9
        self._lu_source = None  # (iterate, step context) of the kept factorization
        self._ctx = None
        # all work, failed and rejected attempts included
        self.frame = frame  # a FrameController (None: the lab frame)
        self._frame_speed = 0.0
        # the mass budget: int h dx as the boundary rates say it should be (same BDF)
        self.budget = [problem.mass(state.h)]
        self.rates = (0.0, 0.0)  # (inflow, outflow) at the newest state
        self.stats = {"jacobians": 0, "newton_iterations": 0, "rejected": 0, "cuts": 0,
                      "travelling_starts": 0, "translated_factorizations": 0}
        # the kept factorization's measured contraction: a step whose first full update
        # leaves an error below newton_tol by it ends there (one solve, not two)
        self.rate = ContractionRate()
        # the residual's work on two threads (the same numbers as the serial one)
        self.two_threads = (TwoThreadResidual(problem) if TwoThreadResidual.applies(problem)
                            else None)

    def close(self):
        """End the residual's worker thread (a later step starts it again)."""
        if self.two_threads is not None:
            self.two_threads.close()

    @staticmethod
    def _factorizer(problem):
        """The sparse LU of the Jacobians: on an open P1 domain with the unknowns column
        by column (a band), in single precision (the LU is only Newton's linearization:
        see :class:`~pft_fem.nonlinear.linear.OrderedLU`); on a periodic one (and for
        P2, where the band is five columns wide and MMD measured faster on initial
        states) with SuperLU's MMD ordering (see :func:`pft_fem.nonlinear.linear.splu`)."""
        own = getattr(problem, "factorizer", None)
        if own is not None:  # the problem's own linear solver (the 3-D Krylov solve)
            return own()
        if getattr(problem.ref, "periodic", True) or problem.ref.degree != 1:
            return splu
        order = problem.ref.band_order(thickness=problem.prescribed.thickness is None)
        return lambda matrix: splu(matrix, order=order, single=True)

    # -- state ----------------------------------------------------------------
    @property
    def state(self) -> AvalancheState:
        t, r, h = self.history[0]
        return AvalancheState(t, r, h)

    @property
    def t(self):
        return self.history[0][0]

    @property
    def lu(self):
        return self.linear.lu

    def invalidate_jacobian(self):
        """Drop the kept factorization (the next step refactors) and what the
        Newton start learnt (the next step compares both starts again)."""
        self.linear.invalidate()
        self.rate.reset()
        self._lu_key = None
        self._trust = 0
        self._rn_start = math.inf

    def checkpoint_data(self) -> dict:
        """The stepper's state as arrays, with what rebuilds its kept factorization
        (:meth:`_lu_data`): a run resumed from it takes the same steps as the one that
        wrote it, to the last bit."""
        d = {"nstep": self.nstep, "dt": self.dt, "nhist": len(self.history),
             "dt_cap": self.dt_cap, "rates": np.array(self.rates),
             "contraction_rate": self.rate.value, "contraction_age": self.rate.age}
        for i, (t, r, h) in enumerate(self.history):
            d[f"t{i}"] = t
            d[f"rho{i}"] = r
            d[f"h{i}"] = h
            d[f"budget{i}"] = self.budget[i]
        if self.frame is not None:
            fs = self.frame.state_dict()
            d["frame_position"], d["frame_speed"] = fs["position"], fs["speed"]
            d["frame_samples"] = np.array(fs["samples"], float).reshape(-1, 2)
        for k, v in self.stats.items():
            d[f"stat_{k}"] = v
        d.update(self._lu_data())
        return d

    def _lu_data(self) -> dict:
        """The Newton start's memory and, with a kept factorization, the iterate and
        step context its Jacobian was assembled at (``lu_*``)."""
        d = {"start_trust": self._trust, "start_residual": self._rn_start}
        src = self._lu_source
        if not self.linear.ready or src is None:  # (a translation of the factorization
            return d  # is found again from lu_time by the next step)
        x, ctx = src
        d.update(lu_x=x, lu_t=ctx.t, lu_dt=ctx.dt, lu_a0=ctx.a0, lu_b_rho=ctx.b_rho,
                 lu_b_h=ctx.b_h, lu_frame=ctx.frame, lu_key=np.array(self._lu_key, float),
                 lu_step=self._lu_step, lu_time=self._lu_t,
                 lu_theta=self.linear.theta_fresh)
        return d

    def restore(self, d: dict):
        self.nstep = int(d["nstep"])
        self.dt = float(d["dt"])
        self.dt_cap = float(d.get("dt_cap", math.inf))
        self.history = [(float(d[f"t{i}"]), np.array(d[f"rho{i}"]), np.array(d[f"h{i}"]))
                        for i in range(int(d["nhist"]))]
        self.budget = [float(d[f"budget{i}"]) for i in range(int(d["nhist"]))]
        self.rates = tuple(float(r) for r in d["rates"])
        if self.frame is not None:
            self.frame.load_state({"position": d["frame_position"], "speed": d["frame_speed"],
                                   "samples": d["frame_samples"].tolist()})
        for k in self.stats:
            if f"stat_{k}" in d:
                self.stats[k] = int(d[f"stat_{k}"])
        self.invalidate_jacobian()
        if "start_trust" in d:
            self._trust = int(d["start_trust"])
            self._rn_start = float(d["start_residual"])
        if "lu_x" in d:
            self._rebuild_lu(d)
            # the kept factorization's measured contraction (invalidate_jacobian reset it)
            self.rate.value = float(d.get("contraction_rate", 1.0))
            self.rate.age = int(d.get("contraction_age", 0))

    def _rebuild_lu(self, d: dict):
        """Factorize the Jacobian at the checkpoint's ``lu_x`` and step context again
        (the same matrix, so the same factorization as the run that wrote it)."""
        ctx = StepContext(float(d["lu_t"]), float(d["lu_dt"]), float(d["lu_a0"]),
                          np.array(d["lu_b_rho"]), np.array(d["lu_b_h"]),
                          frame=float(d["lu_frame"]))
        x = np.array(d["lu_x"])
        self._ctx = ctx
        jacobians = self.stats["jacobians"]
        self.linear.refresh(x, self._evaluate(x)[1])
        self.stats["jacobians"] = jacobians
        self._lu_key = tuple(float(v) for v in d["lu_key"])
        self._lu_step = int(d["lu_step"])
        self._lu_t = float(d["lu_time"])
        self.linear.theta_fresh = float(d["lu_theta"])

    # -- following the wave ----------------------------------------------------------
    def _speed(self):
        """Speed of the translation that maps the oldest kept thickness onto the
        newest (None without two states, uniform columns or a varying ``h``)."""
        if (len(self.history) < 2 or not self._uniform_columns
                or self.problem.prescribed.thickness is not None):
            return None
        key = (self.history[0][0], self.history[-1][0])
        if self._speed_cache[0] != key:
            (t1, _, h1), (t0, _, h0) = self.history[0], self.history[-1]
            sigma = translation(h1, h0, self._dx)
            self._speed_cache = (key, None if sigma is None else sigma / (t1 - t0))
        return self._speed_cache[1]

    def _cfl_cap(self):
        """Largest step with which the measured translation moves at most
        ``front_cfl`` column spacings (inf when off or nothing moves)."""
        c = self._speed() if self.options.front_cfl > 0 else None
        return self.options.front_cfl * self._dx / abs(c) if c else math.inf

    def _lu_columns(self, t_new):
        """Whole columns (a multiple of the mesh's period) that the wave moved
        between the factorized state and ``t_new``; 0 if unknown."""
        c = (self._speed() if self.options.translate_lu and self._period
             and self._lu_t is not None else None)
        if not c:
            return 0
        k = c * (t_new - self._lu_t) / self._dx
        return int(self._period * round(k / self._period)) % self.problem.ref.ncol

    def _travelling_start(self, t_new):
        """The newest state translated in x by its own measured speed, or None.

        The speed is the shift that best maps the oldest kept thickness onto
        the newest (periodic cross-correlation of ``h``, refined to a fraction
        of a column by a parabola through the peak), over their time
        interval; ``rho`` and ``h`` are then shifted by ``speed * dt`` with
        linear interpolation along ``x`` (which keeps the mean of ``h`` and the
        bounds of ``rho``).  Needs uniformly spaced columns and a varying ``h``."""
        speed = self._speed()
        if not speed:
            return None
        t1, r1, h1 = self.history[0]
        shift = speed * (t_new - t1)
        ref = self.problem.ref
        rho = periodic_shift(r1.reshape(ref.ncol, ref.nlev), shift, self._dx).ravel()
        return rho, periodic_shift(h1, shift, self._dx)

    def _conjugation(self, m):
        """Apply the factorization ``m`` columns back, in the wave's frame."""
        p = self.problem
        N, nl = p.ref.N, p.ref.nlev  # rho dofs are column-major: c * nlev + k
        if p.prescribed.thickness is not None:
            return (lambda r: np.roll(r, -m * nl)), (lambda y: np.roll(y, m * nl))

        def forward(r):
            return np.concatenate([np.roll(r[:N], -m * nl), np.roll(r[N:], -m)])

        def backward(y):
            return np.concatenate([np.roll(y[:N], m * nl), np.roll(y[N:], m)])

        return forward, backward

    # -- one attempt -----------------------------------------------------------------
    def _where(self, i):
        """(x, z) of unknown ``i`` (a rho dof, or a column of h: z = 0)."""
        p = self.problem
        h = self.history[0][2]
        if i is None:
            return None
        if i >= p.ref.N:
            return float(p.ref.x_dof[p.ref.grid[i - p.ref.N, 0]]), 0.0
        return float(p.ref.x_dof[i]), float(p.ref.s_dof[i] * h[p.ref.col[i]])

    def _context(self, dt):
        """Step context (BDF coefficients) and the predictor of the new state."""
        times = np.array([h[0] for h in self.history])
        order = self.scheme.used(len(self.history))
        t_new = times[0] + dt
        a = Scheme(self.scheme.name, order).coefficients(t_new, times)
        b_rho = sum(a[j + 1] * self.history[j][1] for j in range(order))
        b_h = sum(a[j + 1] * self.history[j][2] for j in range(order))
        ctx = StepContext(t_new, dt, float(a[0]), b_rho, b_h, frame=self._frame_speed)
        ctx.cache["coefficients"] = a
        # predictor: extrapolation through order+1 past points when available
        npred = min(len(self.history), order + 1)
        wpred = extrapolation_weights(t_new, times[:npred])
        rho = sum(wpred[j] * self.history[j][1] for j in range(npred))
        h = sum(wpred[j] * self.history[j][2] for j in range(npred))
        return ctx, order, npred, rho, h

    def _evaluate(self, x):
        """Residual of both equations and what the Jacobian needs (``aux``)."""
        p, ctx = self.problem, self._ctx
        N = p.ref.N
        prescribed_h = p.prescribed.thickness is not None
        rho, h = (x, None) if prescribed_h else (x[:N], x[N:])
        if self.two_threads is not None:
            R, F, Ihat = self.two_threads.evaluate(rho, h, ctx)
            return R, (F, Ihat)
        Q = Psi = Ihat = None
        if p.prescribed.velocity is None or not prescribed_h:
            Q, Psi, Ihat = p.column_integrals(rho)
        F = p.fields(rho, h, ctx, Q, Psi)
        R = p.rho_residual(rho, F, ctx)
        if not prescribed_h:
            R = np.concatenate([R, p.h_residual(h, ctx, Ihat)])
        return R, (F, Ihat)

    def _jacobian(self, x, aux):
        p, ctx = self.problem, self._ctx
        self._lu_source = (np.array(x, copy=True), ctx)  # for a checkpoint (_lu_data)
        F, Ihat = aux
        if p.prescribed.thickness is not None:
            return p.rho_jacobian(x, F, ctx)
        N = p.ref.N
        if self.two_threads is not None:
            return self.two_threads.jacobian(x[:N], x[N:], F, ctx, Ihat)
        return p.coupled_jacobian(x[:N], x[N:], F, ctx, Ihat)

    def _on_refresh(self):
        self._lu_key = (round(self._ctx.dt, 12), float(self._ctx.a0))
        self._lu_step = self.nstep
        self._lu_t = self._ctx.t
        self.stats["jacobians"] += 1

    def _keep_or_drop_lu(self, ctx):
        """Drop the kept factorization when the step's ``a0/dt`` changed by more
        than half or it is ``jacobian_age`` steps old; else move it with the wave."""
        key = (round(ctx.dt, 12), float(ctx.a0))
        lin = self.linear
        if lin.ready and self.refresh_on_step_change and (
                self._lu_key is None
                or abs(self._lu_key[1] / self._lu_key[0] - key[1] / key[0])
                > 0.5 * abs(key[1] / key[0])):
            lin.invalidate()
        if self.nstep - self._lu_step >= self.options.jacobian_age:
            lin.invalidate()
        shift = self._lu_columns(ctx.t) if lin.ready else 0
        lin.conjugation = self._conjugation(shift) if shift else None
        if shift:
            self.stats["translated_factorizations"] += 1

    def _first_iterate(self, rho, h, t_new):
        """Newton's start: the predictor, or the translated newest state when its
        residual is smaller ("auto"; after a win it is trusted for 9 steps
        unless its residual jumps)."""
        prescribed_h = self.problem.prescribed.thickness is not None
        x = rho if prescribed_h else np.concatenate([rho, h])
        moved = self._travelling_start(t_new) if self.start != "extrapolation" else None
        self.last_start = "extrapolation"
        if moved is None:
            return x, None
        xm = moved[0] if prescribed_h else np.concatenate(moved)
        Em = self._evaluate(xm)
        rn_m = float(np.linalg.norm(Em[0])) if np.all(np.isfinite(Em[0])) else math.inf
        trusted = self.start == "travelling" or (self._trust > 0 and rn_m <= 4.0 * self._rn_start)
        E = None if trusted else self._evaluate(x)
        if math.isfinite(rn_m) and (trusted or not np.all(np.isfinite(E[0]))
                                    or rn_m < np.linalg.norm(E[0])):
            if not trusted:
                self._trust = 10
            self.last_start = "travelling"
            self.stats["travelling_starts"] += 1
            self._trust -= 1
            return xm, Em
        self._trust = 0
        return x, E

    def _newton_parts(self, mass0):
        """Update test, limiter, Anderson weights, mass restoration, mesh check."""
        p, o = self.problem, self.options
        N = p.ref.N
        prescribed_h = p.prescribed.thickness is not None

        def size(d, x):
            dr = float(np.max(np.abs(d[:N])))
            if prescribed_h:
                return dr
            return max(dr, float(np.max(np.abs(d[N:]))) / (1.0 + float(np.max(np.abs(x[N:])))))

        def limit(d, x):
            """Damping: no column loses more than half its thickness in one update."""
            if not prescribed_h:
                h = x[N:]
                dec = d[N:] < -0.5 * h
                if np.any(dec):
                    d = d * float(np.min(0.5 * h[dec] / -d[N:][dec]))
            return d

        def weights(x):
            w = np.ones(len(x))
            if not prescribed_h:
                w[N:] = 1.0 / (1.0 + float(np.max(np.abs(x[N:]))))
            return w

        def finalize(x):
            if prescribed_h:
                return x
            x = x.copy()
            if p.ref.periodic:
                x[N:] += (mass0 - p.mass(x[N:])) / p.ref.area  # mass to round-off
            else:  # the thickness equation summed over its free rows to round-off
                x[N:] = p.restore_conservation(x[:N], x[N:], self._ctx)
            return x

        def check(x, d, alpha, state):
            if not prescribed_h:
                hmin = float(np.min(x[N:]))
                if hmin <= o.h_min:
                    i = int(np.argmin(x[N:]))
                    raise state.fail(f"collapsing mesh: h = {hmin:.3g} <= h_min = {o.h_min:g}",
                                     N + i, fatal=True)

        return UpdateTest(o.newton_tol, size, self.rate), limit, weights, finalize, check

    def _attempt(self, dt) -> _Attempt:
        p, o = self.problem, self.options
        ctx, order, npred, rho, h = self._context(dt)
        self._ctx = ctx
        rho_pred, h_pred = rho.copy(), h.copy()
        h = np.maximum(h, 0.5 * self.history[0][2])  # keep the Newton start admissible
        # extrapolation overshoots the jammed state rho = 1 (bed, static zones): clip the
        # start (the error estimate uses the unclipped predictor)
        rho = np.minimum(rho, np.maximum(1.0, self.history[0][1]))
        self._keep_or_drop_lu(ctx)
        x0, first = self._first_iterate(rho, h, ctx.t)
        criterion, limit, weights, finalize, check = self._newton_parts(
            p.mass(self.history[0][2]))

        def count():
            self.stats["newton_iterations"] += 1

        self._rn_start = math.inf
        try:
            res = newton(self._evaluate, self.linear, x0, criterion=criterion,
                         search=LineSearch(tries=6, give_up="accept", accept_below=1e-13),
                         maxiter=o.newton_max, anderson=Anderson(o.anderson, weights),
                         limit=limit, norm=lambda v: float(np.linalg.norm(v)),
                         finalize=finalize, check=check, progress=True, what="Newton",
                         history_last=12, on_iteration=count, initial=first)
        except ConvergenceError as e:
            self._rn_start = e.residuals[0] if e.residuals else math.inf
            raise
        self._rn_start = res.residuals[0]
        N = p.ref.N
        x = res.x
        rho_n, h_n = (x, h) if p.prescribed.thickness is not None else (x[:N], x[N:])
        return _Attempt(rho_n, h_n, rho_pred, h_pred, order, npred, res.iterations,
                        res.factorizations, ctx)

    # -- the loop -----------------------------------------------------------------------
    def _failed(self, e: ConvergenceError, dt, messages):
        """A failed attempt: cut the step by 4, or stop the run at ``dt_min``."""
        o = self.options
        self.linear.invalidate()
        self.rate.reset()
        self._trust = 0  # compare both starts again
        t_new = self.t + dt
        place = self._where(e.where)
        where = f" at x = {place[0]:.4g}, z = {place[1]:.4g}" if place else ""
        what = str(e)  # the reason and the residual history
        if e.fatal and dt <= o.dt_min * 4:
            raise SolverStop(f"run stopped at t = {t_new:.6g}: {what}{where}", t_new,
                             place) from None
        if dt <= o.dt_min:
            raise SolverStop(f"run stopped at t = {t_new:.6g}: {what}{where}, at the smallest "
                             f"time step dt = {dt:.3g} (dt_min = {o.dt_min:g})", t_new,
                             place) from None
        new = max(dt / 4.0, o.dt_min)
        msg = f"t = {self.t:.6g}: step cut dt {dt:.4g} -> {new:.4g} ({what})"
        self.log(msg)
        messages.append(msg)
        self.stats["cuts"] += 1
        self.dt = new
        self.dt_cap = 0.7 * dt  # do not grow straight back into the failure

    def _next_dt(self, target):
        """The step towards ``target``: capped, and landing on it without a sliver
        (the last two steps before it share what is left)."""
        limit = min(self.dt, self.options.dt_max, self._cfl_cap())
        rest = target - self.t
        dt = rest if rest <= limit * (1 + 1e-9) else (0.5 * rest if rest < 2.0 * limit else limit)
        return dt, limit

    def _try_step(self, target, messages):
        """Attempts until one converges within the error tolerance."""
        rejected = 0
        if self.frame is not None:
            t, _, h = self.history[0]
            self._frame_speed = float(self.frame.speed_for_step(t, h))
        while True:
            dt, limit = self._next_dt(target)
            try:
                att = self._attempt(dt)
            except ConvergenceError as e:
                self._failed(e, dt, messages)
                continue
            err = 0.0
            if self.adaptive and att.npred == att.order + 1:
                err = self._error(att)
                if err > 1.0 and dt > self.options.dt_min:
                    fac = max(0.2, 0.9 * err ** (-1.0 / (att.order + 1)))
                    new = max(dt * fac, self.options.dt_min)
                    msg = f"t = {self.t:.6g}: step rejected (error {err:.3g}), dt -> {new:.4g}"
                    self.log(msg)
                    messages.append(msg)
                    rejected += 1
                    self.stats["rejected"] += 1
                    self.dt = new
                    continue
            return att, dt, limit, err, rejected

    def advance(self, t_end, stop_times=()):
        """Generate :class:`StepInfo` for every accepted step until ``t_end``;
        steps land exactly on ``stop_times`` and ``t_end``."""
        o = self.options
        h0 = self.history[0][2]
        if self.problem.prescribed.thickness is None and float(np.min(h0)) <= o.h_min:
            i = int(np.argmin(h0))
            raise SolverStop(f"run stopped at t = {self.t:.6g}: collapsing mesh: h = "
                             f"{float(h0[i]):.3g} <= h_min = {o.h_min:g} at x = "
                             f"{float(self.problem.ref.x_dof[self.problem.ref.grid[i, 0]]):.4g}"
                             ", z = 0", self.t,
                             (float(self.problem.ref.x_dof[self.problem.ref.grid[i, 0]]), 0.0))
        stops = sorted(t for t in stop_times if t > self.t + 1e-12)
        while self.t < t_end - 1e-12 * max(1.0, abs(t_end)):
            target = min([t_end] + [s for s in stops if s > self.t + 1e-12])
            messages = []
            att, dt, limit, err, rejected = self._try_step(target, messages)
            self._accept(att)
            self._check_front(att.h)
            self.nstep += 1
            if self.adaptive:
                fac = 2.0 if err == 0.0 else min(2.0, max(0.2, 0.9 * err ** (-1.0 / (att.order
                                                                                    + 1))))
                if 1.0 <= fac < 1.25:
                    fac = 1.0  # hysteresis: keep the step (and the factorization)
                proposed = dt * fac
                landed = dt < limit * (1 - 1e-12)  # shortened to land on a stop time
                self.dt = min(max(proposed, self.dt) if landed else proposed, o.dt_max,
                              self.dt_cap)
                self.dt_cap *= 1.1  # the cap after a Newton failure relaxes step by step
            yield StepInfo(self.nstep, att.ctx.t, dt, att.order, att.iterations, att.jacobians,
                           err, rejected, self.dt, messages)

    def _check_frame(self, h):
        """Stop where the front left the frame: it came within a tenth of the room ahead
        of its target from the inflow boundary
        (:meth:`~pft_fem.avalanche.frame.FrameController.escaping`)."""
        escaped = self.frame.escaping(h) if self.frame is not None else None
        if escaped is None:
            return
        xi, limit = escaped
        raise SolverStop(
            f"run stopped at t = {self.t:.6g}: the front left the frame: it is at "
            f"x = {xi:.4g}, {self.frame.L - xi:.3g} from the inflow boundary at "
            f"x = {self.frame.L:g} (the frame keeps it behind x = {limit:.4g}; the frame's "
            f"speed is {self.frame.speed:.3g}): start the frame faster ([frame] speed) or "
            "pull harder ([frame] gain)", self.t, (xi, 0.0))

    def _check_front(self, h):
        """On an open domain, stop where the front left the frame (:meth:`_check_frame`),
        or where ``h`` ahead of the highest column falls more
        than ``max_undershoot`` below the bed entering at the inflow: the jammed bed
        ahead of a front cannot thin, so that is the discrete front oscillating (on the
        fate map's mu0 = 0.5 points the runs that went on from such a state piled up a
        jammed heap; resolved fronts fall 0.3 at most)."""
        hb, lim = self.problem.inflow_thickness, self.options.max_undershoot
        if hb is None or self.problem.prescribed.thickness is not None:
            return
        self._check_frame(h)
        if lim <= 0.0:
            return
        ref = self.problem.ref
        ny = getattr(ref, "ncy", 1)  # a 3-D bed: each row of columns along x
        rows = np.asarray(h).reshape(-1, ny)
        for iy in range(ny):
            row = rows[:, iy]
            ip = int(np.argmax(row))
            j = ip + int(np.argmin(row[ip:]))
            if hb - float(row[j]) > lim:
                x = ref.x_col
                where = "" if ny == 1 else f", y = {float(ref.y_col[iy]):.4g}"
                raise SolverStop(
                    f"run stopped at t = {self.t:.6g}: the front is not resolved: h = "
                    f"{float(row[j]):.4g} at x = {float(x[j]):.4g}{where}, ahead of the "
                    f"highest column (x = {float(x[ip]):.4g}), falls "
                    f"{hb - float(row[j]):.3g} below the bed h_bed = {hb:.4g} "
                    f"(max_undershoot = {lim:g}): refine the columns at the front "
                    "(dx_front) or its levels (Nz)", self.t, (float(x[j]), 0.0))

    def _accept(self, att: _Attempt):
        """The attempt becomes the newest state: history, frame, mass budget."""
        ctx = att.ctx
        a = ctx.cache["coefficients"]
        while len(self.budget) < len(self.history):  # states put in the history by hand
            self.budget.append(self.problem.mass(self.history[len(self.budget)][2]))
        self.rates = self.problem.boundary_rates(att.rho, att.h, ctx)
        past = sum(a[j + 1] * self.budget[j] for j in range(len(a) - 1))
        self.budget.insert(0, (ctx.dt * (self.rates[0] - self.rates[1]) - past) / a[0])
        self.history.insert(0, (ctx.t, att.rho, att.h))
        del self.history[self.scheme.order + 1:]
        del self.budget[self.scheme.order + 1:]
        if self.frame is not None:
            self.frame.advance(ctx.frame, ctx.dt)
            self.frame.observe(ctx.t, att.h)

    @property
    def frame_position(self) -> float:
        """``X(t)``: how far the frame has moved down the slope."""
        return self.frame.position if self.frame is not None else 0.0

    @property
    def frame_speed(self) -> float:
        return self._frame_speed

    def _error(self, att: _Attempt):
        """Milne estimate of the local error (RMS or max norm, scaled)."""
        order, ctx = att.order, att.ctx
        times = np.array([x[0] for x in self.history])
        a = Scheme(self.scheme.name, order).coefficients(ctx.t, times)
        npred = order + 1
        w = extrapolation_weights(ctx.t, times[:npred])
        # test polynomial y = (t - t_new)^(order+1)
        y = (times[:npred] - ctx.t) ** (order + 1)
        e_c = -float(np.dot(a[1:order + 1], y[:order])) / a[0]
        e_p = float(np.dot(w, y))
        fac = abs(e_c / (e_c - e_p)) if e_c != e_p else 1.0
        o = self.options
        er = np.abs(att.rho - att.rho_pred) / (o.atol + o.rtol * np.abs(att.rho))
        eh = np.abs(att.h - att.h_pred) / (o.atol + o.rtol * np.abs(att.h))
        if o.error_norm == "max":
            return fac * float(max(np.max(er), np.max(eh)))
        return fac * float(max(np.sqrt(np.mean(er**2)), np.sqrt(np.mean(eh**2))))
