"""The slopes at which steady flowing profiles exist, for clear case errors.

Steady flowing profiles exist for :math:`\\delta_{stop} < \\delta < \\delta_{max}`:
below :math:`\\delta_{stop}` (Eq. 25) nothing flows; at :math:`\\delta_{max}` the
fold of the flowing branch reaches the jammed state (``h_stop = h_start``,
surface value 1) and above it the branch is gone.  :func:`check_flowing_slope`
names the slope, the key it came from and this range instead of letting a solver
fail deep inside with a message about surface values.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from ..params import Material, ParameterError, Scales, angle_from_slope
from ..steady.thresholds import NoFlowError, delta_stop, first_integral

__all__ = ["flowing_range", "check_flowing_slope", "flows_at"]


def flows_at(slope: float, m: Material, sc: Scales | None = None) -> bool:
    """Whether a steady flowing profile exists at ``slope`` (fold below the jammed state)."""
    if not math.isfinite(slope) or slope <= delta_stop(m):
        return False
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            hs, rb = first_integral(slope, m, sc).fold()
        except (ParameterError, ValueError, ArithmeticError):
            return False
    return math.isfinite(hs) and math.isfinite(rb) and rb < 1.0


def flowing_range(m: Material, sc: Scales | None = None) -> tuple[float, float]:
    """``(delta_stop, delta_max)`` of ``m`` (``delta_max`` to about 1e-6 relative)."""
    lo = delta_stop(m)
    hi = lo * 1.5 + 1e-3
    while flows_at(hi, m, sc) and hi < 1e6:
        lo, hi = hi, hi * 2
    if not flows_at(lo, m, sc):  # the first step: bracket from just above delta_stop
        probe = delta_stop(m) * (1 + 1e-9) + 1e-12
        if not flows_at(probe, m, sc):
            return delta_stop(m), delta_stop(m)
        lo = probe
    for _ in range(60):
        if hi - lo <= 1e-7 * hi:
            break
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if flows_at(mid, m, sc) else (lo, mid)
    return delta_stop(m), lo


def check_flowing_slope(case, where: str, slope: float, m: Material | None = None):
    """Raise a :class:`~pft_fem.steady.thresholds.NoFlowError` naming ``where`` (e.g.
    ``[steady] slope``) unless a steady flowing profile exists at ``slope`` (a sweep
    records such a point as failed and goes on)."""
    m = m or case.material()
    sc = case.scales()
    if flows_at(slope, m, sc):
        return
    ds, dmax = flowing_range(m, sc)
    deg = f" ({angle_from_slope(slope):.4g} deg)" if math.isfinite(slope) else ""
    rng = (f"steady flowing profiles exist for slopes between delta_stop = {ds:.6g} "
           f"({angle_from_slope(ds):.4g} deg) and {dmax:.6g} ({angle_from_slope(dmax):.4g} deg)"
           if dmax > ds else f"no slope has steady flowing profiles with this material "
           f"(delta_stop = {ds:.6g})")
    side = ("below delta_stop: nothing flows" if slope <= ds else
            "above the steepest slope of steady flow: the flowing branch ends on the jammed "
            "state there")
    raise NoFlowError(f"{case.path}: {where} = {slope:g}{deg} is {side}; {rng}",
                      math.inf if slope <= ds else math.nan)
