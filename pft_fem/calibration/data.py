r"""Measurement tables of a calibration: the CSV format, its validation and the
:class:`Dataset` a fit reads.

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
``wave``            ``angle_deg``/``slope``, one of :data:`WAVE_CONDITIONS` (which wave of
                    the family), at least one of :data:`WAVE_TARGETS` (empty for none);
                    optional ``sigma_<target>``
==================  ==================================================================

Each kind's columns are a :class:`TableFormat` in :data:`DATA_KINDS`; every failure is
a :class:`DataError` naming the file, the line and the column.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..params import Material, angle_from_slope, slope_from_angle
from ..steady.thresholds import delta_stop

__all__ = ["DataError", "Dataset", "TableFormat", "DATA_KINDS", "WAVE_TARGETS",
           "WAVE_CONDITIONS", "MAX_CSV_BYTES", "read_csv_rows", "load_dataset"]

#: what a wave target may prescribe (the columns of a ``wave`` data set)
WAVE_TARGETS = ("speed", "excess_mass", "h_bed_over_h_stop", "h_max", "width",
                "width_no_tail", "static_layer_peak", "window_mass")
#: what selects the wave of the one-parameter family: its excess mass (the bed
#: thickness free) or its bed thickness over h_stop (the excess mass free)
WAVE_CONDITIONS = ("given_excess_mass", "given_h_bed_over_h_stop")

MAX_CSV_BYTES = 50_000_000
#: the smallest standard deviation a ``sigma`` column may give: the fit divides each
#: residual by its sigma, squares it and differentiates it, which overflows for smaller
#: ones (1/sigma^2 alone is infinite below about 1.3e-154); no measurement is known to
#: 50 digits
MIN_SIGMA = 1e-50
#: the largest measured value (a depth in grains, a Froude number, ...): larger is a
#: typo, and its residual (the h_stop one grows as its square) would overflow in the fit
MAX_VALUE = 1e15


class DataError(ValueError):
    """An invalid measurement file (the message names file, line and column)."""


class TableFormat:
    """The columns of one kind of table: ``need`` (all of them), ``optional`` and the
    measured ``target`` column; the checks of a kind with other rules are the methods
    its subclass overrides."""

    #: empty entries mean "no value on this row" (else an empty entry is an error)
    sparse = False

    def __init__(self, need, optional, target=None):
        self.need, self.optional, self.target = set(need), set(optional), target

    def targets(self, columns) -> tuple:
        """The measured columns, in their residual order."""
        return (self.target,)

    def check_header(self, path, hline, header):
        missing = sorted(self.need - set(header))
        if missing:
            raise DataError(f"{path}, line {hline}: missing column {missing[0]!r} "
                            f"(columns found: {', '.join(header)})")

    def check_rows(self, path, cols, lines, slope, scol, material):
        """Checks of the values that need the kind (after the common ones)."""

    def complete(self, path, cols, n):
        """The parsed columns made whole (missing optional columns), or a
        :class:`DataError` if nothing is left to fit."""


class StabilityFormat(TableFormat):
    """``h_stop`` and/or ``h_start`` per slope, either of them empty for none."""

    sparse = True

    def __init__(self):
        super().__init__({"h_stop", "h_start"}, {"sigma_h_stop", "sigma_h_start"})

    def targets(self, columns):
        return ("h_stop", "h_start")

    def check_header(self, path, hline, header):
        if not (set(header) & self.need):
            raise DataError(f"{path}, line {hline}: missing column 'h_stop' or 'h_start' "
                            f"(columns found: {', '.join(header)})")

    def check_rows(self, path, cols, lines, slope, scol, material):
        """``h_start`` above ``h_stop`` on some row that gives both (on every one, the
        columns are swapped: in the theory and in experiments a layer starts deeper than
        it stops); no ``h_stop`` below the :math:`\\delta_{stop}` of the starting
        parameters."""
        if "h_stop" in cols and "h_start" in cols:
            both = np.nonzero(np.isfinite(cols["h_stop"]) & np.isfinite(cols["h_start"]))[0]
            if both.size and np.all(cols["h_start"][both] < cols["h_stop"][both]):
                i = both[0]
                raise DataError(
                    f"{path}, line {lines[i]}: h_start = {cols['h_start'][i]:g} is below "
                    f"h_stop = {cols['h_stop'][i]:g}, and so on every row that gives both: a "
                    "layer starts to flow deeper than it stops (h_start >= h_stop), so the "
                    "two columns look swapped; check the header")
        if "h_stop" not in cols or material is None:
            return
        ds = delta_stop(material)
        bad = np.nonzero((slope <= ds) & np.isfinite(cols["h_stop"]))[0]
        if bad.size:
            i = bad[0]
            raise DataError(
                f"{path}, line {lines[i]}, column {scol!r}: h_stop is given at "
                f"{angle_from_slope(slope[i]):.4g} deg, below delta_stop = "
                f"{angle_from_slope(ds):.4g} deg of the starting parameters, where no steady "
                "flow exists; choose starting values with a smaller delta_stop or drop the row")

    def complete(self, path, cols, n):
        for name in ("h_stop", "h_start"):
            if name not in cols:
                cols[name] = np.full(n, np.nan)
        if not (np.any(np.isfinite(cols["h_stop"])) or np.any(np.isfinite(cols["h_start"]))):
            raise DataError(f"{path}: every h_stop and h_start is empty: no depth to fit")


class WaveFormat(TableFormat):
    """Solitary-wave targets: one condition column selects the wave, the targets given
    (empty for none) are fitted."""

    sparse = True

    def __init__(self):
        super().__init__(set(WAVE_TARGETS) | set(WAVE_CONDITIONS),
                         {f"sigma_{t}" for t in WAVE_TARGETS})

    def targets(self, columns):
        return tuple(t for t in WAVE_TARGETS if t in columns)

    def check_header(self, path, hline, header):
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

    def complete(self, path, cols, n):
        if not any(np.any(np.isfinite(cols[t])) for t in WAVE_TARGETS if t in cols):
            raise DataError(f"{path}: every target value is empty: nothing to fit")


#: the kinds of table and their columns
DATA_KINDS = {
    "stability": StabilityFormat(),
    "flow_rule": TableFormat({"h_over_h_stop", "froude"}, {"sigma"}, "froude"),
    "velocity_ratio": TableFormat({"h_over_h_stop", "velocity_ratio"}, {"sigma"},
                                  "velocity_ratio"),
    "static_layer": TableFormat({"static_layer"}, {"sigma", "h_over_h_stop"}, "static_layer"),
    "wave": WaveFormat(),
}


@dataclass
class Dataset:
    """One measurement table."""

    kind: str
    slope: np.ndarray
    columns: dict
    source: str = "<data>"
    lines: np.ndarray | None = None
    #: kind ``wave``: the :class:`~pft_fem.calibration.wave_model.WaveModel` that computes
    #: them
    model: object = field(default=None, repr=False)
    #: kind ``wave``: the last residual of each (row, target) that had a wave
    last_valid: dict = field(default_factory=dict, repr=False)

    @property
    def format(self) -> TableFormat:
        return DATA_KINDS[self.kind]

    @property
    def condition(self):
        """Kind ``wave``: the column selecting the wave (one of ``WAVE_CONDITIONS``)."""
        return next((c for c in WAVE_CONDITIONS if c in self.columns), None)

    @property
    def targets(self):
        """The measured columns, in their residual order."""
        return self.format.targets(self.columns)

    def n_residuals(self) -> int:
        """How many residuals :func:`~pft_fem.calibration.models.dataset_residuals` gives
        (also for a table made in Python, without line numbers)."""
        if self.format.sparse:
            return int(sum(np.count_nonzero(np.isfinite(self.columns[t]))
                           for t in self.targets))
        return len(self)

    def residual_lines(self):
        """The line number of every residual of
        :func:`~pft_fem.calibration.models.dataset_residuals`."""
        if self.format.sparse:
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


def _read_bytes(path: Path) -> bytes:
    """The bytes of a data file: a regular file only (a folder, a FIFO, a device or a
    socket is refused without reading it), at most :data:`MAX_CSV_BYTES` bytes."""
    from ..io import read_bytes_file

    return read_bytes_file(path, "data file", MAX_CSV_BYTES, DataError)


def read_csv_rows(path) -> list:
    """``[(line number, fields)]`` of the non-empty, non-comment lines of a CSV file
    (UTF-8, a byte-order mark accepted); a :class:`DataError` naming the file, and
    the line where it can, for anything unreadable.  The header (the first row) must
    name each column once."""
    path = Path(path)
    data = _read_bytes(path)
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
    fmt = DATA_KINDS[kind]
    if "angle_deg" not in header and "slope" not in header:
        raise DataError(f"{path}, line {hline}: missing column 'angle_deg' or 'slope' "
                        f"(columns found: {', '.join(header)})")
    fmt.check_header(path, hline, header)
    allowed = fmt.need | fmt.optional | {"angle_deg", "slope"}
    extra = [h for h in header if h not in allowed]
    if extra:
        raise DataError(f"{path}, line {hline}: unknown column {extra[0]!r}; valid columns for "
                        f"{kind!r}: {', '.join(sorted(allowed))}")
    return header, rows[1:]


def _columns(path, kind, header, rows):
    """Numeric columns (NaN for empty entries of a sparse table) and line numbers."""
    fmt = DATA_KINDS[kind]
    cols = {h: [] for h in header}
    lines = []
    for ln, r in rows:
        if len(r) != len(header):
            raise DataError(f"{path}, line {ln}: {len(r)} fields, the header has {len(header)}")
        for h, x in zip(header, r, strict=True):
            cols[h].append(_parse_float(path, ln, h, x, allow_empty=fmt.sparse
                                        and h in fmt.need | fmt.optional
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


#: the columns whose values must be positive (or >= 0), checked in this order
_SIGNED = ("h_stop", "h_start", "static_layer", "sigma", "sigma_h_stop", "sigma_h_start",
           "froude", "velocity_ratio", *WAVE_TARGETS, *WAVE_CONDITIONS,
           *(f"sigma_{t}" for t in WAVE_TARGETS))


def _check_sigma(path, name, v, lines):
    """No standard deviation below :data:`MIN_SIGMA` (its weight would overflow)."""
    with np.errstate(all="ignore"):
        bad = np.nonzero(np.isfinite(v) & (v > 0) & (v < MIN_SIGMA))[0]
    if bad.size:
        i = bad[0]
        raise DataError(f"{path}, line {lines[i]}, column {name!r}: {v[i]:g} is too small for a "
                        f"standard deviation (at least {MIN_SIGMA:g}: the fit weighs each "
                        "residual by 1/sigma^2, and its sums overflow for so small a sigma)")


def _check_size(path, name, v, lines):
    """No measured value larger than :data:`MAX_VALUE` in magnitude."""
    bad = np.nonzero(np.isfinite(v) & (np.abs(v) > MAX_VALUE))[0]
    if bad.size:
        i = bad[0]
        raise DataError(f"{path}, line {lines[i]}, column {name!r}: {v[i]:g} is too large (at "
                        f"most {MAX_VALUE:g} in magnitude: the fit's residuals would overflow)")


def _check_values(path, cols, lines):
    for name in _SIGNED:
        if name in cols:
            v = cols[name]
            positive = name.startswith(("h_", "sigma", "given_", "speed", "width", "excess"))
            bad = np.nonzero(v <= 0 if positive else v < 0)[0]
            bad = bad[np.isfinite(v[bad])]
            if bad.size:
                raise DataError(f"{path}, line {lines[bad[0]]}, column {name!r}: {v[bad[0]]:g} "
                                "must be positive")
            if name.startswith("sigma"):
                _check_sigma(path, name, v, lines)
            else:
                _check_size(path, name, v, lines)
    if "h_over_h_stop" in cols:
        v = cols["h_over_h_stop"]
        bad = np.nonzero(v < 1.0)[0]
        if bad.size:
            raise DataError(f"{path}, line {lines[bad[0]]}, column 'h_over_h_stop': {v[bad[0]]:g} "
                            "is below 1 (no steady flow below h_stop)")
        _check_size(path, "h_over_h_stop", v, lines)


def load_dataset(path, kind: str, material: Material | None = None) -> Dataset:
    """Read and validate one measurement CSV of ``kind`` (see the module docstring).

    ``material`` (the starting parameters) is used to refuse ``h_stop`` data
    below its :math:`\\delta_{stop}`."""
    path = Path(path)
    if kind not in DATA_KINDS:
        raise DataError(f"{path}: unknown data kind {kind!r}; valid kinds: "
                        f"{', '.join(DATA_KINDS)}")
    fmt = DATA_KINDS[kind]
    header, rows = _read_rows(path, kind)
    cols, lines = _columns(path, kind, header, rows)
    slope, scol = _slopes(path, cols, lines)
    _check_values(path, cols, lines)
    fmt.check_rows(path, cols, lines, slope, scol, material)
    fmt.complete(path, cols, len(slope))
    return Dataset(kind, slope, cols, str(path), lines)
