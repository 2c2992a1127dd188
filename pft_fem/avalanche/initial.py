r"""Initial states: a jammed bed plus a localized bump of flowing material.

``h(x) = h_bed + H\,b((x - x_0)/w)`` with the bump shape ``b`` one of
:data:`BUMP_SHAPES`; every column deeper than ``h_stop`` (by a relative
margin) starts from the steady flowing profile of its depth on the stable
branch (the 1-D solver, continued through the sorted depths), the others
from the jammed state :math:`\rho = 1`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import ParameterError, Parameters, param
from ..steady.problem import ChuteProblem, default_elements
from ..steady.profile import SEED_XTOL, profiles_along, solve_on_branch
from ..steady.thresholds import first_integral
from .problem import AvalancheProblem, AvalancheState

__all__ = ["BUMP_SHAPES", "Bump", "bump_profile", "initial_state", "initial_rho",
           "column_profiles"]

# rho = "bump": columns flow where the bump adds more than this fraction of its height
BUMP_FLOWING = 0.01


def _gauss(xi):
    return np.exp(-(xi**2))


def _cosine(xi):
    return np.where(np.abs(xi) < 1, 0.5 * (1 + np.cos(np.pi * xi)), 0.0)


def _parabola(xi):
    return np.maximum(1 - xi**2, 0.0)


def _triangle(xi):
    return np.maximum(1 - np.abs(xi), 0.0)


def _sine(xi):
    """A periodic perturbation of wavelength ``width`` (seed of surface waves)."""
    return np.sin(2.0 * np.pi * xi)


BUMP_SHAPES = {"gaussian": _gauss, "cosine": _cosine, "parabola": _parabola,
               "triangle": _triangle, "sine": _sine}


@dataclass(frozen=True)
class Bump(Parameters):
    """The bump of flowing material on the bed (``[bump]`` of an avalanche case)."""

    shape: str = param("gaussian", choices=tuple(BUMP_SHAPES), doc="profile of the bump")
    height: float = param(6.0, 0.0, math.inf, high_open=True, doc="height (grains)")
    width: float = param(20.0, 0.0, math.inf, low_open=True, high_open=True,
                         doc="half width (grains)")
    center: float | None = param(None, -math.inf, math.inf, kind="float", none_ok=True,
                                 doc="position (default L/4)")


def bump_profile(x, L, h_bed, height, width, center, shape="gaussian", periodic=True):
    """Thickness of bed plus bump (periodic: distance taken modulo ``L``)."""
    if shape not in BUMP_SHAPES:
        raise ParameterError(f"unknown bump shape {shape!r}; valid shapes: "
                             f"{', '.join(BUMP_SHAPES)}")
    d = np.asarray(x) - center
    if periodic:
        d = (d + 0.5 * L) % L - 0.5 * L
    return h_bed + height * BUMP_SHAPES[shape](d / width)


def column_profiles(h_cols, s_lev, slope, material, scales, margin=1e-3, degree=2):
    """rho on the levels of each column: steady flowing profile where
    ``h > (1 + margin) h_stop``, jammed (1) elsewhere."""
    fi = first_integral(slope, material, scales)
    hs, _ = fi.fold()
    rho = np.ones((len(h_cols), len(s_lev)))
    flowing = np.nonzero(h_cols > (1 + margin) * hs)[0]
    if flowing.size == 0:
        return rho, hs
    depths, inverse = np.unique(h_cols[flowing], return_inverse=True)
    n = default_elements(float(depths[-1]), degree, scales.l_over_d)
    prob = ChuteProblem(slope, material, degree, n, scales)
    h0 = float(depths[0])
    rb, pr = fi.seed(h0, "fluidized", SEED_XTOL)
    first = solve_on_branch(prob, h0, prob.dof_values_from(lambda s: pr(s * h0)),
                           "fluidized", rb, fi)
    profs = [first] + list(profiles_along(prob, depths[1:], first, "fluidized", fi))
    values = np.array([p.rho_at(s_lev * p.h) for p in profs])
    rho[flowing] = values[inverse]
    return rho, hs


def initial_state(problem: AvalancheProblem, h_bed=None, height=5.0, width=20.0, center=None,
                  shape="gaussian", rho="profile", t0=0.0):
    """The bed-plus-bump state on ``problem``'s mesh.

    ``h_bed`` defaults to ``h_stop`` of the slope; ``center`` to ``L/4``;
    ``rho`` is ``"profile"`` (steady profiles of the local depth), ``"bump"`` (those
    profiles where the bump adds more than :data:`BUMP_FLOWING` of its height, the
    bed jammed: the same as ``"profile"`` on a bed at or below ``h_stop``, an
    erodible jammed bed on a thicker one) or ``"jammed"`` (rho = 1 everywhere).
    """
    ref = problem.ref
    fi = first_integral(problem.slope, problem.material, problem.scales)
    hs, _ = fi.fold()
    h_bed = hs if h_bed is None else float(h_bed)
    center = 0.25 * ref.L if center is None else float(center)
    h = bump_profile(ref.x_col, ref.L, h_bed, height, width, center, shape, ref.periodic)
    return AvalancheState(t0, initial_rho(problem, h, h_bed, height, rho).ravel(), h)


def initial_rho(problem, h, h_bed: float, height: float, rho: str = "profile"):
    """rho ``(ncol, nlev)`` on the columns of thickness ``h`` of ``problem``'s mesh (2-D
    or 3-D): the choice ``rho`` of :func:`initial_state`."""
    ref = problem.ref
    if rho in ("profile", "bump"):
        r, _ = column_profiles(h, ref.s_lev, problem.slope, problem.material, problem.scales)
        if rho == "bump":  # flowing only where the bump adds 1 % of its height to the bed
            r[h <= h_bed + BUMP_FLOWING * abs(height)] = 1.0
        return r
    if rho == "jammed":
        return np.ones((ref.ncol, ref.nlev))
    raise ParameterError(f"unknown initial rho {rho!r}; valid: 'profile', 'bump', 'jammed'")
