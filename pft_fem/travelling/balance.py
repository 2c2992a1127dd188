"""The mass balance of a travelling wave against the steady flux.

In the wave's frame the thickness equation (Eq. 31) gives the flux of every column
exactly, ``J = c (h - h_bed)``; divided by the flux ``J_s(h)`` of uniform steady flow of
the column's depth it says how fully the wave's body flows (1: as uniform flow of its
depth).  Used by the calibration's ``wave_balance.csv`` and by ``python
benchmarks/studies/joint_fit.py balance``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["steady_flux", "column_flux_fraction", "flux_balance"]

#: the depths at which :func:`flux_balance` solves the steady flow (at most)
_BALANCE_NODES = 32


def steady_flux(h, slope, material, scales):
    """The flux of uniform steady flow of each depth ``h`` (above h_stop)."""
    from scipy.interpolate import CubicSpline

    from ..steady.chute import flow_rule

    def flux(d):
        d = np.asarray(d, float)
        order = np.argsort(d, kind="stable")  # (flow_rule's rows: by depth)
        fr = flow_rule([slope], d[order], material, scales, relative=False,
                       keep_profiles=False)
        out = np.empty(len(d))
        cos = 1.0 / math.hypot(1.0, slope)
        out[order] = np.asarray(fr["froude"]) * np.sqrt(d[order] * cos) * d[order]
        return out

    h = np.asarray(h, float)
    lo, hi = float(h.min()), float(h.max())
    if len(h) <= _BALANCE_NODES + 2 or hi <= lo:
        return flux(h)
    n = _BALANCE_NODES
    nodes = 0.5 * (lo + hi) - 0.5 * (hi - lo) * np.cos(np.pi * (np.arange(n) + 0.5) / n)
    nodes = np.concatenate([[lo], nodes, [hi]])
    return CubicSpline(nodes, flux(nodes))(h)


def column_flux_fraction(h, x, speed, h_bed, slope, material, scales=None, threshold=0.1):
    """Column by column behind the front (``h = h_bed + threshold``), above h_stop and
    the bed: ``(h_stop, x_front, body, ratio, weights)`` with ``body`` the columns'
    indices, ``ratio = c (h - h_bed) / J_s(h)`` and ``weights`` their excess mass."""
    from ..avalanche.frame import front_position
    from ..steady.chute import h_stop as _h_stop

    h, x = np.asarray(h, float), np.asarray(x, float)
    hs = float(_h_stop(slope, material, scales))
    xf = front_position(x, h, h_bed, threshold)
    body = np.flatnonzero((h > max(hs * (1 + 1e-3), h_bed)) & (x <= xf))
    if not len(body):
        return hs, xf, body, np.empty(0), np.empty(0)
    ratio = speed * (h[body] - h_bed) / steady_flux(h[body], slope, material, scales)
    return hs, xf, body, ratio, (h[body] - h_bed) * np.gradient(x)[body]


def flux_balance(h, x, speed, h_bed, slope, material, scales=None, threshold=0.1):
    """The mass balance of a travelling wave against the steady flux: in the wave's
    frame Eq. 31 gives the flux ``J = c (h - h_bed)`` exactly; over the columns behind
    the front (``h = h_bed + threshold``) above ``h_stop`` and the bed, the ratio
    ``c (h - h_bed) / J_s(h)`` with ``J_s`` the flux of uniform steady flow of the
    column's depth.  ``{columns, flux_fraction (weighted by the excess mass of each
    column), flux_fraction_peak (at the highest column), _min, _max, h_stop}`` (as
    ``python benchmarks/studies/joint_fit.py balance`` prints them).  ``J_s`` is the steady
    solver's (:func:`~pft_fem.steady.chute.flow_rule`) at the columns' depths, or, for
    more than :data:`_BALANCE_NODES` columns, its cubic spline through that many
    Chebyshev depths spanning them (relative error below 1e-6 on the shipped waves)."""
    h = np.asarray(h, float)
    hs, _, body, ratio, wts = column_flux_fraction(h, x, speed, h_bed, slope, material,
                                                   scales, threshold)
    out = {"h_stop": hs, "columns": len(body)}
    if not len(body):
        return {**out, **dict.fromkeys(("flux_fraction", "flux_fraction_peak",
                                        "flux_fraction_min", "flux_fraction_max"), math.nan)}
    return {**out, "flux_fraction": float(np.average(ratio, weights=wts)),
            "flux_fraction_peak": float(ratio[np.argmax(h[body])]),
            "flux_fraction_min": float(ratio.min()), "flux_fraction_max": float(ratio.max())}
