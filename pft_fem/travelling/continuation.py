r"""Families of travelling waves: pseudo-arclength continuation in a parameter.

The branch :math:`R(x, p) = 0` of :class:`~pft_fem.travelling.wave.TravellingWaveProblem`
(``x`` the wave's unknowns, ``p`` one of
:data:`~pft_fem.travelling.wave.PARAMETERS`: the bed thickness, the excess mass
(with the bed thickness free), the slope or a material parameter) is traced in the
weighted arclength

.. math:: \|(\Delta x, \Delta p)\|^2 = \overline{\Delta x^2} + (\Delta p / p_0)^2

(the bar is the mean over the unknowns) with a tangent predictor and a corrector
on the bordered system

.. math:: \begin{pmatrix} R_x & R_p \\ \tau_x^{\mathsf T} W & \tau_p W_p \end{pmatrix}
          \binom{\delta x}{\delta p} = -\binom{R}{N},

so that folds, where :math:`\tau_p` changes sign, are passed (and reported).
:math:`R_p` is a central difference of the residual.  A point that fails to
converge halves the step; the family ends, with a message naming the parameter
value where it stopped, when the step falls below ``ds_min``, or when the wave
leaves the domain (its tail reaches the outflow) or vanishes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..nonlinear import BORDERED, ConvergenceError, newton_direct, splu
from .wave import TravellingWave, TravellingWaveProblem

__all__ = ["BranchPoint", "Family", "continue_family", "family_at"]


@dataclass
class BranchPoint:
    """One wave of a family, with its parameter value and the branch direction."""

    parameter: float
    wave: TravellingWave
    dp_ds: float
    iterations: int
    fold_before: bool = False
    ds_next: float = math.nan  # the arclength step taken after this point (to resume)


@dataclass
class Family:
    name: str
    points: list = field(default_factory=list)
    stopped: str = ""
    pscale: float = 1.0  # the parameter's scale in the arclength

    @property
    def values(self):
        return np.array([p.parameter for p in self.points])

    @property
    def folds(self):
        return [i for i, p in enumerate(self.points) if p.fold_before]


def _dR_dp(twp: TravellingWaveProblem, x, name, p, eps):
    e = eps * max(abs(p), 1e-3)
    twp.set_parameter(name, p + e)
    up = twp.residual(x)
    twp.set_parameter(name, p - e)
    dn = twp.residual(x)
    twp.set_parameter(name, p)
    return (up - dn) / (2 * e)


def _bordered(A, col, row, corner):
    n = A.shape[0]
    return sp.bmat([[A, sp.csr_matrix(col.reshape(n, 1))],
                    [sp.csr_matrix(row.reshape(1, n)), sp.csr_matrix([[corner]])]], format="csc")


def _tangent(twp, x, name, p, t_prev, w, pscale, eps):
    A = twp.jacobian(x)
    Rp = _dR_dp(twp, x, name, p, eps)
    tx, tp = t_prev
    K = _bordered(A, Rp, w * tx, tp / pscale**2)
    rhs = np.zeros(A.shape[0] + 1)
    rhs[-1] = 1.0
    y = splu(K, BORDERED).solve(rhs)
    nx, np_ = y[:-1], float(y[-1])
    nrm = math.sqrt(w * float(nx @ nx) + (np_ / pscale) ** 2)
    return nx / nrm, np_ / nrm


def _correct(twp, name, x_pred, p_pred, t, w, pscale, eps, maxiter):
    tx, tp = t
    n = len(x_pred)

    def residual(y):
        twp.set_parameter(name, float(y[-1]))
        N_ = w * float(tx @ (y[:-1] - x_pred)) + tp * (y[-1] - p_pred) / pscale**2
        return np.concatenate([twp.residual(y[:-1]), [N_]])

    def jacobian(y):
        twp.set_parameter(name, float(y[-1]))
        A = twp.jacobian(y[:-1])
        return _bordered(A, _dR_dp(twp, y[:-1], name, float(y[-1]), eps), w * tx,
                         tp / pscale**2)

    res = newton_direct(residual, jacobian, np.concatenate([x_pred, [p_pred]]), atol=1e-9,
                        xtol=1e-11, maxiter=maxiter, solve=lambda K, r: splu(K, BORDERED).solve(r),
                        what=f"continuation in {name} near {p_pred:.6g}")
    twp.set_parameter(name, float(res.x[-1]))
    return res.x[:n], float(res.x[-1]), res


def continue_family(twp: TravellingWaveProblem, wave: TravellingWave, name: str,
                    ds: float, steps: int, bounds=(-math.inf, math.inf), direction=1.0,
                    ds_min: float = 1e-6, ds_max: float | None = None, maxiter: int = 12,
                    eps: float = 1e-6, on_point: Callable | None = None,
                    leaves: Callable | None = None, pscale: float | None = None) -> Family:
    """Trace the family of ``wave`` in the parameter ``name`` for ``steps`` points.

    ``direction`` +1 starts towards larger ``name``; ``on_point(point)`` is called for
    every converged point (e.g. to write it); ``leaves(wave)`` returns a reason to stop
    (e.g. the wave no longer fits the domain) or None.  ``pscale``: the scale of the
    parameter in the arclength (default its starting value; give the first run's to
    resume a family with the same steps)."""
    p = twp.parameter(name)
    pscale = pscale or max(abs(p), 1e-3)
    x = twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
    w = 1.0 / len(x)
    ds_max = ds_max or 8.0 * ds
    fam = Family(name, [BranchPoint(p, wave, direction, 0)], pscale=pscale)
    t = _tangent(twp, x, name, p, (np.zeros_like(x), direction), w, pscale, eps)
    k = 0
    while k < steps:
        x_pred, p_pred = x + ds * t[0], p + ds * t[1]
        try:
            xn, pn, res = _correct(twp, name, x_pred, p_pred, t, w, pscale, eps, maxiter)
            wn = twp.wave(xn, res)
        except ConvergenceError as e:
            twp.set_parameter(name, p)
            ds *= 0.5
            if ds < ds_min:
                fam.stopped = (f"the family ends near {name} = {p:.6g}: no converged wave "
                               f"within a step of {ds:.2g} ({e.what})")
                break
            continue
        reason = leaves(wn) if leaves else None
        if reason:
            fam.stopped = (f"stopped after {name} = {p:.6g}: the next point ({name} = "
                           f"{pn:.6g}) {reason.removeprefix('the wave ')}")
            break
        tn = _tangent(twp, xn, name, pn, t, w, pscale, eps)
        fold = np.sign(tn[1]) != np.sign(t[1])
        x, p, t = xn, pn, tn
        if res.iterations <= 3:
            ds = min(1.5 * ds, ds_max)
        elif res.iterations > 6:
            ds *= 0.7
        pt = BranchPoint(p, wn, t[1], res.iterations, bool(fold), ds)
        fam.points.append(pt)
        if on_point:
            on_point(pt)
        k += 1
        if not bounds[0] <= p <= bounds[1]:
            fam.stopped = f"{name} = {p:.6g} left the bounds [{bounds[0]:g}, {bounds[1]:g}]"
            break
    else:
        fam.stopped = f"{steps} points"
    return fam


def family_at(twp: TravellingWaveProblem, wave: TravellingWave, name: str, values,
              maxiter: int = 12, max_splits: int = 6, eps: float = 1e-6,
              on_point: Callable | None = None, leaves: Callable | None = None) -> Family:
    r"""The family of ``wave`` at the given values of the parameter ``name`` (in
    order), by natural-parameter continuation: Newton at each value from the tangent
    predictor :math:`x + (\partial x/\partial p)\,\Delta p`,
    :math:`\partial x/\partial p = -R_x^{-1} R_p`; a step that fails is halved (at
    most ``max_splits`` times, the intermediate waves not reported).  Cheaper than
    arclength when the values are far apart and the family has no fold between
    them; it ends, with the reason, where it cannot reach the next value (e.g. a
    fold) or ``leaves(wave)`` says so.  ``on_point`` and ``leaves`` as in
    :func:`continue_family`."""
    p = twp.parameter(name)
    x = twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
    fam = Family(name, [BranchPoint(p, wave, 0.0, 0)], pscale=max(abs(p), 1e-3))

    def tangent(x, p):
        return -splu(twp.jacobian(x), BORDERED).solve(_dR_dp(twp, x, name, p, eps))

    t, wn = tangent(x, p), wave
    for target in values:
        target = float(target)
        splits, step, sign = 0, target - p, math.copysign(1.0, target - p)
        while p != target:
            pn = target if abs(target - p) <= abs(step) * (1 + 1e-12) else p + step
            try:
                twp.set_parameter(name, pn)
                wn = twp.solve(x + (pn - p) * t, maxiter=maxiter)
            except ConvergenceError as e:
                twp.set_parameter(name, p)
                twp.split(x)
                splits += 1
                step *= 0.5
                if splits > max_splits:
                    fam.stopped = (f"no wave reached at {name} = {target:.6g} from "
                                   f"{name} = {p:.6g} ({max_splits} halvings; {e.what})")
                    return fam
                continue
            x = twp.pack(wn.rho, wn.h, wn.speed, wn.h_bed)
            p, t = pn, tangent(x, pn)
            splits, step = 0, 1.5 * step  # the halvings count per step; the step grows back
        reason = leaves(wn) if leaves else None
        if reason:
            fam.stopped = f"stopped at {name} = {p:.6g}: {reason}"
            return fam
        pt = BranchPoint(p, wn, sign, wn.newton.iterations)
        fam.points.append(pt)
        if on_point:
            on_point(pt)
    fam.stopped = f"{len(fam.points) - 1} values"
    return fam
