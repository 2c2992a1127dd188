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

from ..nonlinear import ConvergenceError, newton_direct
from .wave import TravellingWave, TravellingWaveProblem, chord_solve

__all__ = ["BranchPoint", "Family", "continue_family", "family_at", "CORRECTORS"]

#: how :func:`family_at` corrects the tangent predictor
CORRECTORS = ("chord", "newton")

def _check_corrector(corrector):
    if corrector not in CORRECTORS:
        raise ValueError(f"corrector = {corrector!r} is not valid; valid: "
                         f"{', '.join(map(repr, CORRECTORS))}")


#: halvings of a natural step with the chord corrector before arclength takes over
CHORD_SPLITS = 2
#: arclength with the chord corrector: the step grows after a correction (distance from
#: the predictor over the step) below the first, shrinks above the second
CHORD_CORRECTION = (0.05, 0.25)
#: natural continuation (:func:`family_at`): a predictor whose residual (max norm) is
#: above ``residual`` shrinks the step before any corrector runs, by ``sqrt(residual /
#: r)`` but at most to ``smallest`` of it, ``shrinks`` times at most per step and never
#: below ``floor`` of the distance between the two values (without corrector failures a
#: value is reached in at most ``1 / floor`` steps).  On the Fig. 11 family (µ0 = 2, M =
#: 130) the chord corrector converged from predictors of residual 0.02-0.05 and failed
#: from 0.2-0.4 (steps of 0.75 deg above 38 deg, where the tail's end moves 50-120
#: grains per step); halving the step there divided the tangent predictor's residual by
#: 6-8.  The bound adapts: a corrector that fails lowers it to half its predictor's
#: residual (not below ``residual / 50``), each wave raises it by 1.2 (up to
#: ``residual``): above 40 deg Newton converged from predictors of residual up to
#: 3e-3-4e-3 and failed from 4e-3-2e-2.
PREDICTOR = {"residual": 0.05, "smallest": 0.25, "shrinks": 4, "floor": 1 / 32}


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


def bordered(A, col, row, corner):
    n = A.shape[0]
    return sp.bmat([[A, sp.csr_matrix(col.reshape(n, 1))],
                    [sp.csr_matrix(row.reshape(1, n)), sp.csr_matrix([[corner]])]], format="csc")


def _tangent(twp, x, name, p, t_prev, w, pscale, eps, lu=None):
    """The unit tangent at ``(x, p)`` oriented along ``t_prev``, and the LU it was
    solved with (``lu``: an LU of a nearby bordered system to use instead)."""
    tx, tp = t_prev
    if lu is None:
        A = twp.jacobian(x)
        Rp = _dR_dp(twp, x, name, p, eps)
        lu = twp.lu_of(bordered(A, Rp, w * tx, tp / pscale**2))
    rhs = np.zeros(len(x) + 1)
    rhs[-1] = 1.0
    y = lu.solve(rhs)
    nx, np_ = y[:-1], float(y[-1])
    nrm = math.sqrt(w * float(nx @ nx) + (np_ / pscale) ** 2)
    if not math.isfinite(nrm) or nrm == 0.0:
        raise ConvergenceError(f"continuation in {name}: singular tangent system at "
                               f"{name} = {p:.6g}")
    return (nx / nrm, np_ / nrm), lu


def _correct(twp, name, x_pred, p_pred, t, w, pscale, eps, maxiter, corrector="newton",
             lu=None):
    """The corrector on the bordered system (Newton, or chord iterations from ``lu``
    with a Newton solve if they fail); ``(x, p, result)``."""
    tx, tp = t
    n = len(x_pred)

    def residual(y):
        twp.set_parameter(name, float(y[-1]))
        N_ = w * float(tx @ (y[:-1] - x_pred)) + tp * (y[-1] - p_pred) / pscale**2
        return np.concatenate([twp.residual(y[:-1]), [N_]])

    def jacobian(y, aux=None):
        twp.set_parameter(name, float(y[-1]))
        A = twp.jacobian(y[:-1])
        return bordered(A, _dR_dp(twp, y[:-1], name, float(y[-1]), eps), w * tx,
                         tp / pscale**2)

    y0 = np.concatenate([x_pred, [p_pred]])
    what = f"continuation in {name} near {p_pred:.6g}"
    res = None
    if corrector == "chord":
        try:
            res, _ = chord_solve(residual, jacobian, y0, lu, 1e-9, 1e-11, what,
                                 factorize=twp.lu_of)
        except ConvergenceError:
            res = None  # Newton from the same predictor before the step is halved
    if res is None:
        res = newton_direct(residual, jacobian, y0, atol=1e-9, xtol=1e-11, maxiter=maxiter,
                            solve=lambda K, r: twp.lu_of(K).solve(r), what=what)
    twp.set_parameter(name, float(res.x[-1]))
    return res.x[:n], float(res.x[-1]), res


def continue_family(twp: TravellingWaveProblem, wave: TravellingWave, name: str,
                    ds: float, steps: int, bounds=(-math.inf, math.inf), direction=1.0,
                    ds_min: float = 1e-6, ds_max: float | None = None, maxiter: int = 12,
                    eps: float = 1e-6, on_point: Callable | None = None,
                    leaves: Callable | None = None, pscale: float | None = None,
                    corrector: str = "newton") -> Family:
    """Trace the family of ``wave`` in the parameter ``name`` for ``steps`` points.

    ``direction`` +1 starts towards larger ``name``; ``on_point(point)`` is called for
    every converged point (e.g. to write it); ``leaves(wave)`` returns a reason to stop
    (e.g. the wave no longer fits the domain) or None.  ``pscale``: the scale of the
    parameter in the arclength (default its starting value; give the first run's to
    resume a family with the same steps).

    ``corrector = "chord"``: the corrector iterates with a kept LU (the tangent's,
    refreshed when it slows down, Anderson-accelerated) and falls back to Newton
    before the step is halved (the tangents stay exact: the point the corrector lands
    on depends on them, and a resumed family finds the same points).  The step then
    grows after a point whose correction was at most 5 % of the step and shrinks after
    one where it was more than 25 % (:data:`CHORD_CORRECTION`; Newton: at most 3 / more
    than 6 iterations)."""
    _check_corrector(corrector)
    p = twp.parameter(name)
    pscale = pscale or max(abs(p), 1e-3)
    x = twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
    w = 1.0 / len(x)
    ds_max = ds_max or 8.0 * ds
    fam = Family(name, [BranchPoint(p, wave, direction, 0)], pscale=pscale)
    t, lu = _tangent(twp, x, name, p, (np.zeros_like(x), direction), w, pscale, eps)
    k = 0
    while k < steps:
        x_pred, p_pred = x + ds * t[0], p + ds * t[1]
        try:
            xn, pn, res = _correct(twp, name, x_pred, p_pred, t, w, pscale, eps, maxiter,
                                   corrector, lu)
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
        # (the tangent exact, from a fresh LU, also after chord iterations: the point
        # the corrector lands on depends on it, and a resumed family must find the same)
        tn, lu = _tangent(twp, xn, name, pn, t, w, pscale, eps)
        fold = np.sign(tn[1]) != np.sign(t[1])
        x, p, t = xn, pn, tn
        if corrector == "chord":  # the size of the correction (the iterations and LUs of
            # the chord depend on the LU it started from, which a resumed family lacks)
            effort = math.sqrt(w * float((xn - x_pred) @ (xn - x_pred))
                               + ((pn - p_pred) / pscale) ** 2) / ds
            few, many = CHORD_CORRECTION
        else:
            effort, (few, many) = res.iterations, (3, 6)
        if effort <= few:
            ds = min(1.5 * ds, ds_max)
        elif effort > many:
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


class _Passed(Exception):
    """Raised from inside :func:`continue_family` by :func:`arclength_to`."""


def arclength_to(twp, x, p, target, name, t, corrector, maxiter, eps, leaves, points):
    """From the wave ``x`` at ``p``, pseudo-arclength continuation towards ``target``
    until the family passes it (at most ``points`` points; the first step half the
    arclength of the natural step along ``t = dx/dp``), then the wave at ``target``
    (from the two points around it, linearly); ``(wave, None)``, or ``(None, why)`` if
    the family folds back, ends or has not passed it first."""
    sign = math.copysign(1.0, target - p)
    dp = target - p
    ds = 0.5 * math.sqrt(float(np.mean((dp * t) ** 2)) + (dp / max(abs(p), 1e-3)) ** 2)
    seen = {"x": x, "p": p}

    def passes(w):
        q = twp.parameter(name)
        if (q - target) * sign >= 0.0:
            seen["over"] = (twp.pack(w.rho, w.h, w.speed, w.h_bed), q)
            return "passed the target"
        return leaves(w) if leaves else None

    def record(pt):
        if pt.fold_before:
            raise _Passed(f"the family folds back at {name} = {pt.parameter:.6g} before "
                          f"{name} = {target:.6g}")
        seen["x"], seen["p"] = twp.pack(pt.wave.rho, pt.wave.h, pt.wave.speed,
                                        pt.wave.h_bed), pt.parameter

    rho, h, c, hb = twp.split(x)
    start = TravellingWave(rho.copy(), h.copy(), c, hb, twp.problem)
    try:
        fam = continue_family(twp, start, name, ds, points, direction=sign, leaves=passes,
                              on_point=record, maxiter=maxiter, eps=eps, corrector=corrector)
    except _Passed as e:
        return None, str(e)
    except (ConvergenceError, RuntimeError) as e:  # e.g. a singular tangent system
        return None, f"pseudo-arclength continuation from {name} = {p:.6g}: {e}"
    if "over" not in seen:
        return None, (f"pseudo-arclength continuation from {name} = {p:.6g}: "
                      f"{fam.stopped}, the last at {name} = {seen['p']:.6g}")
    (xa, pa), (xb, pb) = (seen["x"], seen["p"]), seen["over"]
    guess = xa + (target - pa) / (pb - pa) * (xb - xa)
    try:
        return corrector_at(twp, name, target, guess, None, corrector, maxiter), None
    except ConvergenceError as e:
        return None, f"no wave at {name} = {target:.6g} between the arclength points ({e.what})"


def corrector_at(twp, name, pn, guess, lu, corrector, maxiter, tries=None):
    """The wave at ``name = pn`` from ``guess``: chord iterations from the LU ``lu``
    (``TravellingWaveProblem.solve(chord=True)``; they give up after
    ``CHORD["factorizations"]`` LUs), then Newton from the same guess (at most
    ``maxiter`` iterations) if they fail; Newton only for ``corrector = "newton"``.
    ``tries["chord"]`` (if given) is set False when the chord iterations fail, and they
    are not tried while it is False.  (Neither converges quadratically on the
    long-tailed waves: on the Fig. 11 family above 40° Newton took 6-10 iterations from
    predictors of residual 1e-3-7e-3, each changing rho over the whole wave, and stalled
    near 1e-5 when started from the chord's best iterate instead.)"""
    twp.set_parameter(name, pn)
    twp.last_lu = None
    if corrector == "chord" and (tries is None or tries["chord"]):
        try:
            return twp.solve(guess, chord=True, lu=lu)
        except ConvergenceError:
            twp.set_parameter(name, pn)
            if tries is not None:
                tries["chord"] = False
    return twp.solve(guess, maxiter=maxiter)


def _predictor(twp, name, x, p, t, prev, pn):
    """The better of the tangent predictor ``x + (pn - p) t`` and the secant through
    the previous wave ``prev = (x, p)`` (if any) at ``pn``: ``(x_pred, residual)`` (the
    max norm at ``pn``); the parameter is left at ``pn``."""
    twp.set_parameter(name, pn)
    best = None
    cands = [x + (pn - p) * t]
    if prev is not None:
        cands.append(x + (x - prev[0]) * ((pn - p) / (p - prev[1])))
    for xp in cands:
        r = float(np.max(np.abs(twp.residual(xp))))
        if best is None or r < best[1]:
            best = (xp, r if math.isfinite(r) else math.inf)
    twp.split(x)  # the bed thickness back to the current wave's
    return best


def _predicted(twp, name, x, p, t, prev, target, step, least, limit):
    """``(pn, predictor, step, residual)``: the next value towards ``target`` and its
    predictor (:func:`_predictor`), the step shrunk first as :data:`PREDICTOR` says (not
    below ``least``) while the predictor's residual is above ``limit``; the step is
    first cut to the distance left, so that a shrink always moves ``pn``."""
    step = math.copysign(min(abs(step), abs(target - p)), step)
    for shrinks in range(PREDICTOR["shrinks"] + 1):
        pn = target if abs(target - p) <= abs(step) * (1 + 1e-12) else p + step
        guess, r = _predictor(twp, name, x, p, t, prev, pn)
        if r <= limit or shrinks == PREDICTOR["shrinks"] or abs(step) <= least:
            break
        step = math.copysign(max(least, abs(step) * max(
            PREDICTOR["smallest"], math.sqrt(limit / r))), step)
    return pn, guess, step, r


def _back_to(twp, name, p, x):
    """The problem back at the wave ``x`` of ``name = p`` (its parameter and bed)."""
    twp.set_parameter(name, p)
    twp.split(x)


def _halved(step, splits, max_splits, tiny, corrector):
    """``(step, splits, why)`` after a failed corrector: the step halved, and why the
    family ends there (None: it goes on) -- ``max_splits`` halvings of one step
    (Newton), or the step below ``tiny``.  (The halvings of one step are bounded by
    ``max_splits``, the steps by the floor: successes reset the halvings, and steps that
    succeed only ever shorter -- a family ending before the value -- would else go on
    forever.)"""
    splits, step = splits + 1, 0.5 * step
    if abs(step) < tiny:
        return step, splits, (f"the step fell below {tiny:.2g}, 2^-{max_splits} of the "
                              "predictor's floor: the family may end there")
    if splits > max_splits and corrector == "newton":
        return step, splits, f"{max_splits} halvings"
    return step, splits, None


def family_at(twp: TravellingWaveProblem, wave: TravellingWave, name: str, values,
              maxiter: int = 12, max_splits: int = 6, eps: float = 1e-6,
              on_point: Callable | None = None, leaves: Callable | None = None,
              corrector: str = "chord", arclength_points: int = 12) -> Family:
    r"""The family of ``wave`` at the given values of the parameter ``name`` (in
    order), by natural-parameter continuation: a corrector at each value from the
    better (smaller residual) of the tangent predictor :math:`x + (\partial x/\partial
    p)\,\Delta p`, :math:`\partial x/\partial p = -R_x^{-1} R_p`, and the secant through
    the last two waves; the step shrinks before any corrector runs while that residual
    is above a bound (:data:`PREDICTOR`), and is kept from one value to the next.  It
    ends, with the reason, where it cannot reach the next value (e.g. a fold) or
    ``leaves(wave)`` says so (``on_point``, ``leaves`` as in :func:`continue_family`).

    The next tangent is solved with the LU the corrector ended with (Newton's: of the
    Jacobian one iteration before the wave; measured at 40.5° on the Fig. 11 family: the
    tangent 5e-6-2e-4 off a fresh one, the next predictor's residual the same to 0.1 %).
    ``corrector = "chord"`` (default): see :func:`corrector_at`; once the chord iteration
    has failed on a step, the further natural steps to the same value go to Newton
    directly (the arclength fallback below keeps the chord).  A step that fails is halved
    twice at most (:data:`CHORD_SPLITS`), then reached by pseudo-arclength continuation
    (:func:`arclength_to`: a family that folds back first, or has not passed the value
    in ``arclength_points`` points, e.g. the µ0 = 2 waves of excess mass 130 towards
    31.6° whose bed diverges, ends there).  ``"newton"``: a failed step is halved,
    ``max_splits`` times at most.  Never below ``2^-max_splits`` of the predictor's
    floor (:func:`_halved`)."""
    _check_corrector(corrector)
    p = twp.parameter(name)
    x = twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
    fam = Family(name, [BranchPoint(p, wave, 0.0, 0)], pscale=max(abs(p), 1e-3))

    def tangent(x, p, lu=None):
        lu = lu or twp.factorize(x)
        return -lu.solve(_dR_dp(twp, x, name, p, eps)), lu

    (t, lu), wn, prev, kept = tangent(x, p), wave, None, math.inf
    limit = PREDICTOR["residual"]  # lowered to half a predictor's that failed
    for target in values:
        target = float(target)
        sign = math.copysign(1.0, target - p)
        splits, step = 0, sign * min(abs(target - p), kept)
        least, tries = PREDICTOR["floor"] * abs(target - p), {"chord": True}
        tiny = least * 0.5**max_splits
        while p != target:
            pn, guess, step, r = _predicted(twp, name, x, p, t, prev, target, step, least,
                                            limit)
            try:
                wn = corrector_at(twp, name, pn, guess, lu, corrector, maxiter, tries)
            except ConvergenceError as e:
                _back_to(twp, name, p, x)
                limit = max(min(limit, 0.5 * r), PREDICTOR["residual"] / 50)
                if corrector == "chord" and splits >= CHORD_SPLITS:
                    wn, why = arclength_to(twp, x, p, pn, name, t, corrector, maxiter,
                                            eps, leaves, arclength_points)
                    if wn is None:
                        _back_to(twp, name, p, x)
                        fam.stopped = (f"no wave reached at {name} = {target:.6g} from "
                                       f"{name} = {p:.6g}: {why}")
                        return fam
                else:
                    step, splits, why = _halved(step, splits, max_splits, tiny, corrector)
                    if why:
                        fam.stopped = (f"no wave reached at {name} = {target:.6g} from "
                                       f"{name} = {p:.6g} ({why}; {e.what})")
                        return fam
                    continue
            prev, x = (x, p), twp.pack(wn.rho, wn.h, wn.speed, wn.h_bed)
            reuse, twp.last_lu = twp.last_lu, None  # the corrector's last LU
            p, (t, lu) = pn, tangent(x, pn, reuse)
            kept = 1.5 * abs(pn - prev[1])  # the step grows back, kept for the next value
            splits, step, limit = 0, sign * kept, min(PREDICTOR["residual"], 1.2 * limit)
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
