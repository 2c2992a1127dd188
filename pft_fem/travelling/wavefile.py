"""The one reader and writer of wave files: ``wave.npz`` (a travelling wave, written by
the ``travelling_wave`` kind, a family's ``points/NNNN.npz``, a calibration's
``fitted_wave_<i>.npz``) and ``final_state.npz`` (the last state of an avalanche run).

A file holds ``rho`` (the order parameter at the mesh nodes), ``h`` (the thickness of
each column) and, for a wave, its ``speed``, bed thickness ``h_bed`` and the mesh's
column positions ``x_col`` and levels ``s_lev`` (so that a wave of another mesh can be
interpolated); a state holds its time ``t``.  Each file names its format and version
(``format = "pft_fem.wave"`` or ``"pft_fem.state"``, ``version``); a file of another
format or of a newer version is refused with a message that says which it is.  Files
written before the marker existed (pft_fem ≤ 0.3) are read as version 0 by the arrays
they hold.

:func:`load_wave` checks the contents as well as the format: finite values, positive
thicknesses, a bed of non-negative thickness, at least two columns, levels increasing
from 0 to 1 and arrays of matching sizes; every failure is a :class:`WaveFileError`
(a :class:`~pft_fem.params.ParameterError`) naming the file.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io import save_npz
from ..params import ParameterError

__all__ = ["FORMATS", "VERSION", "WaveFile", "WaveFileError", "load_wave", "save_state",
           "save_wave"]

VERSION = 1
FORMATS = {"wave": "pft_fem.wave", "state": "pft_fem.state"}
_KIND_OF = {v: k for k, v in FORMATS.items()}
_NEEDS = ("speed", "h_bed", "grid", "t")


class WaveFileError(ParameterError):
    """A wave or state file that cannot be used (the message names the file)."""


@dataclass(frozen=True)
class WaveFile:
    """What a wave or state file holds (``None`` where the file holds no such entry)."""

    path: Path
    kind: str  # "wave" or "state"
    version: int
    rho: np.ndarray
    h: np.ndarray
    speed: float | None = None
    h_bed: float | None = None
    x_col: np.ndarray | None = None
    s_lev: np.ndarray | None = None
    t: float | None = None
    extra: dict | None = None  # further entries (a family point's continuation data)

    @property
    def grid(self):
        """``(x_col, s_lev)`` of the mesh the file was written on, or None."""
        return None if self.x_col is None else (self.x_col, self.s_lev)


def save_wave(path, wave, **extra) -> Path:
    """Write ``wave`` (a :class:`~pft_fem.travelling.wave.TravellingWave` or a dict of
    its :meth:`~pft_fem.travelling.wave.TravellingWave.arrays`) and ``extra`` entries
    to ``path``, whole (temporary file, then rename)."""
    arrays = dict(wave if isinstance(wave, dict) else wave.arrays())
    missing = {"rho", "h", "speed", "h_bed", "x_col", "s_lev"} - set(arrays)
    if missing:
        raise ValueError(f"save_wave: the wave lacks {sorted(missing)}")
    return save_npz(path, format=np.array(FORMATS["wave"]), version=np.array(VERSION),
                    **arrays, **extra)


def save_state(path, t, rho, h, **extra) -> Path:
    """Write an avalanche state (``final_state.npz``) to ``path``, whole."""
    return save_npz(path, format=np.array(FORMATS["state"]), version=np.array(VERSION),
                    t=np.array(float(t)), rho=rho, h=h, **extra)


def _read(path: Path) -> dict:
    if not path.is_file():
        raise WaveFileError(f"{path} does not exist or is not a file")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if magic != b"PK\x03\x04":  # every .npz is a zip archive
        raise WaveFileError(f"{path} is not an .npz file (a wave.npz or a final_state.npz "
                            "written by pft_fem)")
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError, TypeError) as e:
        raise WaveFileError(f"{path} is unreadable ({type(e).__name__}: {e}); it must be "
                            "a wave.npz or a final_state.npz written by pft_fem") from None


def _format(path: Path, z: dict) -> tuple[str, int]:
    """The file's kind and version (legacy files: by their arrays, version 0)."""
    if "format" not in z:
        return ("wave" if "speed" in z else "state"), 0
    fmt = str(z["format"])
    if fmt not in _KIND_OF:
        raise WaveFileError(f"{path} is a {fmt!r} file, not a wave or state file "
                            f"({', '.join(FORMATS.values())})")
    try:
        version = int(z["version"])
    except (KeyError, TypeError, ValueError):
        raise WaveFileError(f"{path} names its format {fmt!r} but no version") from None
    if version > VERSION:
        raise WaveFileError(f"{path} is a {fmt} file of version {version}; this pft_fem "
                            f"reads versions up to {VERSION} (a newer pft_fem wrote it)")
    return _KIND_OF[fmt], version


def _scalar(path, z, name):
    if name not in z:
        return None
    a = z[name]
    if a.shape != ():
        raise WaveFileError(f"{path}: {name} must be one number, not an array of shape "
                            f"{a.shape}")
    try:
        v = float(a)
    except (TypeError, ValueError):
        raise WaveFileError(f"{path}: {name} is not a number ({a!r})") from None
    if not math.isfinite(v):
        raise WaveFileError(f"{path}: {name} is {v}")
    return v


def _vector(path, z, name):
    if np.iscomplexobj(z[name]):
        raise WaveFileError(f"{path}: {name} holds complex numbers, not real ones")
    try:
        a = np.asarray(z[name], dtype=float)
    except (TypeError, ValueError):
        raise WaveFileError(f"{path}: {name} is not an array of numbers") from None
    if a.ndim != 1 or a.size == 0:
        raise WaveFileError(f"{path}: {name} must be a non-empty vector, not of shape "
                            f"{a.shape}")
    if not np.all(np.isfinite(a)):
        raise WaveFileError(f"{path}: {name} holds NaN or infinite values")
    return a


#: the order parameter's values a state may hold: 0 (fluid) to 1 (jammed), with the
#: overshoot solutions show (up to 1.22 on the weak branch of the mu0 = 0.5 family)
RHO_RANGE = (-0.5, 1.5)


def _check_contents(path, w: WaveFile):
    lo, hi = float(np.min(w.rho)), float(np.max(w.rho))
    if not (RHO_RANGE[0] < lo and hi < RHO_RANGE[1]):
        raise WaveFileError(f"{path}: rho runs from {lo:g} to {hi:g}, outside "
                            f"({RHO_RANGE[0]:g}, {RHO_RANGE[1]:g}): not an order parameter "
                            "(0 fluid, 1 jammed)")
    if np.any(w.h <= 0):
        raise WaveFileError(f"{path}: h must be positive in every column (its least value "
                            f"is {w.h.min():g})")
    if w.h_bed is not None and w.h_bed < 0:
        raise WaveFileError(f"{path}: h_bed = {w.h_bed:g} is negative")
    if w.speed is not None and w.kind == "wave" and abs(w.speed) > 1e6:
        raise WaveFileError(f"{path}: speed = {w.speed:g} is not a wave's speed")
    if w.x_col is None:
        if w.h.size < 2:
            raise WaveFileError(f"{path}: a state of {w.h.size} column; it needs at least 2")
        return
    x, s = w.x_col, w.s_lev
    if x.size < 2 or x.size != w.h.size:
        raise WaveFileError(f"{path}: {x.size} column positions for {w.h.size} columns "
                            "(at least 2, one per column)")
    if np.any(np.diff(x) <= 0):
        raise WaveFileError(f"{path}: x_col must increase from column to column")
    if s.size < 2 or abs(s[0]) > 1e-12 or abs(s[-1] - 1) > 1e-12 or np.any(np.diff(s) <= 0):
        raise WaveFileError(f"{path}: s_lev must increase from 0 to 1 (it runs "
                            f"{s.min():g}…{s.max():g} in {s.size} levels)")
    if w.rho.size != x.size * s.size:
        raise WaveFileError(f"{path}: {w.rho.size} values of rho for {x.size} columns × "
                            f"{s.size} levels")


def load_wave(path, need=(), kind: str | None = None) -> WaveFile:
    """The checked contents of a wave or state file.

    ``need``: entries the caller cannot do without, among ``"speed"``, ``"h_bed"``,
    ``"grid"`` (``x_col`` and ``s_lev``) and ``"t"``; ``kind``: ``"wave"`` or
    ``"state"`` to refuse a file of the other kind.  Raises :class:`WaveFileError`."""
    path = Path(path)
    bad = set(need) - set(_NEEDS)
    if bad:
        raise ValueError(f"load_wave: need must be among {_NEEDS}, not {sorted(bad)}")
    z = _read(path)
    found, version = _format(path, z)
    if kind is not None and found != kind:
        raise WaveFileError(f"{path} is a {found} file ({FORMATS[found]}); a {kind} file "
                            f"({FORMATS[kind]}) is needed here")
    for name in ("rho", "h"):
        if name not in z:
            raise WaveFileError(f"{path} holds no {name}; it must be a wave.npz or a "
                                "final_state.npz written by pft_fem")
    has_grid = "x_col" in z and "s_lev" in z
    w = WaveFile(path, found, version, _vector(path, z, "rho"), _vector(path, z, "h"),
                 _scalar(path, z, "speed"), _scalar(path, z, "h_bed"),
                 _vector(path, z, "x_col") if has_grid else None,
                 _vector(path, z, "s_lev") if has_grid else None, _scalar(path, z, "t"),
                 {k: v for k, v in z.items() if k not in _STANDARD})
    missing = [n for n in need if (w.grid if n == "grid" else getattr(w, n)) is None]
    if missing:
        what = {"grid": "x_col and s_lev", "speed": "speed", "h_bed": "h_bed", "t": "t"}
        hint = (": it must be a travelling_wave run's wave.npz"
                if {"speed", "h_bed"} & set(missing) else "")
        raise WaveFileError(f"{path} holds no {', '.join(what[n] for n in missing)}{hint}")
    _check_contents(path, w)
    return w


_STANDARD = {"format", "version", "rho", "h", "speed", "h_bed", "x_col", "s_lev", "t"}
