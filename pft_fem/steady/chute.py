r"""High-level steady chute-flow API: ``h_stop`` two ways, and flow rules.

.. code-block:: python

    from pft_fem import Material, h_stop, flow_rule
    h_stop(0.633)                                   # 5.7817... (Eq. 24)
    h_stop(0.633, method="continuation")            # the FEM fold, same to ~1e-12
    table = flow_rule([0.61, 0.7], [1.05, 1.5, 2.0]) # Fr, r, z_stat, ... vs h/h_stop
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from ..io import atomic_write
from ..params import Material, ParameterError, Scales, SoftGrainLaw, angle_from_slope, check_slope
from .problem import ChuteProblem, default_elements
from .profile import BRANCHES, SEED_XTOL, SteadyProfile, profiles_along, solve_on_branch
from .thresholds import NoFlowError, first_integral, h_stop_quadrature

__all__ = ["h_stop", "FlowRule", "flow_rule", "FLOW_RULE_COLUMNS"]

H_STOP_METHODS = ("quadrature", "continuation")


def h_stop(slope, material: Material | None = None, scales: Scales | None = None,
           method: str = "quadrature", degree: int = 2, n_elements: int = 400):
    r"""Minimum depth of a steady flow, :math:`h_{stop}(\delta)`, in grains.

    ``method="quadrature"``: the first-integral minimum of Eq. (24) (fast,
    accurate to ~1e-14 down to :math:`\delta_{stop}`); ``"continuation"``: the
    fold of the P1/P2 finite-element branch traced by pseudo-arclength
    continuation (:func:`~pft_fem.continuation.h_stop_continuation`).
    ``inf`` below :math:`\delta_{stop}`.  Accepts a scalar or an array of slopes.
    """
    if method == "quadrature":
        return h_stop_quadrature(slope, material, scales)
    if method != "continuation":
        raise ParameterError(f"unknown h_stop method {method!r}; valid methods: "
                         f"{', '.join(H_STOP_METHODS)}")
    from .continuation import h_stop_continuation

    s = np.asarray(slope, dtype=float)
    out = []
    for x in s.ravel():
        if not first_integral(x, material, scales).flows:
            out.append(math.inf)
        else:
            out.append(h_stop_continuation(x, material, scales, degree, n_elements).h)
    out = np.array(out).reshape(s.shape)
    return float(out) if out.ndim == 0 else out


FLOW_RULE_COLUMNS = (
    "slope", "angle_deg", "h_stop", "h", "h_over_h_stop", "froude", "velocity_ratio",
    "static_layer", "mean_velocity", "surface_velocity", "surface_value", "flux",
)


@dataclass
class FlowRule:
    """Table of steady-flow quantities along continuation paths.

    ``columns`` maps each name of :data:`FLOW_RULE_COLUMNS` to an array (one
    entry per profile); ``profiles`` keeps the :class:`SteadyProfile` objects.
    """

    columns: dict
    profiles: list = field(default_factory=list, repr=False)

    def __getitem__(self, name):
        return self.columns[name]

    def __len__(self):
        return len(self.columns["h"])

    def for_slope(self, slope):
        """Row mask of one slope."""
        return np.isclose(self.columns["slope"], slope, rtol=0, atol=1e-12)

    def to_csv(self, path):
        with atomic_write(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(FLOW_RULE_COLUMNS)
            for i in range(len(self)):
                w.writerow([f"{self.columns[c][i]:.12g}" for c in FLOW_RULE_COLUMNS])


def flow_rule(slopes, depths, material: Material | None = None, scales: Scales | None = None,
              relative: bool = True, degree: int = 2, n_elements: int | None = None,
              fluid_law: SoftGrainLaw | None = None, branch: str = "fluidized",
              keep_profiles: bool = True) -> FlowRule:
    r"""Flow rule: Fr, r, z_stat, U_f, V_s, surface value vs depth, per slope.

    For each slope the depths are visited in increasing order along one
    continuation path (each profile seeds the next, see
    :func:`~pft_fem.steady.profiles_along`).

    Parameters
    ----------
    slopes
        Chute slopes :math:`\tan\varphi`.
    depths
        Depths, as multiples of ``h_stop`` of each slope if ``relative``
        (values must be >= 1) or in grains otherwise.
    n_elements
        Elements per profile (default: :func:`~pft_fem.steady.default_elements`
        of the deepest profile of each slope).
    """
    material = material or Material()
    scales = scales or Scales()
    if branch not in BRANCHES:
        raise ParameterError(f"unknown branch {branch!r}; valid branches: {', '.join(BRANCHES)}")
    depths = np.sort(np.atleast_1d(np.asarray(depths, dtype=float)))
    if relative and np.any(depths < 1.0):
        raise ParameterError("relative depths h/h_stop must be >= 1")
    cols = {c: [] for c in FLOW_RULE_COLUMNS}
    profiles: list[SteadyProfile] = []
    for slope in np.atleast_1d(np.asarray(slopes, dtype=float)):
        slope = check_slope(slope)
        fi = first_integral(slope, material, scales)
        hs, _ = fi.fold()
        if not math.isfinite(hs):
            raise NoFlowError(f"slope {slope:g} is below delta_stop: no steady flow", hs)
        hh = depths * hs if relative else depths
        if np.any(hh < hs):
            raise NoFlowError(f"depths below h_stop = {hs:.8g} at slope {slope:g}", hs)
        n = n_elements or default_elements(float(hh[-1]), degree, scales.l_over_d)
        problem = ChuteProblem(slope, material, degree, n, scales, fluid_law)
        h0 = float(hh[0])
        rb, pr = fi.seed(h0, branch, SEED_XTOL)
        x0 = problem.dof_values_from(lambda s, pr=pr, h0=h0: pr(s * h0))
        first = solve_on_branch(problem, h0, x0, branch, rb, fi)
        path = [first] + list(profiles_along(problem, hh[1:], first, branch, fi))
        for p in path:
            row = p.summary()
            row.update(h_stop=hs, h_over_h_stop=p.h / hs, angle_deg=angle_from_slope(slope))
            for c in FLOW_RULE_COLUMNS:
                cols[c].append(row[c])
        if keep_profiles:
            profiles.extend(path)
    return FlowRule({c: np.asarray(v, dtype=float) for c, v in cols.items()}, profiles)
