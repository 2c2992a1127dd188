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


def stress_partition(rho, u: float):
    r"""Stress-partition function :math:`q(\rho) = (1-\rho)^u` (Eq. 9).

    ``1 - rho`` is clipped at zero: round-off can put ``rho`` slightly above
    one in the jammed layer, and :math:`q` must vanish there.
    """
    return np.maximum(1.0 - np.asarray(rho, dtype=float), 0.0) ** u


def stress_partition_derivative(rho, u: float):
    r""":math:`q'(\rho) = -u (1-\rho)^{u-1}` (zero where ``rho >= 1``)."""
    s = np.maximum(1.0 - np.asarray(rho, dtype=float), 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -u * np.where(s > 0, s ** (u - 1.0), 0.0)
    return out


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
