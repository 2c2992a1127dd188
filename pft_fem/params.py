"""Parameters of the model and of its solvers: the one home of defaults and ranges.

Every parameter group is a frozen dataclass whose fields are declared with
:func:`param` (default, valid range or choices, documentation, and for the
material the bounds a calibration searches).  Construction validates every
field; an invalid value raises :class:`ParameterError` naming the field, the
value and the valid range.  The case-file schema (:mod:`pft_fem.app.cases`)
and the calibration bounds (:mod:`pft_fem.calibration`) are derived from
these declarations, so a default or a range is written exactly once.

Units: lengths are in grain diameters ``d``, times in ``sqrt(d/g)`` and
velocities in ``sqrt(g d)``.  The order-parameter length ``l`` and relaxation
time ``tau`` of Eq. (10) enter through :class:`Scales` (both default to one,
which is the paper's choice ``l = d``, ``tau = sqrt(d/g)``).
"""

from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

__all__ = [
    "ParameterError",
    "Spec",
    "param",
    "Parameters",
    "Material",
    "Scales",
    "SoftGrainLaw",
    "StepperOptions",
    "slope_from_angle",
    "angle_from_slope",
    "check_slope",
    "check_value",
    "check",
    "brief",
    "KINDS",
    "SCALAR_KINDS",
]

INF = math.inf


class ParameterError(ValueError):
    """A parameter outside its valid range (the message names it and the range)."""


#: kinds of value :func:`check` converts and validates (scalars)
SCALAR_KINDS = ("float", "int", "bool", "choice", "str")
#: every kind a :class:`Spec` may have: the scalars, and the kinds only case files have
#: (lists of numbers, ranges ``{start, stop, num}``, file paths, tables, anything),
#: converted by :mod:`pft_fem.app.schema`
KINDS = SCALAR_KINDS + ("floats", "range", "path", "table", "any")


@dataclass(frozen=True)
class Spec:
    """What a parameter may be: its kind, range or choices, and documentation.

    ``kind`` is one of :data:`KINDS` (``"float"``, ``"int"``, ``"bool"``,
    ``"choice"``, ``"str"``, and for case-file keys also ``"floats"``,
    ``"range"``, ``"path"``, ``"table"``, ``"any"``); ``fit`` is the interval a
    calibration searches (material parameters).  ``none_ok`` allows ``None``
    (meaning "derived from other parameters").  A case file's key is a Spec with a
    default (:class:`pft_fem.app.schema.Key`).
    """

    kind: str = "float"
    low: float = -INF
    high: float = INF
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    doc: str = ""
    fit: tuple | None = None
    none_ok: bool = False

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"unknown kind {self.kind!r} of a parameter; valid kinds: "
                             f"{', '.join(KINDS)}")

    @property
    def bounded(self) -> bool:
        """Whether the range excludes some real number."""
        return (math.isfinite(self.low) or math.isfinite(self.high) or self.low_open
                or self.high_open)

    def range_text(self) -> str:
        lb = "(" if self.low_open else "["
        hb = ")" if self.high_open else "]"
        return f"{lb}{self.low:g}, {self.high:g}{hb}"


def param(default: Any = MISSING, low: float = -INF, high: float = INF, *, low_open=False,
          high_open=False, doc="", kind: str | None = None, choices=(), fit=None,
          none_ok=False):
    """A dataclass field carrying its :class:`Spec` in the field's metadata.

    The kind is inferred from the default (bool, int, float, str; ``choices``
    make it a choice) unless given."""
    if kind is None:
        if choices:
            kind = "choice"
        elif isinstance(default, bool):
            kind = "bool"
        elif isinstance(default, int):
            kind = "int"
        elif isinstance(default, str):
            kind = "str"
        else:
            kind = "float"
    spec = Spec(kind, low, high, low_open, high_open, tuple(choices), doc, fit, none_ok)
    return field(default=default, metadata={"spec": spec})


def _is_real(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, (int, float)):
        return True
    try:
        import numpy as np

        return isinstance(value, np.generic) and np.isrealobj(value) and not isinstance(
            value, np.bool_)
    except ImportError:  # pragma: no cover
        return False


def brief(value, limit: int = 80) -> str:
    """``repr(value)``, shortened to ``limit`` characters (for error messages)."""
    r = repr(value)
    return r if len(r) <= limit else f"{r[: limit - 20]}... ({len(r)} characters)"


def _check_number(where: str, value, spec: Spec, error):
    k = spec.kind
    within = f" in {spec.range_text()}" if spec.bounded else ""
    if not _is_real(value):
        what = "an integer" if k == "int" else "a real number"
        raise error(f"{where} must be {what}{within}, got {brief(value)}")
    try:
        v = float(value)
    except OverflowError:
        valid = f"; valid range is {spec.range_text()}" if spec.bounded else ""
        raise error(f"{where} = {brief(value)} is out of range: too large for a "
                    f"floating-point number{valid}") from None
    if k == "int" and math.isfinite(v) and not v.is_integer():
        raise error(f"{where} must be an integer, got {brief(value)}")
    if not math.isfinite(v):
        raise error(f"{where} = {brief(value)} is not a finite number"
                    + (f"; valid range is {spec.range_text()}" if spec.bounded else ""))
    below = v < spec.low or (spec.low_open and v == spec.low)
    above = v > spec.high or (spec.high_open and v == spec.high)
    if below or above:
        raise error(f"{where} = {brief(value)} is out of range: valid range is "
                    f"{spec.range_text()}")
    if k == "int":
        return int(value) if isinstance(value, int) else int(v)
    return v


def check(where: str, value, spec: Spec, error=ParameterError):
    """The one check of a scalar value against its :class:`Spec`: ``value``
    converted to its kind, or ``error`` (:class:`ParameterError` unless given)
    whose message names ``where`` and the valid range or values.  Used by the
    parameter dataclasses and by the case files' schema alike."""
    if value is None and spec.none_ok:
        return None
    k = spec.kind
    if k in ("float", "int"):
        return _check_number(where, value, spec, error)
    if k == "bool":
        if not isinstance(value, bool):
            raise error(f"{where} must be true or false, got {brief(value)}")
        return value
    if k == "choice":
        if value not in spec.choices:
            raise error(f"{where} = {brief(value)} is not valid; valid values: "
                        f"{', '.join(map(repr, spec.choices))}")
        return value
    if k == "str":
        if not isinstance(value, str):
            raise error(f"{where} must be a string, got {brief(value)}")
        return value
    raise ValueError(f"{where}: kind {k!r} is not a scalar kind ({', '.join(SCALAR_KINDS)})")


def check_value(owner: str, name: str, value, spec: Spec):
    """Return ``value`` converted to its kind, or raise :class:`ParameterError`
    naming ``owner.name`` (:func:`check`)."""
    return check(f"{owner}.{name}" if owner else name, value, spec)


class Parameters:
    """Mixin of the parameter dataclasses: validation, ``replace``, ``as_dict``."""

    def __post_init__(self):
        name = type(self).__name__
        for f in fields(self):
            spec = f.metadata.get("spec")
            if spec is not None:
                object.__setattr__(self, f.name, check_value(name, f.name,
                                                             getattr(self, f.name), spec))
        self._check_consistency()

    def _check_consistency(self):
        """Relations between fields (overridden where there are any)."""

    @classmethod
    def specs(cls) -> dict:
        """``{name: (Spec, default)}`` of every declared field, in order."""
        return {f.name: (f.metadata["spec"], f.default) for f in fields(cls)
                if "spec" in f.metadata}

    def replace(self, **changes):
        """A copy with some fields changed (validated)."""
        data = self.as_dict()
        unknown = set(changes) - set(data)
        if unknown:
            raise ParameterError(f"{type(self).__name__} has no field(s) {sorted(unknown)}; "
                                 f"valid fields: {sorted(data)}")
        data.update(changes)
        return type(self)(**data)

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


#: the parameters each family of the stress partition q(rho) uses
#: (:class:`~pft_fem.laws.MixingFunction`)
MIXING_PARAMETERS = {"power": ("u",), "logistic": ("mixing_width", "mixing_center"),
                     "two_exponent": ("u", "mixing_a")}
MIXING_ALL = ("u", "mixing_width", "mixing_center", "mixing_a")


@dataclass(frozen=True)
class Material(Parameters):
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
        (Eq. 9), > 0 (also of the ``two_exponent`` mixing).
    mu0
        Fluid friction coefficient of Eqs. (16) and (26), > 0.
    mixing
        The family of :math:`q(\rho)` (:class:`~pft_fem.laws.MixingFunction`):
        ``"power"`` (the paper's, default), ``"logistic"`` or ``"two_exponent"``.
    mixing_width, mixing_center
        The logistic :math:`q`'s width :math:`w` and centre :math:`\rho_m`.
    mixing_a
        The two-exponent :math:`q = (1-\rho^a)^u`'s :math:`a`.
    """

    rho_star: float = param(0.6, 0.0, 1.0, low_open=True, high_open=True,
                            doc="scale of the roots of f", fit=(0.05, 0.95))
    A: float = param(5.5, 0.0, INF, low_open=True, high_open=True, doc="stiffness of zeta",
                     fit=(0.1, 100.0))
    delta0: float = param(0.6, 0.0, INF, high_open=True, doc="slope where zeta = 0",
                          fit=(0.0, 2.0))
    u: float = param(2.7, 0.0, INF, low_open=True, high_open=True,
                     doc="exponent u of q(rho): (1 - rho)^u (power), (1 - rho^a)^u "
                         "(two_exponent)", fit=(0.02, 10.0))
    mu0: float = param(2.0, 0.0, INF, low_open=True, high_open=True,
                       doc="fluid friction coefficient", fit=(0.01, 50.0))
    mixing: str = param("power", choices=tuple(MIXING_PARAMETERS),
                        doc="q(rho): power (1 - rho)^u (the paper's), logistic (a step of "
                            "width mixing_width at mixing_center) or two_exponent "
                            "(1 - rho^mixing_a)^u")
    mixing_width: float = param(0.1, 0.0, INF, low_open=True, high_open=True,
                                doc="logistic q: width of the step in rho",
                                fit=(0.005, 5.0))
    mixing_center: float = param(0.5, 0.0, 1.0, low_open=True, high_open=True,
                                 doc="logistic q: rho where q falls through its middle",
                                 fit=(0.02, 0.98))
    mixing_a: float = param(1.0, 0.0, INF, low_open=True, high_open=True,
                            doc="two_exponent q: the exponent a of rho", fit=(0.05, 20.0))


    def unused(self) -> tuple:
        """The parameters of the mixing families (:data:`MIXING_PARAMETERS`) that this
        material's ``mixing`` does not use."""
        return tuple(k for k in MIXING_ALL if k not in MIXING_PARAMETERS[self.mixing])

    def numbers(self) -> dict:
        """The numeric constants the material's laws use: :meth:`as_dict` without the
        ``mixing`` choice and without the parameters its mixing family does not use."""
        unused = self.unused()
        return {k: v for k, v in self.as_dict().items()
                if k != "mixing" and k not in unused}


@dataclass(frozen=True)
class Scales(Parameters):
    r"""Scales of the order-parameter equation (Eq. 10) relative to the grain.

    ``l_over_d``
        Order-parameter length over grain diameter, :math:`l/d` (in [1e-3, 1e3]).  With
        lengths in grains the steady equation reads
        :math:`(l/d)^2 \rho'' = (\rho - 1) f`, so every length of the steady
        problem (``h_stop``, ``h_start``, ``z_stat``) scales with ``l/d`` and
        the Froude number with ``l/d`` as well.
    tau
        Relaxation time over the flow time, :math:`\tau\sqrt{g/d}` (> 0).  It
        multiplies :math:`\partial_t\rho + v\cdot\nabla\rho` in Eq. (29) and does
        not enter steady problems.
    """

    l_over_d: float = param(1.0, 1e-3, 1e3,
                            doc="order-parameter length over grain diameter (every length "
                                "of the profiles scales with it; the range keeps them "
                                "within 1000 times a grain either way)", fit=(0.1, 10.0))
    tau: float = param(1.0, 0.0, 1e6, low_open=True, doc="relaxation time tau * sqrt(g/d)",
                       fit=(0.01, 100.0))


@dataclass(frozen=True)
class SoftGrainLaw(Parameters):
    r"""Soft-grain fluid law, Eq. (19), replacing Eq. (26) in the velocity.

    .. math:: \mu_f / I = \mu_0 + (\alpha/S - \mu_0)\, e^{-\beta I / S},
              \qquad S = \sqrt{\xi p}

    with :math:`\mu_f = \sigma^f_{xz}/p` and :math:`I = \dot\gamma/\sqrt{p}`.
    ``mu0`` is taken from the :class:`Material`.  Defaults :math:`\alpha=1.05`,
    :math:`\beta = 2.25` are the fit of Fig. 4; ``xi`` is the inverse grain
    stiffness :math:`1/k_n` in units of :math:`d/(m g)`.
    """

    alpha: float = param(1.05, 0.0, INF, low_open=True, high_open=True,
                         doc="low-rate coefficient of Eq. 19", fit=(0.01, 100.0))
    beta: float = param(2.25, 0.0, INF, low_open=True, high_open=True,
                        doc="crossover coefficient of Eq. 19", fit=(0.01, 100.0))
    xi: float = param(1e-4, 0.0, INF, low_open=True, high_open=True,
                      doc="inverse grain stiffness 1/k_n", fit=(1e-9, 1e-1))


SCHEME_NAMES = ("bdf2", "backward_euler")
NEWTON_STARTS = ("auto", "extrapolation", "travelling")


@dataclass(frozen=True)
class StepperOptions(Parameters):
    """Options of the avalanche time stepper (:class:`~pft_fem.avalanche.stepper.TimeStepper`).

    These are the defaults of the ``[time]`` section of an avalanche case and
    of the Python API alike (see ``docs/numerics.md``, *Time stepping and the coupled Newton
    solve*)."""

    scheme: str = param("bdf2", choices=SCHEME_NAMES, doc="time scheme")
    dt: float = param(0.05, 0.0, INF, low_open=True, high_open=True, doc="first step")
    adaptive: bool = param(True, doc="error control of the step (false: fixed steps)")
    rtol: float = param(1e-2, 0.0, 1.0, low_open=True, doc="relative error tolerance")
    atol: float = param(1e-2, 0.0, INF, low_open=True, high_open=True,
                        doc="absolute error tolerance")
    error_norm: str = param("rms", choices=("rms", "max"), doc="norm of the error estimate")
    dt_min: float = param(1e-5, 0.0, INF, low_open=True, high_open=True,
                          doc="smallest step before the run stops")
    dt_max: float = param(5.0, 0.0, INF, low_open=True, high_open=True, doc="largest step")
    newton_tol: float = param(1e-4, 0.0, 1.0, low_open=True, high_open=True,
                              doc="max-norm Newton update at convergence (rho, relative h)")
    newton_max: int = param(15, 2, 1000, doc="Newton iterations per step attempt")
    jacobian_age: int = param(25, 1, 10**6, doc="steps a factorization is kept at most")
    anderson: int = param(5, 0, 50, doc="Anderson acceleration depth of Newton (0: off)")
    newton_start: str = param("auto", choices=NEWTON_STARTS,
                              doc="Newton's first iterate: auto = the better of extrapolation "
                                  "and the translated state")
    front_cfl: float = param(2.0, 0.0, INF, high_open=True,
                             doc="max column spacings the measured translation moves per step "
                                 "(0: off)")
    translate_lu: bool = param(True, doc="apply a kept factorization in the wave's frame")
    refresh_contraction: float = param(0.3, 0.0, 1.0, low_open=True, high_open=True,
                                       doc="Newton contraction above which the LU is refreshed")
    h_min: float = param(1e-3, 0.0, INF, low_open=True, high_open=True,
                         doc="thinnest column before the run stops (collapsing mesh)")
    max_undershoot: float = param(0.4, 0.0, INF, high_open=True,
                                  doc="open domain: largest fall of h below the bed ahead of "
                                      "the front before the run stops, the front not "
                                      "resolved (grains; 0: off)")

    def _check_consistency(self):
        if self.dt_min > self.dt:
            raise ParameterError(f"StepperOptions.dt_min = {self.dt_min:g} exceeds "
                                 f"dt = {self.dt:g}: need dt_min <= dt")
        if self.dt_min > self.dt_max:
            raise ParameterError(f"StepperOptions.dt_min = {self.dt_min:g} exceeds "
                                 f"dt_max = {self.dt_max:g}: need dt_min <= dt_max")


def check_slope(slope) -> float:
    """Validate a chute slope ``tan(phi)`` and return it as a float."""
    return check_value("chute", "slope", slope, Spec("float", 0.0, INF, True, True))


def slope_from_angle(angle_deg):
    """Chute slope ``tan(phi)`` from an inclination angle in degrees, 0 < phi < 90."""
    import numpy as np

    a = np.asarray(angle_deg, dtype=float)
    if np.any(~np.isfinite(a)) or np.any(a <= 0) or np.any(a >= 90):
        raise ParameterError(f"angle = {angle_deg!r} degrees is out of range: valid range is "
                             "(0, 90)")
    out = np.tan(np.radians(a))
    return float(out) if out.ndim == 0 else out


def angle_from_slope(slope):
    """Inclination angle in degrees from a chute slope ``tan(phi)``."""
    import numpy as np

    out = np.degrees(np.arctan(np.asarray(slope, dtype=float)))
    return float(out) if out.ndim == 0 else out
