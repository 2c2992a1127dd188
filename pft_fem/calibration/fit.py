r"""The fit: weighted least squares over any subset of the parameters, and the
statistics of its optimum (Sec. III.E, IV.A).

The paper calibrates by hand: Fig. 6 fits ``A`` and ``delta0`` (with
``rho_star = 0.6``) to measured ``h_stop`` and ``h_start``; Fig. 7 sets
``mu0`` from the flow rule; Fig. 9 shows that ``u`` controls the velocity
ratio.  :func:`calibrate` does it by weighted least squares
(:func:`scipy.optimize.least_squares`) over any subset of :data:`PARAMETERS`, the
residuals of each table from its kind's model (:mod:`pft_fem.calibration.models`).

Uncertainties come from the Jacobian at the optimum,
:math:`C = s^2 (J^{\mathsf T}J)^{-1}` with :math:`s^2` the residual variance
(or 1 when ``absolute_sigma``); parameters along directions with relative
singular values below ``1e-6`` are reported as not determined by the data
instead of being given error bars.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from ..params import MIXING_PARAMETERS, Material, ParameterError, Scales, SoftGrainLaw
from .data import DataError, Dataset
from .models import dataset_residuals, model_of

__all__ = ["calibrate", "CalibrationResult", "check_fluid_law", "check_mixing", "PARAMETERS",
           "DEFAULT_BOUNDS"]

#: the material's parameters, the scales of Eq. 10 (``l_over_d``, ``tau``), then the
#: soft-grain fluid law's (Eq. 19: ``alpha``, ``beta``, ``xi``; free only with that law)
PARAMETERS = tuple(name for cls in (Material, Scales, SoftGrainLaw)
                   for name, (spec, _) in cls.specs().items() if spec.fit is not None)
_SCALES = tuple(Scales.specs())
_LAW = tuple(SoftGrainLaw.specs())
#: the search interval of each parameter, declared with the parameter (:mod:`pft_fem.params`)
DEFAULT_BOUNDS = {name: spec.fit for cls in (Material, Scales, SoftGrainLaw)
                  for name, (spec, _) in cls.specs().items() if spec.fit is not None}


@dataclass
class CalibrationResult:
    """Outcome of :func:`calibrate`."""

    material: Material
    free: tuple
    values: dict
    stderr: dict
    correlation: np.ndarray
    covariance: np.ndarray
    undetermined: list
    singular_values: np.ndarray
    residuals: dict
    rms: dict
    cost: float
    dof: int
    nfev: int
    success: bool
    message: str
    start: Material
    datasets: list = field(default_factory=list, repr=False)
    fluid_law: object = None
    scales: Scales = field(default_factory=Scales)
    start_scales: Scales = field(default_factory=Scales)
    #: ``(evaluation, cost)`` of every residual evaluation (cached ones included)
    history: list = field(default_factory=list, repr=False)
    weights: dict = field(default_factory=dict)

    def value(self, name):
        """A fitted (or fixed) parameter of the material, the scales or the soft-grain
        law."""
        owner = _owner(name, self.material, self.scales, self.fluid_law)
        if owner is None:
            raise ParameterError(f"{name}: a parameter of the soft-grain fluid law, which this "
                                 "calibration did not use (rigid grains)")
        return getattr(owner, name)

    def report(self) -> list[str]:
        lines = [f"calibration: {'converged' if self.success else 'NOT converged'} "
                 f"({self.message}); {self.nfev} model evaluations, "
                 f"{sum(len(r) for r in self.residuals.values())} residuals, {self.dof} degrees "
                 f"of freedom, cost {self.cost:.6g}"]
        for p in self.free:
            if p in self.undetermined:
                lines.append(f"  {p:9s} = {self.values[p]:.8g}   NOT DETERMINED by these data "
                             "(near-singular Jacobian)")
            elif not math.isfinite(self.stderr[p]):
                lines.append(f"  {p:9s} = {self.values[p]:.8g}   (no error bar: as many "
                             "residuals as free parameters)")
            else:
                lines.append(f"  {p:9s} = {self.values[p]:.8g} +/- {self.stderr[p]:.3g}")
        ok = [i for i, p in enumerate(self.free) if p not in self.undetermined]
        if len(ok) > 1:
            names = [self.free[i] for i in ok]
            lines.append("  correlations: " + ", ".join(
                f"{names[a]}-{names[b]} {self.correlation[ok[a], ok[b]]:+.3f}"
                for a in range(len(ok)) for b in range(a + 1, len(ok))))
        for k, v in self.rms.items():
            lines.append(f"  rms residual [{k}]: {v:.4g}")
        return lines


def calibrate(data, free=("A", "delta0"), material: Material | None = None, bounds=None,
              loss: str = "linear", f_scale: float = 1.0, absolute_sigma: bool = False,
              tol: float = 1e-12, max_nfev: int | None = None,
              fluid_law=None, scales: Scales | None = None, weights: dict | None = None,
              evaluations=None, progress=None) -> CalibrationResult:
    """Fit the ``free`` parameters of ``material`` (and ``scales``) to ``data``.

    Fewer residuals than free parameters is a :class:`DataError`; with exactly as
    many (and relative sigmas) the fit has no error bars.  With a ``wave`` table the
    Jacobian is assembled from the waves' implicit-function derivatives and forward
    differences of the other tables (step ``1e-7`` relative); without one,
    :func:`scipy.optimize.least_squares` differences all of it.

    Parameters
    ----------
    data
        A :class:`Dataset` or a list of them (a ``wave`` table needs its
        :attr:`Dataset.model`).
    free
        Names among :data:`PARAMETERS` (the material's, the scales' and, with a soft-grain
        ``fluid_law``, the law's ``alpha``, ``beta``, ``xi``).
    material, scales
        Starting values and the fixed parameters.
    bounds
        ``{name: (low, high)}`` (defaults :data:`DEFAULT_BOUNDS`).
    loss, f_scale
        As in :func:`scipy.optimize.least_squares` (``"soft_l1"``, ``"huber"``,
        ``"cauchy"`` give a robust fit).
    absolute_sigma
        Treat the sigmas as absolute (covariance not rescaled by the residual
        variance).
    fluid_law
        The :class:`~pft_fem.params.SoftGrainLaw` of the model's velocities (None:
        the rigid-grain law, Eq. 26); its parameters are the start of those that are
        free.  Wave tables take the rigid-grain law only (the avalanche forms have no
        other).
    weights
        ``{index of a data set: factor}`` multiplying its residuals (e.g. to trace
        the trade-off between two groups of targets); default 1.
    evaluations
        A store of evaluations (:class:`~pft_fem.calibration.log.EvaluationLog`):
        residuals and Jacobians already computed at a point are taken from it (a
        resumed fit repeats none), new ones are added.
    progress
        ``progress(evaluations, cost)`` after every residual evaluation.

    """
    datasets = [data] if isinstance(data, Dataset) else list(data)
    if not datasets:
        raise ParameterError("no data to calibrate against")
    m0, sc0 = material or Material(), scales or Scales()
    free = tuple(free)
    check_fluid_law(free, fluid_law, [d.kind for d in datasets])
    check_mixing(free, m0)
    lo, hi, x0 = _search_box(free, m0, bounds, sc0, fluid_law)
    # (a parameter's own size; 1e-3 for one that starts at zero)
    scale = np.where(x0 != 0.0, np.abs(x0), 1e-3)
    wts = np.array([float((weights or {}).get(i, 1.0)) for i in range(len(datasets))])

    def params(x):
        return _with(m0, sc0, fluid_law, free, x)

    obj = _Objective(datasets, wts, params, free, scale, evaluations, progress)
    history = obj.history
    # (counted from the tables: no model is solved here, a resumed fit's waves stay put)
    nres = obj.nres = sum(d.n_residuals() for d in datasets)
    if nres < len(free):
        raise DataError(f"{nres} residual{'s' if nres != 1 else ''} (data values) for "
                        f"{len(free)} free parameters ({', '.join(free)}): the fit is "
                        "underdetermined; give more data or fewer free parameters")
    analytic = any(model_of(d).analytic_jacobian for d in datasets)
    res = least_squares(obj.fun, x0 / scale, jac=obj.jac if analytic else "2-point",
                        bounds=(lo / scale, hi / scale), loss=loss,
                        f_scale=f_scale, xtol=tol, ftol=tol, gtol=tol, max_nfev=max_nfev,
                        x_scale="jac", diff_step=1e-7)
    return _result(res, scale, nres, free, params, datasets, absolute_sigma,
                   (m0, sc0), history, weights)


def _result(res, scale, nres, free, params, datasets, absolute_sigma, start,
            history, weights) -> CalibrationResult:
    """The :class:`CalibrationResult` of a finished :func:`least_squares`."""
    m0, sc0 = start
    x = res.x * scale
    J = res.jac / scale[None, :]  # d r / d x
    dof = max(nres - len(free), 1)
    s2 = 1.0 if absolute_sigma else float(2.0 * res.cost / dof)
    undetermined, sv = _undetermined(J, x, free)
    if nres == len(free) and not absolute_sigma:
        s2 = math.nan  # no residual degree of freedom: no estimate of the scatter
    cov, err, corr = _covariance(J, [i for i, p in enumerate(free) if p not in undetermined],
                                 s2, len(free))
    m, sc, fluid_law = params(x)
    resid, rms = {}, {}
    for d in datasets:
        r = dataset_residuals(d, m, fluid_law, sc)
        key = f"{d.kind}: {Path(d.source).name}"
        resid[key] = r
        rms[key] = float(np.sqrt(np.mean(r**2)))
    return CalibrationResult(
        material=m, free=free, values=dict(zip(free, map(float, x), strict=True)),
        stderr={p: (math.nan if p in undetermined else float(e))
                for p, e in zip(free, err, strict=True)},
        correlation=corr, covariance=cov, undetermined=undetermined, singular_values=sv,
        residuals=resid, rms=rms, cost=float(res.cost), dof=dof, nfev=int(res.nfev),
        success=bool(res.success), message=str(res.message), start=m0, datasets=datasets,
        fluid_law=fluid_law, scales=sc, start_scales=sc0, history=history,
        weights=dict(weights or {}))


class _Objective:
    """The residual vector and Jacobian of a fit in the scaled parameters ``y``, with
    the evaluation store and the progress report."""

    def __init__(self, datasets, wts, params, free, scale, evaluations, progress):
        self.datasets, self.wts, self.params, self.free = datasets, wts, params, free
        self.scale = scale
        self.evaluations, self.progress = evaluations, progress
        self.history: list = []
        self.nres = 0
        self.stateful = any(model_of(d).stateful for d in datasets)
        # one fit's evaluations apart from another's (other weights, start or free set)
        ident = repr((tuple(free), [float(v).hex() for v in scale], wts.tolist()))
        self.tag = hashlib.sha256(ident.encode()).hexdigest()[:12]

    def residuals(self, m, sc, law):
        return np.concatenate([w * dataset_residuals(d, m, law, sc)
                               for w, d in zip(self.wts, self.datasets, strict=True)])

    def _memory(self):
        """The tables' memories, flattened (the wave tables' last residuals with a wave,
        NaN: none yet, from which the penalty of a later evaluation without a wave is
        built)."""
        return [v for d in self.datasets for v in model_of(d).memory(d)]

    def _restore_memory(self, v):
        it = iter(v)
        for d in self.datasets:
            model_of(d).restore(d, it)

    def fun(self, y):
        ev = self.evaluations
        r = ev.get(f"f:{self.tag}", y) if ev is not None else None
        if r is None:
            try:
                m, sc, law = self.params(y * self.scale)
            except ValueError:
                r = np.full(self.nres, 1e6)
            else:
                r = self.residuals(m, sc, law)
            if ev is not None:
                ev.put(f"f:{self.tag}", y, r)
                if self.stateful:  # so that a resumed fit's penalties are those of this one
                    ev.put(f"v:{self.tag}", y, self._memory())
        elif self.stateful:
            mem = ev.get(f"v:{self.tag}", y)
            if mem is not None:
                self._restore_memory(mem)
        self.history.append((len(self.history) + 1, 0.5 * float(r @ r)))
        if self.progress is not None:
            self.progress(*self.history[-1])
        return r

    def jac(self, y):
        ev = self.evaluations
        J = ev.get(f"j:{self.tag}", y) if ev is not None else None
        if J is None:
            J = _jacobian(self.datasets, self.wts, self.params, self.free, y, self.scale)
            if ev is not None:
                ev.put(f"j:{self.tag}", y, J)
        return J


def _owner(name, m, sc, law):
    """Which of the material, the scales and the soft-grain law holds ``name``."""
    return sc if name in _SCALES else law if name in _LAW else m


def _with(m0: Material, sc0: Scales, law0, free, x):
    """The material, scales and soft-grain law (None: rigid) with the free parameters
    set to ``x``."""
    vals = dict(zip(free, map(float, x), strict=True))
    m = m0.replace(**{k: v for k, v in vals.items() if k not in _SCALES + _LAW})
    sc = sc0.replace(**{k: v for k, v in vals.items() if k in _SCALES})
    law = law0 if law0 is None else law0.replace(
        **{k: v for k, v in vals.items() if k in _LAW})
    return m, sc, law


def _jacobian(datasets, wts, params, free, y, scale):
    """``d r / d y`` (``y``: the scaled free parameters): waves by their implicit-function
    derivatives, the other tables by forward differences (backward at a bound)."""
    m, sc, fluid_law = params(y * scale)
    blocks = []
    for w, d in zip(wts, datasets, strict=True):
        r0 = dataset_residuals(d, m, fluid_law, sc)  # (the waves at y)
        model = model_of(d)
        if model.analytic_jacobian:
            blocks.append(w * model.jacobian(d, free) * scale[None, :])
            continue
        Jd = np.empty((len(r0), len(free)))
        for k in range(len(free)):
            step = 1e-7 * max(1.0, abs(y[k]))
            for sgn in (1.0, -1.0):
                yk = y.copy()
                yk[k] += sgn * step
                try:
                    mk, sck, lawk = params(yk * scale)
                except ValueError:
                    continue
                Jd[:, k] = sgn * (dataset_residuals(d, mk, lawk, sck) - r0) / step
                break
        blocks.append(w * Jd)
    return np.vstack(blocks)


def check_mixing(free, material: Material):
    """A :class:`ParameterError` for a free parameter of a mixing family the material
    does not use (its residuals could not depend on it)."""
    unused = [p for p in free if p in material.unused()]
    if unused:
        raise ParameterError(f"{', '.join(unused)}: not a parameter of the material's mixing "
                             f"function (mixing = {material.mixing!r} uses "
                             f"{', '.join(MIXING_PARAMETERS[material.mixing])}); free it with "
                             "the family that uses it")


def check_fluid_law(free, fluid_law, kinds):
    """A :class:`ParameterError` where the soft-grain law and a fit do not go together:
    its parameters free without it, or it with a wave table (the waves are computed with
    the rigid-grain law, Eq. 26: the avalanche forms have no other)."""
    law_free = [p for p in free if p in _LAW]
    if law_free and fluid_law is None:
        raise ParameterError(f"{', '.join(law_free)}: parameter(s) of the soft-grain fluid law "
                             "(Eq. 19), free only with that law (a case's [fluid_law] kind = "
                             "'soft'; fluid_law=SoftGrainLaw(...) in Python)")
    if fluid_law is not None and not all(model_of(k).soft_law for k in kinds):
        raise ParameterError("the wave tables are evaluated with the rigid-grain law (Eq. 26; "
                             "the avalanche forms have no other): fit them without the "
                             "soft-grain fluid law (a case: remove [fluid_law] or set kind = "
                             "'rigid')")


def _search_box(free, m0: Material, bounds, sc0: Scales | None = None, law0=None):
    """Bounds and start of the free parameters (validated)."""
    unknown = [p for p in free if p not in PARAMETERS]
    if unknown or not free or len(set(free)) != len(free):
        raise ParameterError(f"free parameters must be distinct names among "
                             f"{', '.join(PARAMETERS)}; got {list(free)}")
    b = dict(DEFAULT_BOUNDS)
    b.update(bounds or {})
    lo = np.array([b[p][0] for p in free], float)
    hi = np.array([b[p][1] for p in free], float)
    sc0 = sc0 or Scales()
    x0 = np.array([getattr(_owner(p, m0, sc0, law0), p) for p in free], float)
    if np.any(x0 < lo) or np.any(x0 > hi):
        raise ParameterError("starting values lie outside the bounds: " + ", ".join(
            f"{p} = {v:g} not in [{a:g}, {c:g}]"
            for p, v, a, c in zip(free, x0, lo, hi, strict=True) if not a <= v <= c))
    return lo, hi, x0


def _undetermined(J, x, free):
    """Parameters along directions with relative singular values below 1e-6 of the
    column-scaled Jacobian (all of them when there are fewer residuals than
    parameters)."""
    Js = J * np.maximum(np.abs(x), 1e-3)[None, :]
    _, sv, Vt = np.linalg.svd(Js, full_matrices=True)
    rel = np.zeros(len(free))
    rel[: len(sv)] = sv / sv[0] if sv.size and sv[0] > 0 else 0.0
    undetermined = []
    for k in np.nonzero(rel < 1e-6)[0]:
        v = np.abs(Vt[k])
        for i in np.nonzero(v > 0.3)[0]:
            if free[i] not in undetermined:
                undetermined.append(free[i])
    return undetermined, sv


def _covariance(J, ok, s2, n):
    """Covariance, standard errors and correlations of the determined parameters."""
    cov = np.full((n, n), np.nan)
    if ok:
        Jo = J[:, ok]
        cov_ok = np.linalg.pinv(Jo.T @ Jo) * s2
        for a, i in enumerate(ok):
            for c, j in enumerate(ok):
                cov[i, j] = cov_ok[a, c]
    err = np.sqrt(np.abs(np.diag(cov)))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(err, err)
    return cov, err, corr
