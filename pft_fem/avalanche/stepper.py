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
after the last refresh, when :math:`a_0/\Delta t` changed by more than 20 %,
or when it is ``jacobian_age`` steps old.  It ends when the max-norm update
of rho and the relative update of ``h`` are below ``newton_tol``; ``h`` is then
shifted uniformly by the (tolerance-sized) mass defect so that
:math:`\int h\,dx` is conserved to round-off.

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
Below ``dt_min`` the run stops with :class:`SolverStop` naming the time and
the place of the largest residual.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from .problem import AvalancheProblem, AvalancheState, StepContext

__all__ = ["SCHEMES", "Scheme", "TimeStepper", "StepInfo", "SolverStop", "scheme_by_name"]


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
    log
        Callable receiving the log messages (step cuts, rejections).
    """

    def __init__(self, problem: AvalancheProblem, state: AvalancheState, scheme="bdf2",
                 dt=0.1, adaptive=True, rtol=1e-3, atol=1e-3, dt_min=1e-6, dt_max=math.inf,
                 newton_tol=1e-4, newton_max=15, jacobian_age=25, h_min=1e-3, error_norm="rms",
                 refresh_contraction=0.3, log=None):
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
        self.stats = {"jacobians": 0, "newton_iterations": 0, "rejected": 0, "cuts": 0}

    # -- state ----------------------------------------------------------------
    @property
    def state(self) -> AvalancheState:
        t, r, h = self.history[0]
        return AvalancheState(t, r, h)

    @property
    def t(self):
        return self.history[0][0]

    def invalidate_jacobian(self):
        """Drop the kept factorization (the next step refactors)."""
        self.lu = None
        self._lu_key = None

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
            F, Ihat = aux
            J = (p.rho_jacobian(rho, F, ctx) if prescribed_h
                 else p.coupled_jacobian(rho, h, F, ctx, Ihat))
            try:
                self.lu = spla.splu(J.tocsc(), permc_spec="MMD_AT_PLUS_A",
                                    diag_pivot_thresh=0.1, options={"SymmetricMode": True})
            except RuntimeError as e:
                raise _Fail(f"singular Jacobian ({e})", t_new, None) from None
            self._lu_key = key
            self._lu_step = self.nstep
            self.stats["jacobians"] += 1

        R, aux = evaluate(rho, h)
        if not np.all(np.isfinite(R)):
            raise _Fail("non-finite residual (NaN)", t_new, self._where(R[:N]))
        rn = float(np.linalg.norm(R))
        jacs = 0
        dr = math.inf
        for it in range(1, self.newton_max + 1):
            self.stats["newton_iterations"] += 1
            fresh = False
            if self.lu is None:
                factorize(rho, h, aux)
                jacs += 1
                fresh = True
            while True:
                d = self.lu.solve(-R)
                if not np.all(np.isfinite(d)):
                    raise _Fail("non-finite Newton update (NaN)", t_new, self._where(d[:N]))
                if not prescribed_h:
                    # damping: no column loses more than half its thickness in one update
                    dec = d[N:] < -0.5 * h
                    if np.any(dec):
                        d = d * float(np.min(0.5 * h[dec] / -d[N:][dec]))
                small = float(np.max(np.abs(d[:N]))) <= self.newton_tol and (
                    prescribed_h or float(np.max(np.abs(d[N:])))
                    <= self.newton_tol * (1.0 + float(np.max(np.abs(h)))))
                if small and it > 1:  # converged: the update is below the tolerance
                    rho = rho + d[:N]
                    if not prescribed_h:
                        h = h + d[N:]
                        h = h + (mass0 - p.mass(h)) / p.ref.L  # mass to round-off
                    return rho, h, rho_pred, h_pred, order, npred, it, jacs, ctx
                # backtracking line search on the residual norm
                alpha = 1.0
                for _ in range(5):
                    rho_t = rho + alpha * d[:N]
                    h_t = h + alpha * d[N:] if not prescribed_h else h
                    R_t, aux_t = evaluate(rho_t, h_t)
                    rn_t = float(np.linalg.norm(R_t)) if np.all(np.isfinite(R_t)) else math.inf
                    if rn_t <= (1.0 - 1e-4 * alpha) * rn or rn_t < 1e-13:
                        break
                    alpha *= 0.5
                if rn_t <= (1.0 - 1e-4 * alpha) * rn or rn_t < 1e-13 or fresh:
                    break
                # no decrease with an older Jacobian: refresh it and retry
                factorize(rho, h, aux)
                jacs += 1
                fresh = True
            if not math.isfinite(rn_t):
                raise _Fail("non-finite residual (NaN)", t_new, self._where(R_t[:N]))
            contraction = rn_t / rn if rn > 0 else 0.0
            rho, h, R, aux, rn = rho_t, h_t, R_t, aux_t, rn_t
            dr = alpha * float(np.max(np.abs(d[:N])))
            dh = 0.0
            if not prescribed_h:
                dh = alpha * float(np.max(np.abs(d[N:]))) / (1.0 + float(np.max(np.abs(h))))
                hmin = float(np.min(h))
                if hmin <= self.h_min:
                    i = int(np.argmin(h))
                    raise _Fail(f"collapsing mesh: h = {hmin:.3g} <= h_min = {self.h_min:g}",
                                t_new, (float(p.ref.x_col[i]), 0.0), fatal_if_small=True)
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
                raise _Fail(f"Newton makes no progress in {it} iterations (residual {rn:.2e})",
                            t_new, self._where(R[:N]))
            if alpha < 0.1 and fresh and contraction > 0.95:
                raise _Fail(f"Newton stalls (residual {rn:.2e}, damping {alpha:.3g})", t_new,
                            self._where(R[:N]))
        raise _Fail(f"Newton did not converge in {self.newton_max} iterations (last update "
                    f"{dr:.2e}, residual {rn:.2e})", t_new, self._where(R[:N]))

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
                dt = min(self.dt, self.dt_max, target - self.t)
                if target - self.t - dt < 1e-9 * dt:
                    dt = target - self.t
                try:
                    (rho, h, rho_p, h_p, order, npred, its, jacs,
                     ctx) = self._attempt(dt)
                except _Fail as f:
                    self.lu = None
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
                landed = dt < self.dt * (1 - 1e-12)  # shortened to land on a stop time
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


class _Fail(Exception):
    def __init__(self, what, time, place, fatal_if_small=False):
        super().__init__(what)
        self.what = what
        self.time = time
        self.place = place
        self.fatal_if_small = fatal_if_small

