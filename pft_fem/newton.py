"""Damped Newton iteration with a backtracking line search.

A solve that does not converge raises :class:`ConvergenceError` carrying its
residual history; it never returns an unconverged iterate silently.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["ConvergenceError", "NewtonResult", "newton", "sparse_solve"]


class ConvergenceError(RuntimeError):
    """A nonlinear solve failed.

    Attributes
    ----------
    residuals
        Residual norms of every iteration, first entry the initial guess.
    steps
        Max-norms of the Newton updates taken.
    x
        The last iterate (for diagnosis only).
    """

    def __init__(self, message: str, residuals=(), steps=(), x=None):
        super().__init__(f"{message}; {residual_history_text(residuals)}")
        self.residuals = list(residuals)
        self.steps = list(steps)
        self.x = x


def residual_history_text(residuals, last=None) -> str:
    """``"residual history: [r0, r1, ...]"``, the form every failed Newton solve
    reports; with ``last``, only the last ones after an ellipsis."""
    rs = list(residuals)
    head = ""
    if last is not None and len(rs) > last:
        rs, head = rs[-last:], "..., "
    return "residual history: [" + head + ", ".join(f"{r:.3e}" for r in rs) + "]"


@dataclass
class NewtonResult:
    """Outcome of a converged Newton solve."""

    x: np.ndarray
    iterations: int
    residuals: list = field(default_factory=list)
    steps: list = field(default_factory=list)
    damping: list = field(default_factory=list)

    @property
    def residual(self) -> float:
        return self.residuals[-1]


def sparse_solve(A, b):
    """Solve ``A x = b`` for sparse or dense ``A``."""
    if sp.issparse(A):
        return spla.spsolve(A.tocsc(), b)
    return np.linalg.solve(A, b)


def newton(residual, jacobian, x0, *, atol=1e-11, rtol=0.0, xtol=1e-12, maxiter=40,
           line_search=True, min_damping=1.0 / 1024, solve=sparse_solve, norm=None,
           what="Newton solve") -> NewtonResult:
    r"""Solve ``residual(x) = 0`` by Newton's method.

    Converged when :math:`\|r\| \le \mathrm{atol} + \mathrm{rtol}\|r_0\|`, or
    when a full step is smaller than ``xtol`` (max-norm, relative to
    :math:`1 + \|x\|_\infty`) and the residual did not grow, or at the
    round-off floor (residual stalled while steps are below ``1e3 xtol``), or
    when two undamped steps show quadratic convergence whose next step
    (estimated as :math:`s_k^3/s_{k-1}^2`) would be below ``xtol``.  With
    ``line_search`` the step is halved until the residual norm decreases
    (Armijo condition), down to ``min_damping``.

    Raises
    ------
    ConvergenceError
        After ``maxiter`` iterations, on a non-finite residual, or when the
        line search cannot reduce the residual.
    """
    norm = norm or (lambda v: float(np.linalg.norm(v, np.inf)))
    x = np.array(x0, dtype=float, copy=True)
    r = residual(x)
    rn = norm(r)
    hist, steps, damp = [rn], [], []
    if not np.isfinite(rn):
        raise ConvergenceError(f"{what}: non-finite residual at the initial guess", hist, steps, x)
    target = atol + rtol * rn
    for it in range(1, maxiter + 1):
        if rn <= target:
            return NewtonResult(x, it - 1, hist, steps, damp)
        dx = solve(jacobian(x), -r)
        if not np.all(np.isfinite(dx)):
            raise ConvergenceError(f"{what}: singular or non-finite Jacobian solve", hist, steps, x)
        alpha = 1.0
        while True:
            xn = x + alpha * dx
            rnew = residual(xn)
            rnn = norm(rnew)
            if not line_search or (np.isfinite(rnn) and rnn <= (1.0 - 1e-4 * alpha) * rn):
                break
            if alpha <= min_damping:
                if np.isfinite(rnn) and rnn <= 1e3 * target:
                    break  # at the round-off floor: no decrease possible
                raise ConvergenceError(
                    f"{what}: line search failed to reduce the residual at iteration {it}",
                    hist + [rnn], steps, x)
            alpha *= 0.5
        step = float(np.max(np.abs(alpha * dx))) if dx.size else 0.0
        x, r, rn = xn, rnew, rnn
        hist.append(rn)
        steps.append(step)
        damp.append(alpha)
        if not np.isfinite(rn):
            raise ConvergenceError(f"{what}: non-finite residual at iteration {it}", hist, steps, x)
        scale = 1.0 + float(np.max(np.abs(x)))
        if alpha == 1.0 and step <= xtol * scale and rn <= max(hist[-2], target):
            return NewtonResult(x, it, hist, steps, damp)
        # quadratic convergence: the next step would be ~ step^3 / previous^2
        if (alpha == 1.0 and len(steps) >= 2 and damp[-2] == 1.0 and steps[-2] > 0
                and step <= 1e-4 * scale and rn <= 1e3 * max(target, 1e-300)
                and step**3 <= xtol * scale * steps[-2] ** 2):
            return NewtonResult(x, it, hist, steps, damp)
        # round-off floor: the residual no longer decreases and the steps are tiny
        if len(hist) >= 3 and rn >= 0.5 * hist[-2] and step <= 1e3 * xtol * scale:
            return NewtonResult(x, it, hist, steps, damp)
    if rn <= target:
        return NewtonResult(x, maxiter, hist, steps, damp)
    raise ConvergenceError(f"{what}: no convergence in {maxiter} iterations", hist, steps, x)
