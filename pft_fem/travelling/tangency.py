r"""The speed a bed selects through the steady flux: the tangency speed.

In the wave's frame the thickness equation gives :math:`J = c\,(h - h_{bed})` at
every :math:`\xi`.  Where the body of a long wave is nearly uniform flow,
:math:`J \approx J_s(h)`, the flux of steady uniform flow of depth ``h`` (the 1-D
solver, :func:`~pft_fem.steady.steady_profile`), and a smooth body passing down
towards the bed can cross the line :math:`c\,(h - h_{bed})` only where it touches the
curve :math:`J_s(h)`: :math:`c^* = J_s'(h^*)`, :math:`J_s(h^*) = c^* (h^* - h_{bed})`
(the critical point of a depth-averaged erosion--deposition wave).  :math:`c^*` is the
secant slope :math:`J_s(h) / (h - h_{bed})` at its interior local minimum above
:math:`\max(h_{bed}, h_{stop})`: not the global one (below :math:`h_{stop}` the
secant is smallest at the square-root fold of :math:`J_s` at :math:`h_{stop}` itself;
above it the secant has a pole at :math:`h_{bed}`).

:func:`tangency` gives :math:`(c^*, h^*)`; the ``travelling_wave`` kind writes them
beside each wave's speed (``tangency_speed``, ``tangency_h`` in ``summary.csv`` and
``family.csv``).  ``python benchmarks/studies/travelling_wave.py tangency`` prints the same
for a ``family.csv``.
"""

from __future__ import annotations

import math

import numpy as np

from ..nonlinear import ConvergenceError
from ..params import Material, ParameterError, Scales

__all__ = ["tangency"]

#: the grids of the search, the finer one only if the first finds no minimum:
#: ``lo + (top * h_stop - lo) * logspace(-4, 0, n)`` with ``lo = max(h_bed, h_stop)``
#: (the flux has a square-root fold at h_stop: a log grid; 200 points find the shallow
#: minima of mu0 = 0.5 above 38 deg, 2e-6 deep, that 60 miss; 10 ms a steady solve)
GRIDS = (60, 200)
TOP = 3.0


def tangency(slope: float, h_bed: float, material: Material | None = None,
             scales: Scales | None = None, top: float = TOP, grids=GRIDS):
    """``(c*, h*)``: the secant slope ``J_s(h) / (h - h_bed)`` of the steady flux at its
    first interior local minimum above ``max(h_bed, h_stop)`` (up to ``top`` h_stop)
    on the first of ``grids`` that shows one, and the depth there; ``(nan, nan)`` if
    none does."""
    from scipy.optimize import minimize_scalar

    from ..steady import NoFlowError, h_stop, steady_profile

    material, scales = material or Material(), scales or Scales()
    hs = float(h_stop(slope, material, scales))
    if not (math.isfinite(hs) and math.isfinite(h_bed) and h_bed > 0):
        return math.nan, math.nan

    def secant(h):
        try:
            return steady_profile(float(h), slope, material, scales=scales).flux / (h - h_bed)
        except (NoFlowError, ConvergenceError, ParameterError):
            return math.nan

    lo = max(h_bed, hs)
    if not top * hs > lo:
        return math.nan, math.nan
    for n in grids:
        hh = lo + (top * hs - lo) * np.logspace(-4, 0, n)
        q = np.array([secant(h) for h in hh])
        for i in range(1, n - 1):
            if np.isfinite(q[i - 1: i + 2]).all() and q[i] < q[i - 1] and q[i] <= q[i + 1]:
                best = minimize_scalar(secant, bounds=(hh[i - 1], hh[i + 1]),
                                       method="bounded", options={"xatol": 1e-7})
                if math.isfinite(best.fun):
                    return float(best.fun), float(best.x)
    return math.nan, math.nan
