r"""Implicit time stepping of the coupled (rho, h) system.

**Schemes** (by name, :data:`SCHEMES`): ``backward_euler`` (order 1) and
``bdf2`` (order 2, variable step), both L-stable.  For either, the derivative
at the new time is :math:`\dot y^{n+1} = (a_0 y^{n+1} + \sum_j a_j y^j)/\Delta t`
with the coefficients of the Lagrange polynomial through the step's nodes.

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
:class:`_Anderson`) of it removes most of that loss.  It ends when the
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
whole columns (period 1 for P1/Q1, 2 for P2/Q2, :func:`_column_period`), the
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
import scipy.sparse.linalg as spla

from ..newton import residual_history_text
from .problem import AvalancheProblem, AvalancheState, StepContext

STARTS = ("auto", "extrapolation", "travelling")

__all__ = ["SCHEMES", "STARTS", "Scheme", "TimeStepper", "StepInfo", "SolverStop", "scheme_by_name"]


class SolverStop(RuntimeError):
    """The run cannot continue (NaN, collapsing mesh, failure at dt_min).

    ``time`` and ``place`` (x, z) say where; the message says what."""

    def __init__(self, message, time=math.nan, place=None):
        super().__init__(message)
        self.time = time
        self.place = place


@dataclass(frozen=True)
class Scheme:
    name: str
    order: int

    def coefficients(self, t_new, times):
        """``a`` (for the new time first, then each history time) of the BDF formula."""
        nodes = np.concatenate([[t_new], times[: self.order]])
        dt = t_new - times[0]
        a = np.zeros(len(nodes))
        for j in range(len(nodes)):
            # derivative of the j-th Lagrange basis polynomial at t_new
            others = [m for m in range(len(nodes)) if m != j]
            denom = np.prod([nodes[j] - nodes[m] for m in others])
            total = 0.0
            for k in others:
                prod = 1.0
                for m in others:
                    if m != k:
                        prod *= t_new - nodes[m]
                total += prod
            a[j] = total / denom * dt
        return a

    def used(self, nhist):
        return min(self.order, nhist)


SCHEMES = {"backward_euler": Scheme("backward_euler", 1), "bdf2": Scheme("bdf2", 2)}


def scheme_by_name(name) -> Scheme:
    if name not in SCHEMES:
        raise ValueError(f"unknown time scheme {name!r}; valid schemes: {', '.join(SCHEMES)}")
    return SCHEMES[name]


def _extrapolation_weights(t_new, times):
    """Lagrange weights extrapolating the values at ``times`` to ``t_new``."""
    w = np.ones(len(times))
    for j in range(len(times)):
        for m in range(len(times)):
            if m != j:
                w[j] *= (t_new - times[m]) / (times[j] - times[m])
    return w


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


class TimeStepper:
    """Advance an :class:`AvalancheProblem` in time (a generator of steps).

    Parameters
    ----------
    scheme
        A name of :data:`SCHEMES`.
    dt
        First step.
    adaptive
        Error control on (default) or fixed steps.
    rtol, atol
        Error tolerances of the controller.
    newton_tol, newton_max
        Tolerance (max-norm update of rho, relative update of h) and cap of the
        Newton iterations of a step.
    anderson
        Depth of the Anderson acceleration of the kept-LU iteration (0: off).
    start
        Newton's first iterate, a name of :data:`STARTS` (see the module docs).
    front_cfl
        Column spacings the measured translation may move per step (0: no cap).
    translate_lu
        Apply a kept factorization in the wave's frame (see the module docs).
    log
        Callable receiving the log messages (step cuts, rejections).
    """

    def __init__(self, problem: AvalancheProblem, state: AvalancheState, scheme="bdf2",
                 dt=0.1, adaptive=True, rtol=1e-3, atol=1e-3, dt_min=1e-6, dt_max=math.inf,
                 newton_tol=1e-4, newton_max=15, jacobian_age=25, h_min=1e-3, error_norm="rms",
                 refresh_contraction=0.3, anderson=5, start="auto", front_cfl=2.0,
                 translate_lu=True, log=None):
        self.problem = problem
        self.scheme = scheme_by_name(scheme) if isinstance(scheme, str) else scheme
        self.history = [(state.t, state.rho.copy(), state.h.copy())]
        self.dt = float(dt)
        self.adaptive = adaptive
        self.rtol, self.atol = rtol, atol
        self.dt_min, self.dt_max = dt_min, dt_max
        self.newton_tol, self.newton_max = newton_tol, newton_max
        self.jacobian_age = jacobian_age
        self.refresh_contraction = refresh_contraction
        self.anderson = int(anderson)
        if start not in STARTS:
            raise ValueError(f"unknown Newton start {start!r}; valid: {', '.join(STARTS)}")
        self.start = start
        self.last_start = None
        self.front_cfl = float(front_cfl)
        self._speed_cache = (None, None)
        self.translate_lu = bool(translate_lu)
        xc = problem.ref.x_col
        self._dx = problem.ref.L / len(xc)
        self._uniform_columns = bool(np.allclose(np.diff(np.append(xc, problem.ref.L)),
                                                 self._dx, rtol=1e-9, atol=0.0))
        self._period = _column_period(problem.ref) if self._uniform_columns else None
        self._lu_t = None  # time of the state whose Jacobian is factorized
        self._trust = 0  # steps the translated start is taken without comparing
        self._rn_start = math.inf  # residual of the last step's first iterate
        self.refresh_on_step_change = True
        self.dt_cap = math.inf  # step cap after a Newton failure
        self.h_min = h_min
        if error_norm not in ("rms", "max"):
            raise ValueError(f"unknown error norm {error_norm!r}; valid: 'rms', 'max'")
        self.error_norm = error_norm
        self.log = log or (lambda msg: None)
        self.nstep = 0
        self.lu = None
        self._lu_key = None
        self._lu_step = -10**9
        self._theta_fresh = 0.0  # contraction observed right after the last refresh
        # all work, failed and rejected attempts included
        self.stats = {"jacobians": 0, "newton_iterations": 0, "rejected": 0, "cuts": 0,
                      "travelling_starts": 0, "translated_factorizations": 0}

    # -- state ----------------------------------------------------------------
    @property
    def state(self) -> AvalancheState:
        t, r, h = self.history[0]
        return AvalancheState(t, r, h)

    @property
    def t(self):
        return self.history[0][0]

    def invalidate_jacobian(self):
        """Drop the kept factorization (the next step refactors) and what the
        Newton start learnt (the next step compares both starts again)."""
        self.lu = None
        self._lu_key = None
        self._trust = 0
        self._rn_start = math.inf

    def checkpoint_data(self) -> dict:
        d = {"nstep": self.nstep, "dt": self.dt, "nhist": len(self.history),
             "dt_cap": self.dt_cap}
        for i, (t, r, h) in enumerate(self.history):
            d[f"t{i}"] = t
            d[f"rho{i}"] = r
            d[f"h{i}"] = h
        for k, v in self.stats.items():
            d[f"stat_{k}"] = v
        return d

    def restore(self, d: dict):
        self.nstep = int(d["nstep"])
        self.dt = float(d["dt"])
        self.dt_cap = float(d.get("dt_cap", math.inf))
        self.history = [(float(d[f"t{i}"]), np.array(d[f"rho{i}"]), np.array(d[f"h{i}"]))
                        for i in range(int(d["nhist"]))]
        for k in self.stats:
            if f"stat_{k}" in d:
                self.stats[k] = int(d[f"stat_{k}"])
        self.invalidate_jacobian()

    def _speed(self):
        """Speed of the translation that maps the oldest kept thickness onto the
        newest (None without two states, uniform columns or a varying ``h``)."""
        if (len(self.history) < 2 or not self._uniform_columns
                or self.problem.prescribed.thickness is not None):
            return None
        key = (self.history[0][0], self.history[-1][0])
        if self._speed_cache[0] != key:
            (t1, _, h1), (t0, _, h0) = self.history[0], self.history[-1]
            sigma = _translation(h1, h0, self._dx)
            self._speed_cache = (key, None if sigma is None else sigma / (t1 - t0))
        return self._speed_cache[1]

    def _cfl_cap(self):
        """Largest step with which the measured translation moves at most
        ``front_cfl`` column spacings (inf when off or nothing moves)."""
        c = self._speed() if self.front_cfl > 0 else None
        return self.front_cfl * self._dx / abs(c) if c else math.inf

    def _lu_columns(self, t_new):
        """Whole columns (a multiple of the mesh's period) that the wave moved
        between the factorized state and ``t_new``; 0 if unknown."""
        c = (self._speed() if self.translate_lu and self._period and self._lu_t is not None
             else None)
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
        rho = _periodic_shift(r1.reshape(ref.ncol, ref.nlev), shift, self._dx).ravel()
        return rho, _periodic_shift(h1, shift, self._dx)

    # -- one attempt -----------------------------------------------------------------
    def _where(self, vec):
        """(x, z) of the dof where |vec| is largest (or the first NaN)."""
        p = self.problem
        bad = np.nonzero(~np.isfinite(vec))[0]
        i = int(bad[0]) if bad.size else int(np.argmax(np.abs(vec)))
        h = self.history[0][2]
        return float(p.ref.x_dof[i]), float(p.ref.s_dof[i] * h[p.ref.col[i]])

    def _attempt(self, dt):
        p = self.problem
        sch = self.scheme
        times = np.array([h[0] for h in self.history])
        order = sch.used(len(self.history))
        t_new = times[0] + dt
        a = Scheme(sch.name, order).coefficients(t_new, times)
        b_rho = sum(a[j + 1] * self.history[j][1] for j in range(order))
        b_h = sum(a[j + 1] * self.history[j][2] for j in range(order))
        ctx = StepContext(t_new, dt, float(a[0]), b_rho, b_h)
        # predictor: extrapolation through order+1 past points when available
        npred = min(len(self.history), order + 1)
        wpred = _extrapolation_weights(t_new, times[:npred])
        rho = sum(wpred[j] * self.history[j][1] for j in range(npred))
        h = sum(wpred[j] * self.history[j][2] for j in range(npred))
        rho_pred, h_pred = rho.copy(), h.copy()
        h = np.maximum(h, 0.5 * self.history[0][2])  # keep the Newton start admissible
        # extrapolation overshoots the jammed state rho = 1 (bed, static zones): clip the
        # start (the error estimate uses the unclipped predictor)
        rho = np.minimum(rho, np.maximum(1.0, self.history[0][1]))
        prescribed_h = p.prescribed.thickness is not None
        model_velocity = p.prescribed.velocity is None
        key = (round(dt, 12), float(a[0]))
        if self.lu is not None and self.refresh_on_step_change and (
                self._lu_key is None
                or abs(self._lu_key[1] / self._lu_key[0] - key[1] / key[0])
                > 0.5 * abs(key[1] / key[0])):
            self.lu = None
        if self.nstep - self._lu_step >= self.jacobian_age:
            self.lu = None
        N = p.ref.N
        mass0 = p.mass(self.history[0][2])

        def evaluate(rho, h):
            Q = Psi = Ihat = None
            if model_velocity or not prescribed_h:
                Q, Psi, Ihat = p.column_integrals(rho)
            F = p.fields(rho, h, ctx, Q, Psi)
            R = p.rho_residual(rho, F, ctx)
            if not prescribed_h:
                R = np.concatenate([R, p.h_residual(h, ctx, Ihat)])
            return R, (F, Ihat)

        def factorize(rho, h, aux):
            nonlocal shift
            F, Ihat = aux
            J = (p.rho_jacobian(rho, F, ctx) if prescribed_h
                 else p.coupled_jacobian(rho, h, F, ctx, Ihat))
            try:
                self.lu = spla.splu(J.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                    diag_pivot_thresh=0.1, options={"SymmetricMode": True})
            except RuntimeError as e:
                raise fail(f"singular Jacobian ({e})", None) from None
            self._lu_key = key
            self._lu_step = self.nstep
            self._lu_t = t_new
            shift = 0  # the new factorization is of the current state
            self.stats["jacobians"] += 1
            aa.clear()  # the preconditioned map changed

        # a kept factorization of an earlier state of a travelling wave is used in
        # the wave's frame: translated by the whole columns the wave moved since
        shift = self._lu_columns(t_new) if self.lu is not None else 0
        if shift:
            self.stats["translated_factorizations"] += 1

        def solve(r):
            m = shift
            if m == 0:
                return self.lu.solve(r)
            nl = p.ref.nlev  # rho dofs are column-major: c * nlev + k
            y = self.lu.solve(np.concatenate([np.roll(r[:N], -m * nl), np.roll(r[N:], -m)]))
            return np.concatenate([np.roll(y[:N], m * nl), np.roll(y[N:], m)])

        moved = self._travelling_start(t_new) if self.start != "extrapolation" else None
        self.last_start = "extrapolation"
        R = None
        if moved is not None:
            # the same state carried along by the wave's own translation: far better
            # than extrapolation in time where a steep front moves
            R_m, aux_m = evaluate(*moved)
            rn_m = float(np.linalg.norm(R_m)) if np.all(np.isfinite(R_m)) else math.inf
            # "auto" compares with the extrapolation, and after a win trusts the
            # translation for the next 9 steps unless its residual jumps
            trusted = self.start == "travelling" or (
                self._trust > 0 and rn_m <= 4.0 * self._rn_start)
            if not trusted:
                R, aux = evaluate(rho, h)
            if math.isfinite(rn_m) and (
                    trusted or not np.all(np.isfinite(R)) or rn_m < np.linalg.norm(R)):
                if not trusted:
                    self._trust = 10
                (rho, h), R, aux = moved, R_m, aux_m
                self.last_start = "travelling"
                self.stats["travelling_starts"] += 1
                self._trust -= 1
            else:
                self._trust = 0
        if R is None:
            R, aux = evaluate(rho, h)
        if not np.all(np.isfinite(R)):
            raise _Fail("non-finite residual (NaN)", t_new, self._where(R[:N]))
        rn = float(np.linalg.norm(R))
        self._rn_start = rn
        jacs = 0
        dr = math.inf
        hist = self.residual_history = [rn]  # residual norm after each iteration

        def fail(what, place, **kw):
            return _Fail(f"{what}; {residual_history_text(hist, last=12)}", t_new, place, **kw)

        def thin(d, h):
            """Damping: no column loses more than half its thickness in one update."""
            if not prescribed_h:
                dec = d[N:] < -0.5 * h
                if np.any(dec):
                    d = d * float(np.min(0.5 * h[dec] / -d[N:][dec]))
            return d

        def small(d, h):
            return float(np.max(np.abs(d[:N]))) <= self.newton_tol and (
                prescribed_h or float(np.max(np.abs(d[N:])))
                <= self.newton_tol * (1.0 + float(np.max(np.abs(h)))))

        def finish(rho, h, d, it):
            rho = rho + d[:N]
            if not prescribed_h:
                h = h + d[N:]
                h = h + (mass0 - p.mass(h)) / p.ref.L  # mass to round-off
            return rho, h, rho_pred, h_pred, order, npred, it, jacs, ctx

        def unknowns(rho, h):
            return rho if prescribed_h else np.concatenate([rho, h])

        aa = _Anderson(self.anderson, N, prescribed_h)
        for it in range(1, self.newton_max + 1):
            self.stats["newton_iterations"] += 1
            fresh = False
            if self.lu is None:
                factorize(rho, h, aux)
                jacs += 1
                fresh = True
            while True:
                d = solve(-R)
                if not np.all(np.isfinite(d)):
                    raise fail("non-finite Newton update (NaN)", self._where(d[:N]))
                d = thin(d, h)
                if it > 1 and small(d, h):  # converged: the update is below the tolerance
                    return finish(rho, h, d, it)
                step = d
                if aa.active:
                    step = thin(aa.step(unknowns(rho, h), d, h), h)
                # backtracking line search on the residual norm (an accelerated step
                # that does not decrease it is replaced by the plain one first)
                alpha = 1.0
                for _ in range(6):
                    rho_t = rho + alpha * step[:N]
                    h_t = h + alpha * step[N:] if not prescribed_h else h
                    R_t, aux_t = evaluate(rho_t, h_t)
                    rn_t = float(np.linalg.norm(R_t)) if np.all(np.isfinite(R_t)) else math.inf
                    if rn_t <= (1.0 - 1e-4 * alpha) * rn or rn_t < 1e-13:
                        break
                    if step is not d:
                        aa.clear()
                        step = d
                        continue
                    alpha *= 0.5
                if rn_t <= (1.0 - 1e-4 * alpha) * rn or rn_t < 1e-13 or fresh:
                    break
                # no decrease with an older Jacobian: refresh it and retry
                factorize(rho, h, aux)
                jacs += 1
                fresh = True
            aa.record(unknowns(rho, h), d)
            if not math.isfinite(rn_t):
                raise fail("non-finite residual (NaN)", self._where(R_t[:N]))
            contraction = rn_t / rn if rn > 0 else 0.0
            rho, h, R, aux, rn = rho_t, h_t, R_t, aux_t, rn_t
            hist.append(rn)
            dr = alpha * float(np.max(np.abs(d[:N])))
            dh = 0.0
            if not prescribed_h:
                dh = alpha * float(np.max(np.abs(d[N:]))) / (1.0 + float(np.max(np.abs(h))))
                hmin = float(np.min(h))
                if hmin <= self.h_min:
                    i = int(np.argmin(h))
                    raise fail(f"collapsing mesh: h = {hmin:.3g} <= h_min = {self.h_min:g}",
                               (float(p.ref.x_col[i]), 0.0), fatal_if_small=True)
            if alpha == 1.0 and it > 1 and max(dr, dh) <= self.newton_tol:
                if not prescribed_h:
                    # restore the mass to round-off (the Newton tolerance would leave
                    # an error of its size): a uniform shift of h
                    h = h + (mass0 - p.mass(h)) / p.ref.L
                return rho, h, rho_pred, h_pred, order, npred, it, jacs, ctx
            if fresh:
                self._theta_fresh = contraction
            elif contraction > max(self.refresh_contraction, 2.0 * self._theta_fresh):
                self.lu = None  # slower than a fresh Jacobian was: refresh it next iteration
            if it == 1:
                rn_first = rn
            if it >= 6 and rn > 0.1 * rn_first:
                raise fail(f"Newton makes no progress in {it} iterations (residual {rn:.2e})",
                           self._where(R[:N]))
            if alpha < 0.1 and fresh and contraction > 0.95:
                raise fail(f"Newton stalls (residual {rn:.2e}, damping {alpha:.3g})",
                           self._where(R[:N]))
        if self.lu is not None:  # the last iterate may have converged
            d = thin(solve(-R), h)
            if np.all(np.isfinite(d)) and small(d, h):
                return finish(rho, h, d, self.newton_max)
        raise fail(f"Newton did not converge in {self.newton_max} iterations (last update "
                   f"{dr:.2e}, residual {rn:.2e})", self._where(R[:N]))

    # -- the loop -----------------------------------------------------------------------
    def advance(self, t_end, stop_times=()):
        """Generate :class:`StepInfo` for every accepted step until ``t_end``;
        steps land exactly on ``stop_times`` and ``t_end``."""
        h0 = self.history[0][2]
        if self.problem.prescribed.thickness is None and float(np.min(h0)) <= self.h_min:
            i = int(np.argmin(h0))
            raise SolverStop(f"run stopped at t = {self.t:.6g}: collapsing mesh: h = "
                             f"{float(h0[i]):.3g} <= h_min = {self.h_min:g} at x = "
                             f"{float(self.problem.ref.x_col[i]):.4g}, z = 0", self.t,
                             (float(self.problem.ref.x_col[i]), 0.0))
        stops = sorted(t for t in stop_times if t > self.t + 1e-12)
        while self.t < t_end - 1e-12 * max(1.0, abs(t_end)):
            target = min([t_end] + [s for s in stops if s > self.t + 1e-12])
            messages = []
            rejected = 0
            while True:
                limit = min(self.dt, self.dt_max, self._cfl_cap())
                rest = target - self.t
                # land on the stop time without a sliver of a step: the last two
                # steps before it share what is left
                dt = rest if rest <= limit * (1 + 1e-9) else (
                    0.5 * rest if rest < 2.0 * limit else limit)
                try:
                    (rho, h, rho_p, h_p, order, npred, its, jacs,
                     ctx) = self._attempt(dt)
                except _Fail as f:
                    self.lu = None
                    self._trust = 0  # compare both starts again
                    where = (f" at x = {f.place[0]:.4g}, z = {f.place[1]:.4g}"
                             if f.place else "")
                    if f.fatal_if_small and dt <= self.dt_min * 4:
                        raise SolverStop(f"run stopped at t = {f.time:.6g}: {f.what}{where}",
                                         f.time, f.place) from None
                    if dt <= self.dt_min:
                        raise SolverStop(
                            f"run stopped at t = {f.time:.6g}: {f.what}{where}, at the smallest "
                            f"time step dt = {dt:.3g} (dt_min = {self.dt_min:g})",
                            f.time, f.place) from None
                    new = max(dt / 4.0, self.dt_min)
                    msg = (f"t = {self.t:.6g}: step cut dt {dt:.4g} -> {new:.4g} ({f.what})")
                    self.log(msg)
                    messages.append(msg)
                    self.stats["cuts"] += 1
                    self.dt = new
                    self.dt_cap = 0.7 * dt  # do not grow straight back into the failure
                    continue
                err = 0.0
                if self.adaptive and npred == order + 1:
                    err = self._error(rho, h, rho_p, h_p, order, ctx)
                    if err > 1.0 and dt > self.dt_min:
                        fac = max(0.2, 0.9 * err ** (-1.0 / (order + 1)))
                        new = max(dt * fac, self.dt_min)
                        msg = f"t = {self.t:.6g}: step rejected (error {err:.3g}), dt -> {new:.4g}"
                        self.log(msg)
                        messages.append(msg)
                        rejected += 1
                        self.stats["rejected"] += 1
                        self.dt = new
                        continue
                break
            # accept
            self.history.insert(0, (ctx.t, rho, h))
            del self.history[self.scheme.order + 1:]
            self.nstep += 1
            if self.adaptive:
                fac = 2.0 if err == 0.0 else min(2.0, max(0.2, 0.9 * err ** (-1.0 / (order + 1))))
                if 1.0 <= fac < 1.25:
                    fac = 1.0  # hysteresis: keep the step (and the factorization)
                proposed = dt * fac
                landed = dt < limit * (1 - 1e-12)  # shortened to land on a stop time
                self.dt = min(max(proposed, self.dt) if landed else proposed, self.dt_max,
                              self.dt_cap)
                self.dt_cap *= 1.1  # the cap after a Newton failure relaxes step by step
            yield StepInfo(self.nstep, ctx.t, dt, order, its, jacs, err, rejected,
                           self.dt, messages)

    def _error(self, rho, h, rho_p, h_p, order, ctx):
        """Milne estimate of the local error, scaled max norm."""
        times = np.array([x[0] for x in self.history])
        a = Scheme(self.scheme.name, order).coefficients(ctx.t, times)
        npred = order + 1
        w = _extrapolation_weights(ctx.t, times[:npred])
        # test polynomial y = (t - t_new)^(order+1)
        y = (times[:npred] - ctx.t) ** (order + 1)
        e_c = -float(np.dot(a[1:order + 1], y[:order])) / a[0]
        e_p = float(np.dot(w, y))
        fac = abs(e_c / (e_c - e_p)) if e_c != e_p else 1.0
        er = np.abs(rho - rho_p) / (self.atol + self.rtol * np.abs(rho))
        eh = np.abs(h - h_p) / (self.atol + self.rtol * np.abs(h))
        if self.error_norm == "max":
            return fac * float(max(np.max(er), np.max(eh)))
        return fac * float(max(np.sqrt(np.mean(er**2)), np.sqrt(np.mean(eh**2))))


def _column_period(ref):
    """Smallest shift by whole columns (1 or 2) that maps the mesh onto itself
    (element dof sets), or None."""
    e = ref.asm.dofs
    col, lev = ref.col[e], ref.lev[e]

    def canon(c):
        key = np.sort(c * ref.nlev + lev, axis=1)
        return key[np.lexsort(key.T[::-1])]

    base = canon(col)
    for p in (1, 2):
        if ref.ncol % p == 0 and np.array_equal(canon((col + p) % ref.ncol), base):
            return p
    return None


def _periodic_shift(a, shift, dx):
    """Column data ``a`` (first axis along x, periodic, spacing ``dx``) moved by
    ``shift`` towards +x: ``b(x) = a(x - shift)``, linear interpolation."""
    k = shift / dx
    k0 = math.floor(k)
    f = k - k0
    return (1.0 - f) * np.roll(a, k0, axis=0) + f * np.roll(a, k0 + 1, axis=0)


def _translation(h1, h0, dx):
    """Shift ``sigma`` with ``h1(x) ~ h0(x - sigma)`` on the periodic grid (None if
    ``h`` is uniform), ``|sigma| <= L/2``."""
    a, b = h1 - h1.mean(), h0 - h0.mean()
    if not (np.any(a) and np.any(b)):
        return None
    n = len(a)
    cc = np.fft.irfft(np.fft.rfft(a) * np.conj(np.fft.rfft(b)), n=n)
    j = int(np.argmax(cc))
    y0, y1, y2 = cc[(j - 1) % n], cc[j], cc[(j + 1) % n]
    den = y0 - 2.0 * y1 + y2
    k = j + (0.5 * (y0 - y2) / den if den < 0 else 0.0)
    if k > n / 2:
        k -= n
    return k * dx


class _Anderson:
    r"""Anderson acceleration (type II, depth ``m``) of the kept-factorization
    iteration :math:`u \mapsto u + d(u)`, :math:`d = -P^{-1}R(u)`.

    With a factorization ``P`` older than the iterate the iteration converges
    linearly (a contraction of 0.3-0.6 per iteration was measured on the
    paper's case); the step :math:`d_k - (\Delta U + \Delta D)\gamma`, with
    :math:`\gamma` the least-squares fit of :math:`d_k` by the last ``m``
    differences :math:`\Delta D` of the updates, removes the part of the error
    that the past iterations have exposed (for a linear problem it is GMRES).
    The history is dropped when ``P`` changes and when a step is refused by the
    line search; ``h`` enters the fit scaled as in the convergence test."""

    def __init__(self, depth, N, rho_only):
        self.m = int(depth)
        self.N = N
        self.rho_only = rho_only
        self.clear()

    def clear(self):
        self.prev = None
        self.dU, self.dD = [], []

    @property
    def active(self):
        return self.m > 0 and self.prev is not None

    def record(self, u, d):
        if self.m > 0:
            self.prev = (u.copy(), d.copy())

    def step(self, u, d, h):
        pu, pd = self.prev
        self.dU.append(u - pu)
        self.dD.append(d - pd)
        del self.dU[:-self.m], self.dD[:-self.m]
        w = np.ones(len(d))
        if not self.rho_only:
            w[self.N:] = 1.0 / (1.0 + float(np.max(np.abs(h))))
        D = np.stack(self.dD, axis=1)
        gamma = np.linalg.lstsq(D * w[:, None], w * d, rcond=1e-10)[0]
        s = d - (np.stack(self.dU, axis=1) + D) @ gamma
        if not np.all(np.isfinite(s)) or np.linalg.norm(w * s) > 10.0 * np.linalg.norm(w * d):
            self.clear()  # an ill-conditioned fit: take the plain step
            return d
        return s


class _Fail(Exception):
    def __init__(self, what, time, place, fatal_if_small=False):
        super().__init__(what)
        self.what = what
        self.time = time
        self.place = place
        self.fatal_if_small = fatal_if_small

