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

from .params import Material, ParameterError, angle_from_slope, slope_from_angle
from .steady.stability import delta_stop, first_integral, h_start

__all__ = ["DataError", "Dataset", "load_dataset", "read_csv_rows", "calibrate",
           "CalibrationResult", "dataset_residuals", "PARAMETERS", "DATA_KINDS", "DEFAULT_BOUNDS"]

PARAMETERS = tuple(Material.specs())
#: the search interval of each parameter, declared with the parameter (:mod:`pft_fem.params`)
DEFAULT_BOUNDS = {name: spec.fit for name, (spec, _) in Material.specs().items()}
DATA_KINDS = {
    "stability": ({"h_stop", "h_start"}, {"sigma_h_stop", "sigma_h_start"}),
    "flow_rule": ({"h_over_h_stop", "froude"}, {"sigma"}),
    "velocity_ratio": ({"h_over_h_stop", "velocity_ratio"}, {"sigma"}),
    "static_layer": ({"static_layer"}, {"sigma", "h_over_h_stop"}),
}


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
            cols[h].append(_parse_float(path, ln, h, x, allow_empty=kind == "stability"
                                        and h in need | optional))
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
                 "sigma_h_start", "froude", "velocity_ratio"):
        if name in cols:
            v = cols[name]
            bad = np.nonzero(v <= 0 if name.startswith(("h_", "sigma")) else v < 0)[0]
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
    return Dataset(kind, slope, cols, str(path), lines)


# -- the model ---------------------------------------------------------------------

def _model(ds: Dataset, m: Material, fluid_law=None):
    """Model values (same layout as the data) for one data set."""
    if ds.kind == "stability":
        inv_stop = np.array([1.0 / first_integral(s, m).fold()[0] for s in ds.slope])
        inv_start = 1.0 / np.atleast_1d(h_start(ds.slope, m))
        return {"inv_h_stop": inv_stop, "inv_h_start": inv_start}
    from .steady.chute import flow_rule

    out = np.full(len(ds), np.nan)
    ratios = ds.columns.get("h_over_h_stop", np.full(len(ds), 1.5))
    key = {"flow_rule": "froude", "velocity_ratio": "velocity_ratio",
           "static_layer": "static_layer"}[ds.kind]
    for s in np.unique(ds.slope):
        idx = np.nonzero(ds.slope == s)[0]
        if not first_integral(s, m).flows:
            out[idx] = 0.0 if key != "static_layer" else 0.0
            continue
        fr = flow_rule([s], ratios[idx], m, keep_profiles=False, fluid_law=fluid_law)
        order = np.argsort(ratios[idx], kind="stable")
        vals = np.empty(len(idx))
        vals[order] = fr[key]
        out[idx] = vals
    return {key: out}


def dataset_residuals(ds: Dataset, m: Material, fluid_law=None):
    """``(model - measured) / sigma`` of one data set (``fluid_law``: the soft-grain law
    of the velocities, None for the rigid one; the depths do not depend on it)."""
    mod = _model(ds, m, fluid_law)
    if ds.kind == "stability":
        res = []
        for name in ("h_stop", "h_start"):
            obs = ds.columns[name]
            sig = ds.columns.get(f"sigma_{name}", np.ones(len(ds)))
            ok = np.isfinite(obs)
            r = (mod[f"inv_{name}"][ok] - 1.0 / obs[ok]) * obs[ok] ** 2 / sig[ok]
            res.append(r)
        return np.concatenate(res)
    key = next(iter(mod))
    sig = ds.columns.get("sigma", np.ones(len(ds)))
    return (mod[key] - ds.columns[key]) / sig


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
              fluid_law=None) -> CalibrationResult:
    """Fit the ``free`` parameters of ``material`` to ``data`` (Datasets).

    Fewer residuals than free parameters is a :class:`DataError`; with exactly as
    many (and relative sigmas) the fit has no error bars.

    Parameters
    ----------
    data
        A :class:`Dataset` or a list of them.
    free
        Names among :data:`PARAMETERS`.
    material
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
        the rigid-grain law, Eq. 26).
    """
    datasets = [data] if isinstance(data, Dataset) else list(data)
    if not datasets:
        raise ParameterError("no data to calibrate against")
    m0 = material or Material()
    free = tuple(free)
    lo, hi, x0 = _search_box(free, m0, bounds)
    scale = np.maximum(np.abs(x0), 1e-3)

    def mat(x):
        return m0.replace(**{p: float(v) for p, v in zip(free, x, strict=True)})

    def fun(y):
        try:
            m = mat(y * scale)
        except ValueError:
            return np.full(nres, 1e6)
        return np.concatenate([dataset_residuals(d, m, fluid_law) for d in datasets])

    nres = len(np.concatenate([dataset_residuals(d, m0, fluid_law) for d in datasets]))
    if nres < len(free):
        raise DataError(f"{nres} residual{'s' if nres != 1 else ''} (data values) for "
                        f"{len(free)} free parameters ({', '.join(free)}): the fit is "
                        "underdetermined; give more data or fewer free parameters")
    res = least_squares(fun, x0 / scale, bounds=(lo / scale, hi / scale), loss=loss,
                        f_scale=f_scale, xtol=tol, ftol=tol, gtol=tol, max_nfev=max_nfev,
                        x_scale="jac", diff_step=1e-7)
    x = res.x * scale
    J = res.jac / scale[None, :]  # d r / d x
    dof = max(nres - len(free), 1)
    s2 = 1.0 if absolute_sigma else float(2.0 * res.cost / dof)
    undetermined, sv = _undetermined(J, x, free)
    if nres == len(free) and not absolute_sigma:
        s2 = math.nan  # no residual degree of freedom: no estimate of the scatter
    cov, err, corr = _covariance(J, [i for i, p in enumerate(free) if p not in undetermined],
                                 s2, len(free))
    m = mat(x)
    resid, rms = {}, {}
    for d in datasets:
        r = dataset_residuals(d, m, fluid_law)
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
        fluid_law=fluid_law)


def _search_box(free, m0: Material, bounds):
    """Bounds and start of the free parameters (validated)."""
    unknown = [p for p in free if p not in PARAMETERS]
    if unknown or not free or len(set(free)) != len(free):
        raise ParameterError(f"free parameters must be distinct names among "
                             f"{', '.join(PARAMETERS)}; got {list(free)}")
    b = dict(DEFAULT_BOUNDS)
    b.update(bounds or {})
    lo = np.array([b[p][0] for p in free], float)
    hi = np.array([b[p][1] for p in free], float)
    x0 = np.array([getattr(m0, p) for p in free], float)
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
