r"""One Newton iteration for every nonlinear solve of the package.

:func:`newton` solves :math:`R(x) = 0` with

* a *linearization* that supplies the Newton direction: :class:`DirectSolve`
  (a fresh Jacobian every iteration, for the 1-D steady problems and the
  bordered systems of continuation) or
  :class:`~pft_fem.nonlinear.linear.KeptFactorization` (one sparse LU kept
  across iterations and time steps, refreshed when the iteration slows down,
  for the 2-D avalanche problem);
* a backtracking *line search* on the residual norm (:class:`LineSearch`);
* optional Anderson acceleration of the kept-factorization iteration
  (:class:`Anderson`) and an update limiter (e.g. "no column loses more than
  half its thickness");
* a *convergence criterion*: on the residual (:class:`ResidualTest`, with the
  step-size, quadratic-rate and round-off-floor tests of the steady solver)
  or on the update (:class:`UpdateTest`, the time stepper's).

A solve that does not converge raises :class:`ConvergenceError` carrying its
residual history (and, where known, the unknown with the largest residual);
it never returns an unconverged iterate silently.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["ConvergenceError", "ContractionRate", "NewtonResult", "newton", "newton_direct",
           "sparse_solve", "residual_history_text", "DirectSolve", "LineSearch", "ResidualTest",
           "UpdateTest", "Anderson"]


def residual_history_text(residuals, last=None) -> str:
    """``"residual history: [r0, r1, ...]"``, the form every failed Newton solve
    reports; with ``last``, only the last ones after an ellipsis."""
    rs = list(residuals)
    head = ""
    if last is not None and len(rs) > last:
        rs, head = rs[-last:], "..., "
    return "residual history: [" + head + ", ".join(f"{r:.3e}" for r in rs) + "]"


class ConvergenceError(RuntimeError):
    """A nonlinear solve failed.

    Attributes
    ----------
    what
        The reason, without the residual history.
    residuals
        Residual norms of every iteration, first entry the initial guess.
    steps
        Max-norms of the Newton updates taken.
    x
        The last iterate (for diagnosis only).
    where
        Index of the unknown with the largest residual (or update), if known.
    fatal
        True when a smaller step or parameter change cannot help (e.g. a
        collapsing mesh); callers that retry may stop instead.
    iterations
        Iterations done before the failure.
    """

    def __init__(self, message: str, residuals=(), steps=(), x=None, where=None,
                 fatal=False, iterations=0, last=None):
        super().__init__(f"{message}; {residual_history_text(residuals, last=last)}")
        self.what = message
        self.residuals = list(residuals)
        self.steps = list(steps)
        self.x = x
        self.where = where
        self.fatal = fatal
        self.iterations = iterations


@dataclass
class NewtonResult:
    """Outcome of a converged Newton solve."""

    x: np.ndarray
    iterations: int
    residuals: list = field(default_factory=list)
    steps: list = field(default_factory=list)
    damping: list = field(default_factory=list)
    factorizations: int = 0

    @property
    def residual(self) -> float:
        return self.residuals[-1]


def sparse_solve(A, b):
    """Solve ``A x = b`` for sparse or dense ``A``."""
    if sp.issparse(A):
        return spla.spsolve(A.tocsc(), b)
    return np.linalg.solve(A, b)


class DirectSolve:
    """Linearization with a fresh Jacobian at every iteration:
    ``solve(jacobian(x), r)``."""

    kept = False

    def __init__(self, jacobian: Callable, solve: Callable = sparse_solve):
        self.jacobian = jacobian
        self._solve = solve
        self.matrix = None

    def needs_refresh(self) -> bool:
        return True

    def refresh(self, x, aux=None):
        self.matrix = self.jacobian(x)

    def solve(self, r):
        return self._solve(self.matrix, r)

    def observe(self, contraction: float, fresh: bool):
        """Nothing to learn: the Jacobian is always fresh."""

    @property
    def ready(self) -> bool:
        return False


@dataclass(frozen=True)
class LineSearch:
    r"""Backtracking on the residual norm: the step is halved until
    :math:`\|R(x + \alpha d)\| \le (1 - 10^{-4}\alpha)\|R(x)\|` (or below
    ``accept_below``).

    ``tries``: evaluations before giving up (``None``: down to ``min_damping``).
    On failure, ``give_up = "raise"`` raises :class:`ConvergenceError` unless the
    residual is at the round-off floor of a :class:`ResidualTest`;
    ``"accept"`` takes the last trial (a kept factorization is refreshed and the
    search retried first).  ``enabled = False`` takes full steps."""

    enabled: bool = True
    tries: int | None = None
    min_damping: float = 1.0 / 1024
    give_up: str = "raise"
    accept_below: float = 0.0


@dataclass(frozen=True)
class ResidualTest:
    r"""Converged when :math:`\|r\| \le \mathrm{atol} + \mathrm{rtol}\|r_0\|`, or when
    a full step is smaller than ``xtol`` (max-norm, relative to
    :math:`1 + \|x\|_\infty`) and the residual did not grow, or at the round-off
    floor (residual stalled while steps are below ``1e3 xtol``), or when two
    undamped steps show quadratic convergence whose next step (estimated as
    :math:`s_k^3/s_{k-1}^2`) would be below ``xtol``."""

    atol: float = 1e-11
    rtol: float = 0.0
    xtol: float = 1e-12

    def target(self, rn0):
        return self.atol + self.rtol * rn0

    def converged_after(self, x, rn, target, hist, steps, damp) -> bool:
        step, alpha = steps[-1], damp[-1]
        scale = 1.0 + float(np.max(np.abs(x)))
        if alpha == 1.0 and step <= self.xtol * scale and rn <= max(hist[-2], target):
            return True
        if (alpha == 1.0 and len(steps) >= 2 and damp[-2] == 1.0 and steps[-2] > 0
                and step <= 1e-4 * scale and rn <= 1e3 * max(target, 1e-300)
                and step**3 <= self.xtol * scale * steps[-2] ** 2):
            return True
        return len(hist) >= 3 and rn >= 0.5 * hist[-2] and step <= 1e3 * self.xtol * scale


class ContractionRate:
    r"""The contraction :math:`\theta` of a kept factorization's Newton iteration,
    measured over the solves that use it and kept across them (a time stepper's steps):
    after one full step :math:`d_1`, the error left is about
    :math:`\theta/(1 - \theta)\,|d_1|` (Hairer & Wanner, *Solving ODEs II*, IV.8), so an
    :class:`UpdateTest` that holds one accepts the first iterate when that is below its
    tolerance, without a second solve (nor the residual of the first iterate) to show
    it.  Each measured ratio of successive updates raises the estimate to it; between
    measurements it relaxes by 0.3 per ratio (as CVODE's ``crate``); a new
    factorization makes it unknown (1: no early acceptance) until measured.  A
    measurement serves ``max_age`` early acceptances; the next solve then takes a second
    iteration, which measures the contraction again (a factorization that grows stale
    shows there, and is refreshed by its own test)."""

    def __init__(self, max_age: int = 4):
        self.max_age = int(max_age)
        self.reset()

    def reset(self):
        self.value, self.age = 1.0, 0

    def observe(self, ratio: float):
        if math.isfinite(ratio):
            self.value = min(1.0, max(0.3 * self.value, ratio))
            self.age = 0

    def accepts(self, size: float, tol: float) -> bool:
        th = self.value
        if th >= 1.0 or self.age >= self.max_age or th / (1.0 - th) * size > tol:
            return False
        self.age += 1
        return True


@dataclass(frozen=True)
class UpdateTest:
    """Converged when the (scaled) update is below ``tol``: ``size(d, x)`` is the
    update's size in the test's norm (e.g. max-norm of rho and relative max-norm
    of h).  Checked on the plain update before the line search from the second
    iteration on, and on a full accepted step; a residual tolerance is not used.
    ``rate`` (:class:`ContractionRate`): also on the first update, by the error the
    measured contraction leaves after it."""

    tol: float
    size: Callable
    rate: ContractionRate | None = None

    def small(self, d, x) -> bool:
        return self.size(d, x) <= self.tol

    def converged(self, d, x, ratio=None) -> bool:
        """The update ``d`` small and, with ``ratio`` (its size over the last full
        update's, the contraction measured now: with a :class:`ContractionRate`), the
        error it leaves, :math:`\theta/(1-\theta)|d|`, too (which a slow contraction,
        theta > 1/2, makes larger than ``|d|``), or ``d`` a hundredth of ``tol`` (the
        round-off floor)."""
        size = self.size(d, x)
        if size > self.tol:
            return False
        if ratio is None or not math.isfinite(ratio) or size <= 0.01 * self.tol:
            return True
        return ratio < 1.0 and ratio / (1.0 - ratio) * size <= self.tol


class Anderson:
    r"""Anderson acceleration (type II, depth ``m``) of the fixed-point iteration
    :math:`u \mapsto u + d(u)`, :math:`d = -P^{-1}R(u)`, ``P`` a kept factorization.

    With a factorization older than the iterate the iteration converges
    linearly (a contraction of 0.3-0.6 per iteration was measured on the
    paper's avalanche); the step :math:`d_k - (\Delta U + \Delta D)\gamma`, with
    :math:`\gamma` the least-squares fit of :math:`d_k` by the last ``m``
    differences :math:`\Delta D` of the updates, removes the part of the error
    that the past iterations have exposed (for a linear problem it is GMRES).
    The history is dropped when ``P`` changes and when a step is refused by the
    line search; ``weights(u)`` scales the unknowns in the fit."""

    def __init__(self, depth: int, weights: Callable | None = None):
        self.m = int(depth)
        self.weights = weights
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

    def step(self, u, d):
        pu, pd = self.prev
        self.dU.append(u - pu)
        self.dD.append(d - pd)
        del self.dU[:-self.m], self.dD[:-self.m]
        w = self.weights(u) if self.weights is not None else np.ones(len(d))
        D = np.stack(self.dD, axis=1)
        gamma = np.linalg.lstsq(D * w[:, None], w * d, rcond=1e-10)[0]
        s = d - (np.stack(self.dU, axis=1) + D) @ gamma
        if not np.all(np.isfinite(s)) or np.linalg.norm(w * s) > 10.0 * np.linalg.norm(w * d):
            self.clear()  # an ill-conditioned fit: take the plain step
            return d
        return s


def _where(v):
    bad = np.nonzero(~np.isfinite(v))[0]
    return int(bad[0]) if bad.size else int(np.argmax(np.abs(v)))


class _Iteration:
    """State of one Newton solve (see :func:`newton`)."""

    def __init__(self, residual, linear, x0, criterion, search, anderson, limit, norm, what,
                 finalize, check, history_last, initial=None):
        self.residual, self.linear = residual, linear
        self.criterion, self.search = criterion, search
        self.anderson = anderson if anderson is not None else Anderson(0)
        self.limit = limit or (lambda d, x: d)
        self.norm = norm
        self.what = what
        self.finalize = finalize or (lambda x: x)
        self.check = check
        self.last = history_last
        self.x = np.array(x0, dtype=float, copy=True)
        self.factorizations = 0
        self.steps, self.damp = [], []
        self.r, self.aux = initial if initial is not None else self.evaluate(self.x)
        self.rn = self.norm(self.r)
        self.hist = [self.rn]
        self.it = 0
        self.last_size = None  # the size of the last plain update (a ContractionRate's)
        self.accelerated = False  # whether the last accepted step was Anderson's

    def evaluate(self, x):
        out = self.residual(x)
        return out if isinstance(out, tuple) else (out, None)

    def fail(self, message, where=None, fatal=False):
        return ConvergenceError(f"{self.what}: {message}", self.hist, self.steps, self.x,
                                where, fatal, self.it, self.last)

    def result(self, x):
        return NewtonResult(self.finalize(x), self.it, self.hist, self.steps, self.damp,
                            self.factorizations)

    def refresh(self):
        try:
            self.linear.refresh(self.x, self.aux)
        except RuntimeError as e:  # SuperLU: "Factor is exactly singular"
            raise self.fail(f"singular Jacobian ({e})") from None
        self.factorizations += 1
        self.anderson.clear()  # the preconditioned map changed
        rate = getattr(self.criterion, "rate", None)
        if rate is not None:
            rate.reset()
        self.last_size = None

    def direction(self):
        try:
            d = self.linear.solve(-self.r)
        except RuntimeError as e:  # a factorization inside the solve: singular matrix
            raise self.fail(f"singular Jacobian ({e})") from None
        if not np.all(np.isfinite(d)):
            raise self.fail("singular or non-finite Jacobian solve (NaN in the Newton update)",
                            _where(d))
        return self.limit(d, self.x)

    @property
    def residual_test(self) -> bool:
        return isinstance(self.criterion, ResidualTest)

    def _accept_failed_search(self, rnt):
        """A line search that found no decrease: accepted at the round-off floor of
        a residual test or when the search gives up by accepting; else an error."""
        if self.search.give_up != "raise":
            return
        if self.residual_test and np.isfinite(rnt) and rnt <= 1e3 * self.target:
            return  # at the round-off floor: no decrease possible
        self.hist.append(rnt)
        raise self.fail(f"line search failed to reduce the residual at iteration {self.it}",
                        _where(self.r))

    def iterate(self, it, progress):
        """One Newton iteration; returns the result when converged, else None."""
        crit = self.criterion
        if self.residual_test and self.rn <= self.target:
            self.it = it - 1
            return self.result(self.x)
        fresh = False
        if self.linear.needs_refresh():
            self.refresh()
            fresh = True
        while True:
            d = self.direction()
            rate = None if self.residual_test else crit.rate
            ratio = None
            if rate is not None:
                size = crit.size(d, self.x)
                if self.last_size:
                    ratio = size / self.last_size
                    rate.observe(ratio)
                self.last_size = size
            if not self.residual_test and it > 1 and crit.converged(d, self.x, ratio):
                return self.result(self.x + d)
            if (rate is not None and it == 1 and not fresh and not self.anderson.active
                    and rate.accepts(self.last_size, crit.tol)):
                if self.check is not None:
                    self.check(self.x + d, d, 1.0, self)
                return self.result(self.x + d)
            xt, rt, auxt, rnt, alpha, ok = self.line_search(d)
            if ok or fresh:
                break
            self.refresh()  # no decrease with an older factorization: refresh and retry
            fresh = True
        if not ok:
            self._accept_failed_search(rnt)
        self.anderson.record(self.x, d)
        if alpha != 1.0 or self.accelerated:
            self.last_size = None  # a damped or accelerated step: the next ratio is not
            # the plain iteration's contraction, which an early acceptance trusts
        if not math.isfinite(rnt):
            self.hist.append(rnt)
            raise self.fail(f"non-finite residual at iteration {it} (NaN)", _where(rt))
        contraction = rnt / self.rn if self.rn > 0 else 0.0
        self.x, self.r, self.aux, self.rn = xt, rt, auxt, rnt
        self.hist.append(rnt)
        self.steps.append(alpha * float(np.max(np.abs(d))) if d.size else 0.0)
        self.damp.append(alpha)
        if self.check is not None:
            self.check(self.x, alpha * d, alpha, self)
        if self.residual_test:
            if crit.converged_after(self.x, self.rn, self.target, self.hist, self.steps,
                                    self.damp):
                return self.result(self.x)
        elif alpha == 1.0 and it > 1 and crit.converged(d, self.x, ratio):
            return self.result(self.x)
        self.linear.observe(contraction, fresh)
        if it == 1:
            self.rn_first = self.rn
        if progress and it >= 6 and self.rn > 0.1 * self.rn_first:
            raise self.fail(f"Newton makes no progress in {it} iterations (residual "
                            f"{self.rn:.2e})", _where(self.r))
        if progress and alpha < 0.1 and fresh and contraction > 0.95:
            raise self.fail(f"Newton stalls (residual {self.rn:.2e}, damping {alpha:.3g})",
                            _where(self.r))
        return None

    def last_chance(self, maxiter):
        """After ``maxiter`` iterations: converged after all, or the error."""
        self.it = maxiter
        if self.residual_test:
            if self.rn <= self.target:
                return self.result(self.x)
        elif self.linear.ready:  # the last iterate may have converged
            d = self.limit(self.linear.solve(-self.r), self.x)
            if np.all(np.isfinite(d)) and self.criterion.small(d, self.x):
                return self.result(self.x + d)
        last = self.steps[-1] if self.steps else math.nan
        raise self.fail(f"no convergence in {maxiter} iterations (last update {last:.2e}, "
                        f"residual {self.rn:.2e})", _where(self.r))

    def line_search(self, d):
        """Trial step along ``d`` (or the accelerated step); returns
        ``(x_t, r_t, aux_t, rn_t, alpha, accepted)``."""
        S = self.search
        step, self.accelerated = d, False
        if self.anderson.active:
            step = self.limit(self.anderson.step(self.x, d), self.x)
        alpha, tries = 1.0, 0
        while True:
            xt = self.x + alpha * step
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                rt, auxt = self.evaluate(xt)  # a non-finite trial residual is rejected below
            rnt = self.norm(rt) if np.all(np.isfinite(rt)) else math.inf
            tries += 1
            ok = (not S.enabled or rnt <= (1.0 - 1e-4 * alpha) * self.rn
                  or rnt < S.accept_below)
            if ok:
                self.accelerated = step is not d  # (the Anderson step was accepted)
                return xt, rt, auxt, rnt, alpha, True
            if step is not d:
                self.anderson.clear()
                step = d
                continue
            if S.tries is not None and tries >= S.tries:
                return xt, rt, auxt, rnt, alpha * 0.5, False
            if S.tries is None and alpha <= S.min_damping:
                return xt, rt, auxt, rnt, alpha, False
            alpha *= 0.5


def newton(residual: Callable, linear, x0, *, criterion, search: LineSearch = LineSearch(),
           maxiter: int = 40, anderson: Anderson | None = None, limit: Callable | None = None,
           norm: Callable | None = None, finalize: Callable | None = None,
           check: Callable | None = None, progress: bool = False, what: str = "Newton solve",
           history_last: int | None = None, on_iteration: Callable | None = None,
           initial: tuple | None = None) -> NewtonResult:
    r"""Solve ``residual(x) = 0`` (see the module docstring).

    Parameters
    ----------
    residual
        ``x -> r`` or ``x -> (r, aux)``; ``aux`` is handed to the linearization.
    linear
        :class:`DirectSolve` or a :class:`~pft_fem.nonlinear.linear.KeptFactorization`.
    criterion
        :class:`ResidualTest` or :class:`UpdateTest`.
    limit
        ``(d, x) -> d``: a damping of the update before the line search.
    finalize
        Applied to the converged iterate (e.g. restoring a conserved quantity).
    check
        ``(x, d, alpha) -> None`` after each accepted step; may raise
        :class:`ConvergenceError` (e.g. a collapsing mesh).
    progress
        Fail when six iterations have not reduced the residual tenfold, or
        when a fresh Jacobian with strong damping stalls.
    on_iteration
        Called at the start of every iteration (statistics).
    initial
        ``(r, aux)`` of ``x0`` if the caller has it already.

    Raises
    ------
    ConvergenceError
        With the residual history, after ``maxiter`` iterations, on a
        non-finite residual or update, or when the line search cannot reduce
        the residual (``give_up = "raise"``).
    """
    norm = norm or (lambda v: float(np.linalg.norm(v, np.inf)))
    s = _Iteration(residual, linear, x0, criterion, search, anderson, limit, norm, what,
                   finalize, check, history_last, initial)
    if not np.all(np.isfinite(s.r)):
        raise s.fail("non-finite residual at the initial guess (NaN)", _where(s.r))
    s.target = criterion.target(s.rn) if s.residual_test else 0.0
    s.rn_first = s.rn
    for it in range(1, maxiter + 1):
        s.it = it
        if on_iteration is not None:
            on_iteration()
        done = s.iterate(it, progress)
        if done is not None:
            return done
    return s.last_chance(maxiter)


def newton_direct(residual, jacobian, x0, *, atol=1e-11, rtol=0.0, xtol=1e-12, maxiter=40,
                  line_search=True, min_damping=1.0 / 1024, solve=sparse_solve, norm=None,
                  what="Newton solve") -> NewtonResult:
    """:func:`newton` with a fresh Jacobian every iteration and the residual test
    (the steady solver's and continuation's configuration)."""
    return newton(residual, DirectSolve(jacobian, solve), x0,
                  criterion=ResidualTest(atol, rtol, xtol),
                  search=LineSearch(enabled=line_search, min_damping=min_damping),
                  maxiter=maxiter, norm=norm, what=what)
