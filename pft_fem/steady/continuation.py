r"""Pseudo-arclength continuation of steady profiles in ``h`` and the fold
:math:`h_{stop}` of the finite-element problem.

The branch :math:`R(\rho, h) = 0` is traced in the weighted arclength

.. math:: \|(\Delta\rho, \Delta h)\|^2 = \overline{\Delta\rho^2} + (\Delta h/h_0)^2 ,

(the bar is the mean over the dofs) with a tangent predictor and a corrector
on the bordered system

.. math:: \begin{pmatrix} R_\rho & R_h \\ \tau_\rho^{\mathsf T} W & \tau_h W_h
          \end{pmatrix}\binom{\delta\rho}{\delta h} = -\binom{R}{N},

so the fold, where :math:`\tau_h` changes sign, is passed without trouble.
The fold is then located as the root of :math:`dh/d\bar\rho` on the branch
parametrized by the surface value :math:`\bar\rho`: at fixed :math:`\bar\rho`
the bordered system :math:`R(\rho,h) = 0`, :math:`\rho(1) = \bar\rho` is
regular at the fold, and :math:`dh/d\bar\rho` follows from one more solve.

This is independent of the first-integral quadrature of
:mod:`pft_fem.stability`: the branch is started from a generic front
:math:`\rho_0 = \rho_1 + (1-\rho_1)e^{-z/(2l)}` on a deep layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from ..laws import roots
from ..nonlinear import ConvergenceError, bordered_solve, newton_direct
from ..params import Material, Scales
from .problem import ChuteProblem

__all__ = ["BranchPoint", "Branch", "trace_branch", "locate_fold", "Fold", "h_stop_continuation"]


@dataclass
class BranchPoint:
    rho: np.ndarray
    h: float
    tangent_h: float
    iterations: int


@dataclass
class Branch:
    points: list = field(default_factory=list)
    fold_index: int | None = None  # first point after the sign change of dh/ds

    @property
    def h(self):
        return np.array([p.h for p in self.points])


@dataclass(frozen=True)
class Fold:
    """The fold of the finite-element branch: ``h_stop`` and its profile."""

    h: float
    surface_value: float
    rho: np.ndarray
    branch: Branch
    bisections: int


def _start_deep(problem: ChuteProblem, h0: float):
    r1, _ = roots(problem.slope, problem.material)
    lam = problem.scales.l_over_d
    history = []
    while h0 < 1e4 * lam:
        x0 = problem.dof_values_from(lambda s, h0=h0: r1 + (1 - r1) * np.exp(-s * h0 / (2 * lam)))
        try:
            res = problem.solve(h0, x0)
            if float(np.max(np.abs(res.x - 1.0))) > 1e-6:
                return res.x, h0
            history = res.residuals
        except ConvergenceError as e:
            history = e.residuals
        h0 *= 2.0
    raise ConvergenceError(f"no flowing solution found at slope {problem.slope:g} up to "
                           f"h = {h0:g} (last attempt shown)", history)


def _corrector(problem: ChuteProblem, rp, hp, t_r, t_h, wr, hscale):
    """Newton on the bordered system: ``R(rho, h) = 0`` and the arclength
    condition through the predicted point ``(rp, hp)``."""
    n = problem.N

    def residual(X):
        x, y = X[:n], X[n]
        N_ = wr * float(t_r @ (x - rp)) + t_h * (y - hp) / hscale**2
        return np.concatenate([problem.residual(x, y), [N_]])

    def jacobian(X):
        return problem.jacobian(X[:n], X[n]), problem.dresidual_dh(X[:n], X[n])

    def solve(JR, r):
        dx, dy = bordered_solve(JR[0], JR[1], wr * t_r, t_h / hscale**2, r[:n], r[n])
        return np.concatenate([dx, [dy]])

    res = newton_direct(residual, jacobian, np.concatenate([rp, [hp]]), atol=1e-11,
                        xtol=1e-13, maxiter=15, line_search=False, solve=solve,
                        what=f"arclength corrector near h = {hp:g}")
    return res.x[:n], float(res.x[n]), res.iterations


def trace_branch(problem: ChuteProblem, rho0, h0: float, direction: float = -1.0,
                 ds: float = 0.05, ds_max: float = 0.5, max_steps: int = 400,
                 stop_after_fold: int = 3, h_bounds=(0.0, math.inf)) -> Branch:
    """Pseudo-arclength continuation from ``(rho0, h0)``; ``direction`` -1 goes
    to smaller ``h`` first.  Stops ``stop_after_fold`` points after the fold."""
    N = problem.N
    wr = 1.0 / N
    hscale = h0

    def weighted(dr, dh):
        return math.sqrt(wr * float(dr @ dr) + (dh / hscale) ** 2)

    rho, h = np.array(rho0, float), float(h0)
    # initial tangent from dR/drho t_rho = -dR/dh
    t_r = problem.tangent(rho, h)
    t_h = 1.0
    nrm = weighted(t_r, t_h)
    t_r, t_h = direction * t_r / nrm, direction * t_h / nrm
    branch = Branch([BranchPoint(rho.copy(), h, t_h, 0)])
    after = 0
    steps = 0
    while steps < max_steps:
        steps += 1
        rp, hp = rho + ds * t_r, h + ds * t_h
        failure = None
        try:
            x, y, it = _corrector(problem, rp, hp, t_r, t_h, wr, hscale)
        except ConvergenceError as e:
            x, failure = None, e
        if x is None or float(np.max(np.abs(x - 1.0))) < 1e-6:
            ds *= 0.5
            if ds < 1e-8:
                why = failure.what if failure else "the corrector fell onto the jammed state"
                raise ConvergenceError(
                    f"arclength continuation stalled at h = {h:g} (step {ds:.2g}): {why}",
                    failure.residuals if failure else [], failure.steps if failure else [],
                    rho) from None
            continue
        # new tangent: [J Rh; t_old^T W] t = [0; 1]
        J = problem.jacobian(x, y)
        Rh = problem.dresidual_dh(x, y)
        nr, nh = bordered_solve(J, Rh, wr * t_r, t_h / hscale**2, np.zeros(N), 1.0)
        nrm = weighted(nr, nh)
        nr, nh = nr / nrm, nh / nrm
        folded = np.sign(nh) != np.sign(t_h)
        rho, h, t_r, t_h = x, y, nr, nh
        branch.points.append(BranchPoint(rho.copy(), h, t_h, it))
        if folded and branch.fold_index is None:
            branch.fold_index = len(branch.points) - 1
        if branch.fold_index is not None:
            after += 1
            if after >= stop_after_fold:
                break
        if not (h_bounds[0] <= h <= h_bounds[1]):
            break
        if it <= 3:
            ds = min(ds * 1.5, ds_max)
        elif it > 6:
            ds *= 0.7
    return branch


def _solve_fixed_surface(problem: ChuteProblem, rb: float, x0, h0):
    """Solve R(rho, h) = 0 with rho(1) = rb for (rho, h); return rho, h, dh/drb."""
    n, top = problem.N, problem.top
    e = np.zeros(n)
    e[top] = 1.0

    def residual(X):
        return np.concatenate([problem.residual(X[:n], X[n]), [X[top] - rb]])

    def jacobian(X):
        return problem.jacobian(X[:n], X[n]), problem.dresidual_dh(X[:n], X[n])

    def solve(JR, r):
        dx, dy = bordered_solve(JR[0], JR[1], e, 0.0, r[:n], r[n])
        return np.concatenate([dx, [dy]])

    X0 = np.concatenate([np.array(x0, float), [float(h0)]])
    X0[top] = rb
    res = newton_direct(residual, jacobian, X0, atol=1e-12, xtol=1e-14, maxiter=30,
                        line_search=False, solve=solve,
                        what=f"fixed-surface solve at surface value {rb:.12g}")
    x, y = res.x[:n], float(res.x[n])
    _, dh = bordered_solve(problem.jacobian(x, y), problem.dresidual_dh(x, y), e, 0.0,
                           np.zeros(n), 1.0)
    return x, y, dh


def locate_fold(problem: ChuteProblem, branch: Branch) -> Fold:
    """Locate the fold of ``branch`` as the root of dh/d(surface value)."""
    if branch.fold_index is None:
        raise ConvergenceError("the traced branch has no fold")
    k = branch.fold_index
    pa, pb = branch.points[k - 1], branch.points[k]
    top = problem.top
    ra, rb = float(pa.rho[top]), float(pb.rho[top])
    cache = {}

    def dh(r):
        near = pa if abs(r - ra) < abs(r - rb) else pb
        x, y, d = _solve_fixed_surface(problem, r, near.rho, near.h)
        cache[r] = (x, y)
        return d

    # widen the bracket if both neighbours lie on the same side
    da, db = dh(ra), dh(rb)
    span = rb - ra
    tries = 0
    while np.sign(da) == np.sign(db) and tries < 6:
        ra, rb = ra - 0.5 * span, rb + 0.5 * span
        da, db = dh(ra), dh(rb)
        span = rb - ra
        tries += 1
    r_f, info = brentq(dh, ra, rb, xtol=1e-14, rtol=1e-14, full_output=True)
    x, y, _ = _solve_fixed_surface(problem, r_f, *cache.get(r_f, (pb.rho, pb.h)))
    return Fold(h=float(y), surface_value=float(r_f), rho=x, branch=branch,
                bisections=info.iterations)


def h_stop_continuation(slope, material: Material | None = None, scales: Scales | None = None,
                        degree: int = 2, n_elements: int = 400) -> Fold:
    """``h_stop`` as the fold of the finite-element branch (independent of Eq. 24)."""
    problem = ChuteProblem(slope, material, degree, n_elements, scales)
    lam = problem.scales.l_over_d
    rho0, h0 = _start_deep(problem, 30.0 * lam)
    branch = trace_branch(problem, rho0, h0, direction=-1.0)
    return locate_fold(problem, branch)
