"""Parameters of the model: material constants, scales and the fluid law.

All three are frozen dataclasses validated on construction; an invalid value
raises :class:`ValueError` naming the field, the value and the valid range.

Units: lengths are in grain diameters ``d``, times in ``sqrt(d/g)`` and
velocities in ``sqrt(g d)``.  The order-parameter length ``l`` and relaxation
time ``tau`` of Eq. (10) enter through :class:`Scales` (both default to one,
which is the paper's choice ``l = d``, ``tau = sqrt(d/g)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

__all__ = [
    "Material",
    "Scales",
    "SoftGrainLaw",
    "slope_from_angle",
    "angle_from_slope",
    "check_slope",
]


def _check_real(owner: str, name: str, value, low: float, high: float,
                low_open: bool = True, high_open: bool = True) -> float:
    """Return ``value`` as a float, or raise ``ValueError`` naming its valid range."""
    lo_br = "(" if low_open else "["
    hi_br = ")" if high_open else "]"
    rng = f"{lo_br}{low:g}, {high:g}{hi_br}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        try:
            import numpy as np

            if isinstance(value, np.generic) and np.isrealobj(value):
                value = float(value)
            else:
                raise TypeError
        except TypeError:
            raise ValueError(
                f"{owner}.{name} must be a real number in {rng}, got {value!r}"
            ) from None
    v = float(value)
    below = v < low or (low_open and v == low)
    above = v > high or (high_open and v == high)
    if not math.isfinite(v) or below or above:
        raise ValueError(f"{owner}.{name} = {value!r} is out of range: valid range is {rng}")
    return v


@dataclass(frozen=True)
class Material:
    r"""Material constants of the partial fluidization theory.

    Defaults are the paper's sand on velvet (Fig. 6, Sec. III.E and IV):
    :math:`\rho_* = 0.6`, :math:`A = 5.5`, :math:`\delta_0 = 0.6`,
    :math:`u = 2.7`, :math:`\mu_0 = 2`.

    Attributes
    ----------
    rho_star
        Scale of the roots of the transition function ``f`` (Eq. 20), in (0, 1).
    A
        Stiffness of :math:`\zeta = A(\delta^2 - \delta_0^2)`, > 0.
    delta0
        Slope (tan of the angle) at which :math:`\zeta = 0`, >= 0.  This is the
        *material* :math:`\delta_0` of Sec. III.D, not the chute slope of Sec. V.
    u
        Exponent of the stress-partition function :math:`q(\rho) = (1-\rho)^u`
        (Eq. 9), > 0.
    mu0
        Fluid friction coefficient of Eqs. (16) and (26), > 0.
    """

    rho_star: float = 0.6
    A: float = 5.5
    delta0: float = 0.6
    u: float = 2.7
    mu0: float = 2.0

    _ranges = {
        "rho_star": (0.0, 1.0, True, True),
        "A": (0.0, math.inf, True, True),
        "delta0": (0.0, math.inf, False, True),
        "u": (0.0, math.inf, True, True),
        "mu0": (0.0, math.inf, True, True),
    }

    def __post_init__(self):
        for f in fields(self):
            lo, hi, lo_open, hi_open = self._ranges[f.name]
            v = _check_real("Material", f.name, getattr(self, f.name), lo, hi, lo_open, hi_open)
            object.__setattr__(self, f.name, v)

    def replace(self, **changes) -> Material:
        """Return a copy with some fields changed (validated)."""
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        unknown = set(changes) - set(data)
        if unknown:
            raise ValueError(
                f"Material has no field(s) {sorted(unknown)}; valid fields: {sorted(data)}"
            )
        data.update(changes)
        return Material(**data)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True)
class Scales:
    r"""Scales of the order-parameter equation (Eq. 10) relative to the grain.

    ``l_over_d``
        Order-parameter length over grain diameter, :math:`l/d` (> 0).  With
        lengths in grains the steady equation reads
        :math:`(l/d)^2 \rho'' = (\rho - 1) f`, so every length of the steady
        problem (``h_stop``, ``h_start``, ``z_stat``) scales with ``l/d`` and
        the Froude number with ``l/d`` as well.
    tau
        Relaxation time over the flow time, :math:`\tau\sqrt{g/d}` (> 0).  It
        multiplies :math:`\partial_t\rho + v\cdot\nabla\rho` in Eq. (29) and does
        not enter steady problems.
    """

    l_over_d: float = 1.0
    tau: float = 1.0

    def __post_init__(self):
        for name in ("l_over_d", "tau"):
            v = _check_real("Scales", name, getattr(self, name), 0.0, math.inf)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class SoftGrainLaw:
    r"""Soft-grain fluid law, Eq. (19), replacing Eq. (26) in the velocity.

    .. math:: \mu_f / I = \mu_0 + (\alpha/S - \mu_0)\, e^{-\beta I / S},
              \qquad S = \sqrt{\xi p}

    with :math:`\mu_f = \sigma^f_{xz}/p` and :math:`I = \dot\gamma/\sqrt{p}`.
    ``mu0`` is taken from the :class:`Material`.  Defaults :math:`\alpha=1.05`,
    :math:`\beta = 2.25` are the fit of Fig. 4; ``xi`` is the inverse grain
    stiffness :math:`1/k_n` in units of :math:`d/(m g)`.
    """

    alpha: float = 1.05
    beta: float = 2.25
    xi: float = 1e-4

    def __post_init__(self):
        for name in ("alpha", "beta", "xi"):
            v = _check_real("SoftGrainLaw", name, getattr(self, name), 0.0, math.inf)
            object.__setattr__(self, name, v)


def check_slope(slope) -> float:
    """Validate a chute slope ``tan(phi)`` and return it as a float."""
    return _check_real("chute", "slope", slope, 0.0, math.inf)


def slope_from_angle(angle_deg):
    """Chute slope ``tan(phi)`` from an inclination angle in degrees, 0 < phi < 90."""
    import numpy as np

    a = np.asarray(angle_deg, dtype=float)
    if np.any(~np.isfinite(a)) or np.any(a <= 0) or np.any(a >= 90):
        raise ValueError(f"angle = {angle_deg!r} degrees is out of range: valid range is (0, 90)")
    out = np.tan(np.radians(a))
    return float(out) if out.ndim == 0 else out


def angle_from_slope(slope):
    """Inclination angle in degrees from a chute slope ``tan(phi)``."""
    import numpy as np

    out = np.degrees(np.arctan(np.asarray(slope, dtype=float)))
    return float(out) if out.ndim == 0 else out
