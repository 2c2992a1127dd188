r"""Constitutive laws of the partial fluidization theory.

Pure, vectorised functions of numpy arrays.  ``delta`` is the local slope
(shear over normal stress); ``m`` a :class:`~pft_fem.material.Material`.

Transition function, Eq. (20), with :math:`\zeta = A(\delta^2 - \delta_0^2)`:

.. math::
    f(\rho,\delta) = \begin{cases}
        \rho^2 - 2\rho\rho_* + \rho_*^2(1-\zeta), & \zeta < 1,\\
        \rho^2 - \rho\rho_*(1+\sqrt\zeta),        & \zeta \ge 1.
    \end{cases}

Both cases are written as :math:`f = \rho^2 - p\rho + c` with
:math:`p = 2\rho_*`, :math:`c = \rho_*^2(1-\zeta)` for :math:`\zeta<1` and
:math:`p = \rho_*(1+\sqrt\zeta)`, :math:`c = 0` for :math:`\zeta\ge 1`;
``f`` and :math:`\partial f/\partial\rho` are continuous at :math:`\zeta = 1`
but :math:`\partial f/\partial\delta` is not.

Free energy :math:`F(\rho) = \int_1^\rho (s-1) f(s)\,ds` (so ``F(1) = 0``) and
the reaction term of Eqs. (10), (21), (29) is :math:`F'(\rho) = (\rho-1)f`.
"""

from __future__ import annotations

import functools
import math
import numbers

import numpy as np

from .params import Material, SoftGrainLaw

__all__ = [
    "zeta",
    "f_coefficients",
    "transition_f",
    "transition_df",
    "transition_ddelta",
    "roots",
    "free_energy",
    "reaction",
    "reaction_derivative",
    "MixingFunction",
    "MIXING_FUNCTIONS",
    "stress_partition",
    "stress_partition_derivative",
    "mu_local",
    "soft_grain_friction",
    "soft_grain_inertial_number",
    "soft_grain_branch_margin",
]


def zeta(delta, m: Material):
    r""":math:`\zeta = A(\delta^2 - \delta_0^2)` (Sec. III.D)."""
    d = np.asarray(delta, dtype=float)
    return m.A * (d * d - m.delta0 * m.delta0)


def f_coefficients(delta, m: Material):
    r"""Coefficients ``(p, c)`` of :math:`f = \rho^2 - p\rho + c` (Eq. 20)."""
    z = zeta(delta, m)
    rs = m.rho_star
    high = z >= 1.0
    sq = np.sqrt(np.where(high, z, 1.0))
    p = np.where(high, rs * (1.0 + sq), 2.0 * rs)
    c = np.where(high, 0.0, rs * rs * (1.0 - z))
    return p, c


def transition_f(rho, delta, m: Material):
    """Transition function ``f(rho, delta)`` of Eq. (20)."""
    p, c = f_coefficients(delta, m)
    r = np.asarray(rho, dtype=float)
    return r * r - p * r + c


def transition_ddelta(rho, delta, m: Material):
    r""":math:`\partial f/\partial\delta` of Eq. (20), one-sided (from above) at
    :math:`\zeta = 1`, where it jumps."""
    d = np.asarray(delta, dtype=float)
    z = zeta(d, m)
    dz = 2.0 * m.A * d
    rs = m.rho_star
    high = z >= 1.0
    sq = np.sqrt(np.where(high, z, 1.0))
    r = np.asarray(rho, dtype=float)
    return np.where(high, -r * rs * dz / (2.0 * sq), -rs * rs * dz)


def transition_df(rho, delta, m: Material):
    r""":math:`\partial f/\partial\rho` of Eq. (20)."""
    p, _ = f_coefficients(delta, m)
    return 2.0 * np.asarray(rho, dtype=float) - p


def roots(delta, m: Material):
    r"""Roots :math:`(\rho_1, \rho_2)` of ``f`` (Sec. III.D).

    :math:`\rho_{1,2} = \rho_*(1\mp\sqrt\zeta)` for :math:`0\le\zeta<1`,
    :math:`\rho_1 = 0`, :math:`\rho_2 = \rho_*(1+\sqrt\zeta)` for
    :math:`\zeta \ge 1`, and NaN where :math:`\zeta < 0` (no real roots).
    """
    z = zeta(delta, m)
    rs = m.rho_star
    sq = np.sqrt(np.where(z >= 0, z, np.nan))
    r1 = np.where(z >= 1.0, 0.0, rs * (1.0 - sq))
    r2 = rs * (1.0 + sq)
    if np.ndim(r1) == 0:
        return float(r1), float(r2)
    return r1, r2


def free_energy(rho, delta, m: Material):
    r"""Free energy :math:`F(\rho) = \int_1^\rho (s-1) f(s,\delta)\,ds`.

    Evaluated as a polynomial in :math:`y = \rho - 1`,
    :math:`F = y^4/4 + B y^3/3 + C y^2/2` with :math:`B = \partial_\rho f(1)`,
    :math:`C = f(1)`, which keeps full relative precision near ``rho = 1``.
    """
    p, c = f_coefficients(delta, m)
    B = 2.0 - p
    C = 1.0 - p + c
    y = np.asarray(rho, dtype=float) - 1.0
    return y * y * (y * y / 4.0 + B * y / 3.0 + C / 2.0)


def reaction(rho, delta, m: Material):
    r"""Reaction term :math:`F'(\rho) = (\rho - 1) f(\rho,\delta)`."""
    r = np.asarray(rho, dtype=float)
    return (r - 1.0) * transition_f(r, delta, m)


def reaction_derivative(rho, delta, m: Material):
    r""":math:`\partial_\rho[(\rho-1)f] = f + (\rho-1)\,\partial_\rho f`."""
    p, c = f_coefficients(delta, m)
    r = np.asarray(rho, dtype=float)
    return r * r - p * r + c + (r - 1.0) * (2.0 * r - p)


def _log_cosh(z):
    """log cosh z without overflow."""
    z = np.abs(z)
    return z + np.log1p(np.exp(-2.0 * z)) - math.log(2.0)


def _log_sinh(z):
    """log sinh z for z > 0 without overflow (``-inf`` at 0)."""
    with np.errstate(divide="ignore"):
        return z + np.log(-np.expm1(-2.0 * z)) - math.log(2.0)


class MixingFunction:
    r"""The stress-partition function :math:`q(\rho)` of Eq. (9) of one material: the
    share of the shear stress carried by the fluid part, 1 in the fluid
    (:math:`\rho = 0`), 0 in the solid (:math:`\rho = 1`), decreasing between.  The
    paper calls its choice the crucial open issue (end of Sec. IV); three families:

    ``power`` (the paper's)
        :math:`q = (1-\rho)^u`.
    ``logistic`` (a sharp mixing of width :math:`w` at :math:`\rho_m`)
        :math:`q = \dfrac{g(\rho) - g(1)}{g(0) - g(1)}`,
        :math:`g(\rho) = 1/(1 + e^{(\rho - \rho_m)/w})`: a step from 1 to 0 at
        :math:`\rho_m` as :math:`w \to 0`, the line :math:`1 - \rho` as
        :math:`w \to \infty`.
    ``two_exponent``
        :math:`q = (1-\rho^a)^u`: the paper's at :math:`a = 1`; :math:`a > 1` keeps
        the fluid's share near 1 over more of the partially fluidized range, :math:`a < 1`
        drops it sooner.

    Each vanishes at :math:`\rho = 1` as :math:`(1-\rho)^p` (:attr:`bottom_power`,
    ``u`` or 1) times the smooth :meth:`smooth_factor`; the column quadratures of
    :mod:`pft_fem.steady.velocity` take that power into a Gauss-Jacobi weight.  Outside
    ``[0, 1]`` (round-off): ``q = 0`` above 1; below 0 the power and the logistic laws
    continue, the two-exponent one stays at 1 (at ``a = 1`` it is the power law, there
    too).
    """

    def __init__(self, kind: str = "power", u: float = 2.7, width: float = 0.1,
                 center: float = 0.5, a: float = 1.0):
        if kind not in MIXING_FUNCTIONS:
            raise ValueError(f"unknown mixing function {kind!r}; valid: "
                             f"{', '.join(MIXING_FUNCTIONS)}")
        if kind == "two_exponent" and float(a) == 1.0:
            kind = "power"  # (1 - rho^1)^u: the paper's, below rho = 0 too
        self.kind, self.u, self.width, self.center, self.a = kind, float(u), float(width), \
            float(center), float(a)
        if kind == "logistic":
            w, c = self.width, self.center
            # log of g(0) - g(1) = sinh(1/2w) / (2 cosh(c/2w) cosh((c-1)/2w))
            self._log_norm = (_log_sinh(0.5 / w) - math.log(2.0) - _log_cosh(0.5 * c / w)
                              - _log_cosh(0.5 * (c - 1.0) / w))

    @classmethod
    def of(cls, law) -> MixingFunction:
        """The mixing function of a :class:`~pft_fem.params.Material` (or the paper's
        power law with exponent ``law`` when it is a number; or ``law`` itself)."""
        if isinstance(law, MixingFunction):
            return law
        if isinstance(law, numbers.Real):
            return cls("power", float(law))
        return _of_material(law)

    def __repr__(self):
        extra = {"power": "", "logistic": f", width={self.width:g}, center={self.center:g}",
                 "two_exponent": f", a={self.a:g}"}[self.kind]
        return f"MixingFunction({self.kind!r}, u={self.u:g}{extra})"

    @property
    def key(self) -> tuple:
        """What the function depends on (a cache key)."""
        if self.kind == "power":
            return ("power", self.u)
        if self.kind == "logistic":
            return ("logistic", self.width, self.center)
        return ("two_exponent", self.u, self.a)

    @property
    def bottom_power(self) -> float:
        """``p`` with ``q = (1 - rho)^p`` times a smooth positive factor near ``rho = 1``."""
        return 1.0 if self.kind == "logistic" else self.u

    # -- logistic pieces: q = sinh(t) / (2 cosh(x/2) cosh(y/2)) / norm, t = (1 - rho)/2w
    def _logistic_log_rest(self, r):
        w, c = self.width, self.center
        return (-math.log(2.0) - _log_cosh(0.5 * (c - r) / w) - _log_cosh(0.5 * (c - 1.0) / w)
                - self._log_norm)

    def smooth_factor(self, rho):
        r""":math:`q(\rho) / (1-\rho)^p` (:attr:`bottom_power`), smooth up to and
        including :math:`\rho = 1` (its limit there for ``rho >= 1``)."""
        r = np.minimum(np.asarray(rho, dtype=float), 1.0)
        if self.kind == "power":
            return np.ones_like(r)
        if self.kind == "logistic":
            t = 0.5 * (1.0 - r) / self.width
            with np.errstate(divide="ignore", invalid="ignore"):
                shc = np.where(t > 0, np.exp(_log_sinh(np.maximum(t, 1e-300)) - np.log(
                    np.maximum(t, 1e-300))), 1.0)  # sinh(t) / t
            return shc * np.exp(self._logistic_log_rest(r)) * 0.5 / self.width
        # two_exponent: ((1 - r^a) / (1 - r))^u, the ratio a at r = 1
        rc = np.clip(r, 0.0, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lg = np.log(rc)
            ratio = np.where(rc < 1.0, np.expm1(self.a * lg) / np.expm1(lg), self.a)
            ratio = np.where(r < 0.0, 1.0 / (1.0 - r), ratio)  # q = 1 below rho = 0
        return ratio ** self.u

    def q(self, rho):
        """``q(rho)``."""
        r = np.asarray(rho, dtype=float)
        if self.kind == "power":
            return np.maximum(1.0 - r, 0.0) ** self.u
        if self.kind == "logistic":
            t = 0.5 * (1.0 - np.minimum(r, 1.0)) / self.width
            with np.errstate(divide="ignore"):
                return np.exp(_log_sinh(t) + self._logistic_log_rest(r))
        rc = np.clip(r, 0.0, 1.0)
        return (-np.expm1(self.a * np.log(np.maximum(rc, 1e-300)))) ** self.u * (rc > 0) \
            + (rc <= 0)

    def dq(self, rho):
        """``dq/drho`` (zero where ``rho >= 1``)."""
        r = np.asarray(rho, dtype=float)
        if self.kind == "power":
            s = np.maximum(1.0 - r, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                return -self.u * np.where(s > 0, s ** (self.u - 1.0), 0.0)
        if self.kind == "logistic":
            # g' = -g (1 - g) / w; over the norm g(0) - g(1)
            w, c = self.width, self.center
            z = 0.5 * (r - c) / w
            log_g1g = -2.0 * _log_cosh(z) - 2.0 * math.log(2.0)  # g (1 - g) = 1/(4 cosh^2 z)
            out = -np.exp(log_g1g - self._log_norm) / w
            return np.where(r < 1.0, out, 0.0)
        inside = (r > 0.0) & (r < 1.0)
        rc = np.clip(r, 1e-300, 1.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            one = -np.expm1(self.a * np.log(rc))
            out = -self.u * self.a * rc ** (self.a - 1.0) * np.where(
                one > 0, one ** (self.u - 1.0), 0.0)
        return np.where(inside, out, 0.0)


@functools.lru_cache(maxsize=64)
def _of_material(m) -> MixingFunction:
    """The mixing function of a (frozen, hashable) material, built once per material:
    the residuals ask for it at every evaluation."""
    return MixingFunction(m.mixing, m.u, m.mixing_width, m.mixing_center, m.mixing_a)


#: the families of :class:`MixingFunction`
MIXING_FUNCTIONS = ("power", "logistic", "two_exponent")


def stress_partition(rho, law):
    r"""Stress-partition function :math:`q(\rho)` (Eq. 9) of ``law``: a
    :class:`~pft_fem.params.Material` (its :class:`MixingFunction`), or the exponent
    ``u`` of the paper's :math:`(1-\rho)^u`.

    ``1 - rho`` is clipped at zero: round-off can put ``rho`` slightly above
    one in the jammed layer, and :math:`q` must vanish there.
    """
    return MixingFunction.of(law).q(rho)


def stress_partition_derivative(rho, law):
    r""":math:`q'(\rho)` of ``law`` (as :func:`stress_partition`; zero where
    ``rho >= 1``); for the paper's power :math:`-u (1-\rho)^{u-1}`."""
    return MixingFunction.of(law).dq(rho)


def mu_local(inertial_number, mu1: float, mu2: float, I0: float = 0.279):
    r"""Local friction law of Pouliquen et al., Eq. (4).

    .. math:: \mu_\mathrm{eff}(I) = \mu_1 + \frac{\mu_2-\mu_1}{1 + I_0/I}

    Glass beads: ``I0 = 0.279``; the paper's 2-D simulations:
    ``mu1 = 0.22, mu2 = 0.4, I0 = 0.06``.
    """
    inertial = np.asarray(inertial_number, dtype=float)
    if np.any(inertial < 0):
        raise ValueError("inertial number I must be >= 0")
    with np.errstate(divide="ignore"):
        return mu1 + (mu2 - mu1) * inertial / (inertial + I0)


def soft_grain_friction(inertial_number, pressure, mu0: float, law: SoftGrainLaw):
    r"""Fluid friction :math:`\mu_f(I, p)` of the soft-grain law, Eq. (19).

    .. math:: \mu_f = I\,[\mu_0 + (\alpha/S - \mu_0)\,e^{-\beta I/S}],
              \quad S = \sqrt{\xi p}
    """
    inertial = np.asarray(inertial_number, dtype=float)
    S = np.sqrt(law.xi * np.asarray(pressure, dtype=float))
    return inertial * (mu0 + (law.alpha / S - mu0) * np.exp(-law.beta * inertial / S))


def _bisect(func, lo, hi, tol, maxiter=200):
    """Vectorised bisection for a sign change of ``func`` on [lo, hi]."""
    flo = func(lo)
    for _ in range(maxiter):
        mid = 0.5 * (lo + hi)
        fm = func(mid)
        left = np.sign(fm) == np.sign(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
        if np.all(hi - lo <= tol * np.maximum(np.abs(hi), 1e-300)):
            break
    return 0.5 * (lo + hi)


def _soft_grain_extrema(S, mu0: float, law: SoftGrainLaw, tol: float = 1e-14,
                        maximum: bool = True):
    r"""Where Eq. (19) is not monotone in :math:`I` (``bumpy``): the inertial numbers
    ``Ia`` < ``Ib`` of its local maximum and minimum and the friction ``mu_min`` at the
    minimum (arrays like ``S``; ``Ia = Ib = mu_min = nan`` where it is monotone, and
    ``Ia`` not computed without ``maximum``)."""
    S = np.asarray(S, dtype=float)
    a_s = law.alpha / S
    k = mu0 / np.where(a_s > mu0, a_s - mu0, np.inf)
    bumpy = k < np.exp(-2.0)
    Ia = np.full(S.shape, np.nan)
    Ib = np.full(S.shape, np.nan)
    mu_min = np.full(S.shape, np.nan)
    if np.any(bumpy):
        kk = k[bumpy]

        def crit(x):
            return (1.0 - x) * np.exp(-x) + kk

        one = np.ones_like(kk)
        xb = _bisect(crit, 2.0 * one, 2.0 + 60.0 * one, tol)  # local minimum
        Sb = S[bumpy]
        Ib[bumpy] = xb * Sb / law.beta
        if maximum:
            Ia[bumpy] = _bisect(crit, one, 2.0 * one, tol) * Sb / law.beta
        mu_min[bumpy] = Ib[bumpy] * (mu0 + (a_s[bumpy] - mu0) * np.exp(-xb))
    return bumpy, Ia, Ib, mu_min


def soft_grain_branch_margin(mu_f, pressure, mu0: float, law: SoftGrainLaw):
    r"""``mu_f`` minus the friction at the local minimum of Eq. (19), where the law is
    not monotone in :math:`I` (``nan`` where it is).  The inertial number returned by
    :func:`soft_grain_inertial_number` jumps from the lower to the upper branch where
    this margin changes sign: quadratures of the shear rate split there."""
    mu_f, p = np.broadcast_arrays(np.asarray(mu_f, dtype=float),
                                  np.asarray(pressure, dtype=float))
    out = np.full(mu_f.shape, np.nan)
    pos = p > 0
    if np.any(pos):
        bumpy, _, _, mu_min = _soft_grain_extrema(np.sqrt(law.xi * p[pos]), mu0, law,
                                                  maximum=False)
        out[pos] = np.where(bumpy, mu_f[pos] - mu_min, np.nan)
    return out


def soft_grain_inertial_number(mu_f, pressure, mu0: float, law: SoftGrainLaw,
                               tol: float = 1e-14):
    r"""Invert Eq. (19) for the inertial number :math:`I` given :math:`\mu_f`.

    :math:`\mu_f/I` is a convex combination of :math:`\alpha/S` and
    :math:`\mu_0`, so the root lies in
    :math:`[\mu_f/\max(\alpha/S,\mu_0),\ \mu_f/\min(\alpha/S,\mu_0)]`.
    Where Eq. (19) is not monotone in :math:`I`
    (:math:`\alpha/S > \mu_0(1+e^2)`: a local maximum and minimum of
    :math:`\mu_f(I)` at :math:`x = \beta I/S` solving
    :math:`(1-x)e^{-x} = -\mu_0/(\alpha/S-\mu_0)`), up to three roots exist
    and the largest is returned: the branch that continues Eq. (16) at large
    :math:`I`, so that stiff grains (:math:`\xi\to0`) recover Eq. (16) as the
    paper states.  Vectorised bisection to relative width ``tol``.
    """
    mu_f = np.asarray(mu_f, dtype=float)
    shape = np.broadcast(mu_f, np.asarray(pressure)).shape
    mu_f = np.broadcast_to(mu_f, shape)
    p = np.broadcast_to(np.asarray(pressure, dtype=float), shape)
    out = np.zeros(shape)
    pos = (mu_f > 0) & (p > 0)
    if not np.any(pos):
        return out
    mf = mu_f[pos]
    S = np.sqrt(law.xi * p[pos])
    a_s = law.alpha / S
    lo = mf / np.maximum(a_s, mu0)
    hi = mf / np.minimum(a_s, mu0)

    def g(inertial):
        return inertial * (mu0 + (a_s - mu0) * np.exp(-law.beta * inertial / S)) - mf

    bumpy, Ia, Ib, mu_min = _soft_grain_extrema(S, mu0, law, tol)
    if np.any(bumpy):
        above_min = mf >= mu_min  # a root beyond the local minimum exists
        lo = np.where(bumpy & above_min, np.maximum(lo, Ib), lo)
        hi = np.where(bumpy & ~above_min, np.minimum(hi, Ia), hi)
    out[pos] = _bisect(g, lo, hi, tol)
    return out
