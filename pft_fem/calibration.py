r"""Calibration of material parameters against measurements (Sec. III.E, IV.A).

The paper calibrates by hand: Fig. 6 fits ``A`` and ``delta0`` (with
``rho_star = 0.6``) to measured ``h_stop`` and ``h_start``; Fig. 7 sets
``mu0`` from the flow rule; Fig. 9 shows that ``u`` controls the velocity
ratio.  :func:`calibrate` does it by weighted least squares
(:func:`scipy.optimize.least_squares`) over any subset of
``rho_star, A, delta0, u, mu0``.

Data sets (CSV files with a header; ``#`` starts a comment line):

==================  ==================================================================
kind                columns (``angle_deg`` in degrees, or ``slope`` = tan(phi))
==================  ==================================================================
``stability``       ``angle_deg``/``slope``; ``h_stop`` and/or ``h_start`` (grains, empty
                    for none); optional ``sigma_h_stop``, ``sigma_h_start``
``flow_rule``       ``angle_deg``/``slope``, ``h_over_h_stop``, ``froude``; optional ``sigma``
``velocity_ratio``  ``angle_deg``/``slope``, ``h_over_h_stop``, ``velocity_ratio``; ``sigma``
``static_layer``    ``angle_deg``/``slope``, ``static_layer`` (grains); optional
                    ``h_over_h_stop`` (default 1.5), ``sigma``
==================  ==================================================================

Residuals are ``(model - measured) / sigma`` (sigma defaults to 1, i.e. the
fit is unweighted in the measured units).  Depths ``h_stop``, ``h_start`` are
compared through :math:`1/h`, scaled back to depth units,
:math:`r = (1/h_m - 1/h_o)\,h_o^2/\sigma`: the same as
:math:`(h_o - h_m)/\sigma` to first order, but continuous where the model's
depth becomes infinite (below :math:`\delta_{stop}` or :math:`\delta_{start}`),
so the optimizer never sees an infinite residual.

Uncertainties come from the Jacobian at the optimum,
:math:`C = s^2 (J^{\mathsf T}J)^{-1}` with :math:`s^2` the residual variance
(or 1 when ``absolute_sigma``); parameters along directions with relative
singular values below ``1e-6`` are reported as not determined by the data
instead of being given error bars.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from .nonlinear import ConvergenceError
from .params import (
    Material,
    ParameterError,
    Scales,
    SoftGrainLaw,
    angle_from_slope,
    slope_from_angle,
)
from .steady.thresholds import delta_stop, first_integral, h_start
from .travelling.targets import WAVE_CONDITIONS, WAVE_TARGETS

__all__ = ["DataError", "Dataset", "load_dataset", "read_csv_rows", "calibrate",
           "CalibrationResult", "dataset_residuals", "wave_jacobian", "EvaluationLog",
           "PARAMETERS", "DATA_KINDS", "DEFAULT_BOUNDS", "WAVE_PENALTY", "check_fluid_law"]

#: the material's parameters, the scales of Eq. 10 (``l_over_d``, ``tau``), then the
#: soft-grain fluid law's (Eq. 19: ``alpha``, ``beta``, ``xi``; free only with that law)
PARAMETERS = tuple(Material.specs()) + tuple(Scales.specs()) + tuple(SoftGrainLaw.specs())
_SCALES = tuple(Scales.specs())
_LAW = tuple(SoftGrainLaw.specs())
#: the search interval of each parameter, declared with the parameter (:mod:`pft_fem.params`)
DEFAULT_BOUNDS = {name: spec.fit for cls in (Material, Scales, SoftGrainLaw)
                  for name, (spec, _) in cls.specs().items()}
DATA_KINDS = {
    "stability": ({"h_stop", "h_start"}, {"sigma_h_stop", "sigma_h_start"}),
    "flow_rule": ({"h_over_h_stop", "froude"}, {"sigma"}),
    "velocity_ratio": ({"h_over_h_stop", "velocity_ratio"}, {"sigma"}),
    "static_layer": ({"static_layer"}, {"sigma", "h_over_h_stop"}),
    "wave": (set(WAVE_TARGETS) | set(WAVE_CONDITIONS),
             {f"sigma_{t}" for t in WAVE_TARGETS}),
}
#: kinds whose empty entries mean "no value on this row"
_SPARSE = ("stability", "wave")


class DataError(ValueError):
    """An invalid measurement file (the message names file, line and column)."""


@dataclass
class Dataset:
    """One measurement table."""

    kind: str
    slope: np.ndarray
    columns: dict
    source: str = "<data>"
    lines: np.ndarray | None = None
    #: kind ``wave``: the :class:`~pft_fem.travelling.targets.WaveModel` that computes them
    model: object = field(default=None, repr=False)
    #: kind ``wave``: the last residual of each (row, target) that had a wave
    last_valid: dict = field(default_factory=dict, repr=False)

    @property
    def condition(self):
        """Kind ``wave``: the column selecting the wave (one of ``WAVE_CONDITIONS``)."""
        return next((c for c in WAVE_CONDITIONS if c in self.columns), None)

    @property
    def targets(self):
        """The measured columns, in their residual order."""
        if self.kind == "stability":
            return ("h_stop", "h_start")
        if self.kind == "wave":
            return tuple(t for t in WAVE_TARGETS if t in self.columns)
        return ({"flow_rule": "froude", "velocity_ratio": "velocity_ratio",
                 "static_layer": "static_layer"}[self.kind],)

    def n_residuals(self) -> int:
        """How many residuals :func:`dataset_residuals` gives (also for a table made
        in Python, without line numbers)."""
        if self.kind in _SPARSE:
            return int(sum(np.count_nonzero(np.isfinite(self.columns[t]))
                           for t in self.targets))
        return len(self)

    def residual_lines(self):
        """The line number of every residual of :func:`dataset_residuals`."""
        if self.kind in _SPARSE:
            return np.concatenate([self.lines[np.isfinite(self.columns[t])]
                                   for t in self.targets])
        return self.lines

    def __len__(self):
        return len(self.slope)

    @property
    def angle_deg(self):
        return angle_from_slope(self.slope)


def _parse_float(path, line, col, text, allow_empty):
    t = text.strip()
    if t == "":
        if allow_empty:
            return math.nan
        raise DataError(f"{path}, line {line}, column {col!r}: empty value")
    try:
        v = float(t)
    except ValueError:
        raise DataError(f"{path}, line {line}, column {col!r}: {t!r} is not a number") from None
    if not math.isfinite(v):
        raise DataError(f"{path}, line {line}, column {col!r}: {t!r} is not finite")
    return v


MAX_CSV_BYTES = 50_000_000


def read_csv_rows(path) -> list:
    """``[(line number, fields)]`` of the non-empty, non-comment lines of a CSV file
    (UTF-8, a byte-order mark accepted); a :class:`DataError` naming the file, and
    the line where it can, for anything unreadable.  The header (the first row) must
    name each column once."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"data file not found: {path}")
    if path.is_dir():
        raise DataError(f"data file {path} is a folder, not a file")
    try:
        if path.stat().st_size > MAX_CSV_BYTES:
            raise DataError(f"data file {path} is larger than {MAX_CSV_BYTES} bytes")
        data = path.read_bytes()
    except OSError as e:
        raise DataError(f"cannot read data file {path}: {e.strerror or e}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise DataError(f"{path}, line {line}: not UTF-8 text (byte 0x{data[e.start]:02x}); "
                        "save it as UTF-8") from None
    reader = csv.reader(text.splitlines())
    rows = []
    try:
        for i, r in enumerate(reader):
            if r and not r[0].lstrip().startswith("#") and any(x.strip() for x in r):
                rows.append((i + 1, r))
    except csv.Error as e:
        raise DataError(f"{path}, line {reader.line_num}: not a valid CSV line ({e})") from None
    if rows:
        header = [h.strip() for h in rows[0][1]]
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise DataError(f"{path}, line {rows[0][0]}: column {dup[0]!r} appears more than "
                            "once in the header")
    return rows


def _read_rows(path: Path, kind: str):
    """Header and data rows of a measurement CSV, with their line numbers."""
    rows = read_csv_rows(path)
    if not rows:
        raise DataError(f"{path}: no header line")
    hline, header = rows[0]
    header = [h.strip() for h in header]
    need, optional = DATA_KINDS[kind]
    if "angle_deg" not in header and "slope" not in header:
        raise DataError(f"{path}, line {hline}: missing column 'angle_deg' or 'slope' "
                        f"(columns found: {', '.join(header)})")
    if kind == "stability":
        if not (set(header) & need):
            raise DataError(f"{path}, line {hline}: missing column 'h_stop' or 'h_start' "
                            f"(columns found: {', '.join(header)})")
    elif kind == "wave":
        conds = [c for c in WAVE_CONDITIONS if c in header]
        if len(conds) != 1:
            raise DataError(f"{path}, line {hline}: a wave table needs exactly one of the "
                            f"columns {', '.join(WAVE_CONDITIONS)} (which wave of the family: "
                            f"given excess mass or given bed); found {conds or 'none'}")
        given = conds[0][len("given_"):]
        if given in header:
            raise DataError(f"{path}, line {hline}: column {given!r} is both given "
                            f"({conds[0]!r}) and a target")
        if not set(header) & set(WAVE_TARGETS):
            raise DataError(f"{path}, line {hline}: no target column; give at least one of "
                            f"{', '.join(WAVE_TARGETS)}")
    else:
        missing = sorted(need - set(header))
        if missing:
            raise DataError(f"{path}, line {hline}: missing column {missing[0]!r} "
                            f"(columns found: {', '.join(header)})")
    allowed = need | optional | {"angle_deg", "slope"}
    extra = [h for h in header if h not in allowed]
    if extra:
        raise DataError(f"{path}, line {hline}: unknown column {extra[0]!r}; valid columns for "
                        f"{kind!r}: {', '.join(sorted(allowed))}")
    return header, rows[1:]


def _columns(path, kind, header, rows):
    """Numeric columns (NaN for empty optional stability entries) and line numbers."""
    need, optional = DATA_KINDS[kind]
    cols = {h: [] for h in header}
    lines = []
    for ln, r in rows:
        if len(r) != len(header):
            raise DataError(f"{path}, line {ln}: {len(r)} fields, the header has {len(header)}")
        for h, x in zip(header, r, strict=True):
            cols[h].append(_parse_float(path, ln, h, x, allow_empty=kind in _SPARSE
                                        and h in need | optional
                                        and not h.startswith("given_")))
        lines.append(ln)
    if not lines:
        raise DataError(f"{path}: no data rows")
    return {h: np.array(v) for h, v in cols.items()}, np.array(lines)


def _slopes(path, cols, lines):
    """The slope of every row (from ``angle_deg`` or ``slope``) and the column it came from."""
    if "angle_deg" in cols:
        a = cols.pop("angle_deg")
        bad = np.nonzero((a <= 0) | (a >= 90))[0]
        if bad.size:
            raise DataError(f"{path}, line {lines[bad[0]]}, column 'angle_deg': {a[bad[0]]:g} is "
                            "out of range (0, 90)")
        slope = np.atleast_1d(slope_from_angle(a))
        given = cols.pop("slope", None)
        if given is not None:
            bad = np.nonzero(~np.isclose(given, slope, rtol=1e-4, atol=0.0))[0]
            if bad.size:
                i = bad[0]
                raise DataError(f"{path}, line {lines[i]}: columns 'angle_deg' ({a[i]:g} deg, "
                                f"slope {slope[i]:.6g}) and 'slope' ({given[i]:g}) contradict "
                                "each other; give one of them")
        return slope, "angle_deg"
    slope = cols.pop("slope")
    bad = np.nonzero(slope <= 0)[0]
    if bad.size:
        raise DataError(f"{path}, line {lines[bad[0]]}, column 'slope': {slope[bad[0]]:g} must "
                        "be > 0")
    return slope, "slope"


def _check_values(path, kind, cols, lines, slope, scol, material):
    for name in ("h_stop", "h_start", "static_layer", "sigma", "sigma_h_stop",
                 "sigma_h_start", "froude", "velocity_ratio",
                 *WAVE_TARGETS, *WAVE_CONDITIONS, *(f"sigma_{t}" for t in WAVE_TARGETS)):
        if name in cols:
            v = cols[name]
            positive = name.startswith(("h_", "sigma", "given_", "speed", "width", "excess"))
            bad = np.nonzero(v <= 0 if positive else v < 0)[0]
            bad = bad[np.isfinite(v[bad])]
            if bad.size:
                raise DataError(f"{path}, line {lines[bad[0]]}, column {name!r}: {v[bad[0]]:g} "
                                "must be positive")
    if "h_over_h_stop" in cols:
        v = cols["h_over_h_stop"]
        bad = np.nonzero(v < 1.0)[0]
        if bad.size:
            raise DataError(f"{path}, line {lines[bad[0]]}, column 'h_over_h_stop': {v[bad[0]]:g} "
                            "is below 1 (no steady flow below h_stop)")
    if kind == "stability" and "h_stop" in cols and material is not None:
        ds = delta_stop(material)
        bad = np.nonzero((slope <= ds) & np.isfinite(cols["h_stop"]))[0]
        if bad.size:
            i = bad[0]
            raise DataError(
                f"{path}, line {lines[i]}, column {scol!r}: h_stop is given at "
                f"{angle_from_slope(slope[i]):.4g} deg, below delta_stop = "
                f"{angle_from_slope(ds):.4g} deg of the starting parameters, where no steady "
                "flow exists; choose starting values with a smaller delta_stop or drop the row")


def load_dataset(path, kind: str, material: Material | None = None) -> Dataset:
    """Read and validate one measurement CSV of ``kind`` (see the module docstring).

    ``material`` (the starting parameters) is used to refuse ``h_stop`` data
    below its :math:`\\delta_{stop}`."""
    path = Path(path)
    if kind not in DATA_KINDS:
        raise DataError(f"{path}: unknown data kind {kind!r}; valid kinds: "
                        f"{', '.join(DATA_KINDS)}")
    header, rows = _read_rows(path, kind)
    cols, lines = _columns(path, kind, header, rows)
    slope, scol = _slopes(path, cols, lines)
    _check_values(path, kind, cols, lines, slope, scol, material)
    if kind == "stability":
        for name in ("h_stop", "h_start"):
            if name not in cols:
                cols[name] = np.full(len(slope), np.nan)
        if not (np.any(np.isfinite(cols["h_stop"])) or np.any(np.isfinite(cols["h_start"]))):
            raise DataError(f"{path}: every h_stop and h_start is empty: no depth to fit")
    if kind == "wave" and not any(np.any(np.isfinite(cols[t])) for t in WAVE_TARGETS
                                  if t in cols):
        raise DataError(f"{path}: every target value is empty: nothing to fit")
    return Dataset(kind, slope, cols, str(path), lines)


# -- the model ---------------------------------------------------------------------

#: the residual (in sigmas) of a target where the model has no value (no wave; no
#: steady flow of that depth, or its solve failed at these parameters)
WAVE_PENALTY = 100.0


def _model(ds: Dataset, m: Material, fluid_law=None, scales: Scales | None = None):
    """Model values (same layout as the data) for one data set."""
    if ds.kind == "stability":
        inv_stop = np.array([1.0 / first_integral(s, m, scales).fold()[0] for s in ds.slope])
        inv_start = 1.0 / np.atleast_1d(h_start(ds.slope, m, scales))
        return {"inv_h_stop": inv_stop, "inv_h_start": inv_start}
    if ds.kind == "wave":
        return _wave_model(ds, m, scales)
    from .steady.chute import flow_rule

    out = np.full(len(ds), np.nan)
    ratios = ds.columns.get("h_over_h_stop", np.full(len(ds), 1.5))
    key = ds.targets[0]
    for s in np.unique(ds.slope):
        idx = np.nonzero(ds.slope == s)[0]
        if not first_integral(s, m, scales).flows:
            out[idx] = 0.0
            continue
        try:
            fr = flow_rule([s], ratios[idx], m, scales, keep_profiles=False,
                           fluid_law=fluid_law)
        except (ValueError, ConvergenceError):  # no such flow at these parameters
            continue
        order = np.argsort(ratios[idx], kind="stable")
        vals = np.empty(len(idx))
        vals[order] = fr[key]
        out[idx] = vals
    return {key: out}


def _wave_model(ds: Dataset, m: Material, scales):
    """The measures of each row's wave (NaN where the model has none)."""
    if ds.model is None:
        raise DataError(f"{ds.source}: a wave table needs a wave model (the start wave and "
                        "its mesh: [wave_model] of a calibrate case)")
    cond = ds.condition
    out = {t: np.full(len(ds), np.nan) for t in ds.targets}
    for i, (s, v) in enumerate(zip(ds.slope, ds.columns[cond], strict=True)):
        w = ds.model.solve(float(s), cond, float(v), m, scales)
        if w is not None:
            meas = w.measures(ds.model.mesh.threshold)
            for t in ds.targets:
                out[t][i] = meas[t]
    return out


def _sigma(ds, name):
    return ds.columns.get(f"sigma_{name}", ds.columns.get("sigma", np.ones(len(ds))))


def dataset_residuals(ds: Dataset, m: Material, fluid_law=None, scales: Scales | None = None):
    """``(model - measured) / sigma`` of one data set (``fluid_law``: the soft-grain law
    of the velocities, None for the rigid one; the depths do not depend on it); a wave
    target where the model has no wave is :data:`WAVE_PENALTY`.  Depths of a stability
    table are compared in their inverse, ``(1/h_model - 1/h) h^2 / sigma`` (to first order
    ``(h - h_model) / sigma``: the opposite sign), so that an infinite ``h_stop`` or
    ``h_start`` of the model gives a finite residual."""
    mod = _model(ds, m, fluid_law, scales)
    if ds.kind == "stability":
        res = []
        for name in ("h_stop", "h_start"):
            obs = ds.columns[name]
            sig = _sigma(ds, name)
            ok = np.isfinite(obs)
            r = (mod[f"inv_{name}"][ok] - 1.0 / obs[ok]) * obs[ok] ** 2 / sig[ok]
            res.append(r)
        return np.concatenate(res)
    if ds.kind == "wave":
        return _wave_residuals(ds, mod)
    key = ds.targets[0]
    r = (mod[key] - ds.columns[key]) / _sigma(ds, key)
    return np.where(np.isfinite(r), r, WAVE_PENALTY)


def _wave_residuals(ds: Dataset, mod):
    """Residuals of a wave table; where the model has no wave, the row's last residual
    with a wave moved :data:`WAVE_PENALTY` further from zero (so that a step into a
    region without waves always costs more than the point it came from, and the
    optimizer's trust region shrinks back), or the penalty itself if the row never had
    a wave."""
    res = []
    for t in ds.targets:
        obs, ok = ds.columns[t], np.isfinite(ds.columns[t])
        r = (mod[t][ok] - obs[ok]) / _sigma(ds, t)[ok]
        for j, i in enumerate(np.nonzero(ok)[0]):
            if np.isfinite(r[j]):
                ds.last_valid[(int(i), t)] = float(r[j])
            else:
                last = ds.last_valid.get((int(i), t))
                r[j] = WAVE_PENALTY if last is None else last + math.copysign(WAVE_PENALTY,
                                                                                last)
        res.append(r)
    return np.concatenate(res)


def wave_jacobian(ds: Dataset, free) -> np.ndarray:
    """``d residual / d p`` of a wave table at the waves last computed for it (by
    :func:`dataset_residuals`), from the implicit-function-theorem derivatives of
    :meth:`~pft_fem.travelling.targets.WaveModel.sensitivities`; zero on a row without
    a wave (its residual is the constant penalty)."""
    cond = ds.condition
    rows = {t: np.zeros((len(ds), len(free))) for t in ds.targets}
    for i, (s, v) in enumerate(zip(ds.slope, ds.columns[cond], strict=True)):
        key = (float(s), cond, float(v))
        if key not in ds.model.states or not ds.model.has_wave(key):
            continue
        sens = ds.model.sensitivities(float(s), cond, float(v), list(free), ds.targets)
        for t in ds.targets:
            rows[t][i] = sens[t]
    out = []
    for t in ds.targets:
        ok = np.isfinite(ds.columns[t])
        out.append(rows[t][ok] / _sigma(ds, t)[ok, None])
    return np.vstack(out)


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
        A store of evaluations (:class:`EvaluationLog`): residuals and Jacobians
        already computed at a point are taken from it (a resumed fit repeats
        none), new ones are added.
    progress
        ``progress(evaluations, cost)`` after every residual evaluation.

    """
    datasets = [data] if isinstance(data, Dataset) else list(data)
    if not datasets:
        raise ParameterError("no data to calibrate against")
    m0, sc0 = material or Material(), scales or Scales()
    free = tuple(free)
    check_fluid_law(free, fluid_law, [d.kind for d in datasets])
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
    waves = any(d.kind == "wave" for d in datasets)
    res = least_squares(obj.fun, x0 / scale, jac=obj.jac if waves else "2-point",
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
        import hashlib

        # one fit's evaluations apart from another's (other weights, start or free set)
        ident = repr((tuple(free), [float(v).hex() for v in scale], wts.tolist()))
        self.tag = hashlib.sha256(ident.encode()).hexdigest()[:12]

    def residuals(self, m, sc, law):
        return np.concatenate([w * dataset_residuals(d, m, law, sc)
                               for w, d in zip(self.wts, self.datasets, strict=True)])

    def _wave_memory(self):
        """The wave tables' last residuals with a wave (NaN: none yet), flattened: what
        the penalty of a later evaluation without a wave is built from."""
        return [d.last_valid.get((i, t), math.nan) for d in self.datasets if d.kind == "wave"
                for t in d.targets for i in range(len(d))]

    def _restore_wave_memory(self, v):
        it = iter(v)
        for d in (d for d in self.datasets if d.kind == "wave"):
            for t in d.targets:
                for i in range(len(d)):
                    x = float(next(it))
                    if math.isfinite(x):
                        d.last_valid[(i, t)] = x

    def fun(self, y):
        ev = self.evaluations
        waves = any(d.kind == "wave" for d in self.datasets)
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
                if waves:  # so that a resumed fit's penalties are those of this one
                    ev.put(f"v:{self.tag}", y, self._wave_memory())
        elif waves:
            mem = ev.get(f"v:{self.tag}", y)
            if mem is not None:
                self._restore_wave_memory(mem)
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
        if d.kind == "wave":
            blocks.append(w * wave_jacobian(d, free) * scale[None, :])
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


class EvaluationLog:
    """Residuals and Jacobians of a fit, kept in memory and appended to a file (one
    JSON line each, written and flushed as it comes), so that a killed fit, run
    again with the same start, takes every evaluation it already did from the file:
    the optimizer's path is deterministic, so it replays to where it stopped.  A
    line cut short by the kill is ignored."""

    def __init__(self, path=None):
        import json

        self.path = None if path is None else Path(path)
        self.data: dict = {}
        self.reused = 0
        if self.path is not None and self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    d = json.loads(line)
                    self.data[(d["kind"], d["y"])] = np.array(d["value"], float)
                except (ValueError, KeyError, TypeError):
                    continue

    @staticmethod
    def _key(y):
        return ",".join(float(v).hex() for v in np.asarray(y, float))

    def get(self, kind, y):
        v = self.data.get((kind, self._key(y)))
        if v is not None:
            self.reused += 1
            return v.copy()
        return None

    def put(self, kind, y, value):
        import json

        from .io import record

        key = self._key(y)
        value = np.asarray(value, float)
        self.data[(kind, key)] = value.copy()
        if self.path is not None:
            record(self.path)
            with open(self.path, "a") as fh:
                fh.write(json.dumps({"kind": kind, "y": key, "value": value.tolist()}) + "\n")
                fh.flush()

    def __len__(self):
        return len(self.data)


def check_fluid_law(free, fluid_law, kinds):
    """A :class:`ParameterError` where the soft-grain law and a fit do not go together:
    its parameters free without it, or it with a wave table (the waves are computed with
    the rigid-grain law, Eq. 26: the avalanche forms have no other)."""
    law_free = [p for p in free if p in _LAW]
    if law_free and fluid_law is None:
        raise ParameterError(f"{', '.join(law_free)}: parameter(s) of the soft-grain fluid law "
                             "(Eq. 19), free only with that law (a case's [fluid_law] kind = "
                             "'soft'; fluid_law=SoftGrainLaw(...) in Python)")
    if fluid_law is not None and "wave" in kinds:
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
