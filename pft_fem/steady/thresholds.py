r"""Stability diagram of steady chute flow: :math:`\delta_{stop}`,
:math:`\delta_{start}`, :math:`h_{start}` and the first-integral quadrature
for :math:`h_{stop}` (Sec. III.E).

The steady order-parameter equation (21), :math:`\lambda^2\rho'' = F'(\rho)`
with :math:`\lambda = l/d`, :math:`\rho(0) = 1`, :math:`\rho'(h) = 0`, has the
first integral (23).  With :math:`\bar\rho = \rho(h)` the surface value,

.. math::
    h(\bar\rho) = \lambda\int_{\bar\rho}^{1}
        \frac{d\rho}{\sqrt{2\,(F(\rho) - F(\bar\rho))}},
    \qquad h_{stop} = \min_{\bar\rho} h(\bar\rho)            \tag{24}

Evaluating (24) naively loses all precision where the trajectory lingers near
a fixed point: near :math:`\rho_1` at the surface (deep flows, and every
flow as :math:`\delta\to\delta_{stop}`) and near :math:`\rho = 1` at the bed.
Here :math:`F(\rho) - F(\bar\rho)` is expanded exactly about
:math:`\bar\rho` (a quartic with coefficients computed from the factored
``f``), and the two near-singular ends are resolved by the substitutions
:math:`\rho - \bar\rho = t^2`, :math:`t = a\sinh w` and
:math:`1-\rho = b\sinh w`, after which the integrands are smooth and bounded
and composite Gauss-Legendre quadrature converges spectrally.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq, minimize_scalar

from ..laws import f_coefficients, free_energy, roots
from ..params import Material, ParameterError, Scales, check_slope

__all__ = [
    "zeta_stop",
    "zeta_start",
    "delta_stop",
    "delta_start",
    "h_start",
    "FirstIntegral",
    "first_integral",
    "h_stop_quadrature",
    "NoFlowError",
    "SIGMA_FLOOR",
]

#: the closest a fluidized profile's surface value comes to rho_1, as a fraction of the
#: branch's range (closer, it equals rho_1 in floating point): see FirstIntegral.deepest
SIGMA_FLOOR = 1e-15


class NoFlowError(ValueError):
    """No steady flowing solution exists for the requested depth and slope."""

    def __init__(self, message: str, h_stop: float = math.nan):
        super().__init__(message)
        self.h_stop = h_stop


def zeta_stop(m: Material) -> float:
    r"""Value of :math:`\zeta` at :math:`\delta_{stop}` (Eq. 25, Maxwell rule).

    The separatrix :math:`\rho_1\to 1` exists when the three fixed points are
    equidistant, :math:`1-\rho_2 = \rho_2-\rho_1`.  For :math:`\rho_* > 1/4`
    this is Eq. (25), :math:`\zeta = (1/\rho_*-1)^2/9`; for
    :math:`\rho_*\le 1/4` the condition falls in the :math:`\zeta\ge1` branch of
    ``f`` (:math:`\rho_1 = 0`) and gives :math:`\zeta = (1/(2\rho_*)-1)^2`.
    """
    rs = m.rho_star
    if rs > 0.25:
        return (1.0 / rs - 1.0) ** 2 / 9.0
    return (0.5 / rs - 1.0) ** 2


def zeta_start(m: Material) -> float:
    r"""Value of :math:`\zeta` at :math:`\delta_{start}`: :math:`f(1,\delta) = 0`,
    i.e. :math:`\zeta = (1/\rho_* - 1)^2` (in both branches of Eq. 20)."""
    return (1.0 / m.rho_star - 1.0) ** 2


def delta_stop(m: Material) -> float:
    r"""Dynamic repose slope :math:`\delta_{stop}` (Eq. 25):
    :math:`A(\delta_{stop}^2-\delta_0^2) = (1/\rho_*-1)^2/9`.  Below it no
    steady flow exists at any depth."""
    return math.sqrt(m.delta0**2 + zeta_stop(m) / m.A)


def delta_start(m: Material) -> float:
    r"""Static repose slope :math:`\delta_{start}`:
    :math:`A(\delta_{start}^2-\delta_0^2) = (1/\rho_*-1)^2`.  Below it a jammed
    layer is linearly stable at any depth (:math:`h_{start}=\infty`)."""
    return math.sqrt(m.delta0**2 + zeta_start(m) / m.A)


def h_start(slope, material: Material | None = None, scales: Scales | None = None):
    r"""Depth at which the jammed state :math:`\rho\equiv1` becomes unstable, Eq. (22).

    .. math:: h_{start} = \frac{\pi\,(l/d)}{2\sqrt{-f(1,\delta)}}

    ``inf`` where :math:`f(1,\delta)\ge 0` (slopes below
    :math:`\delta_{start}`).  Accepts a scalar or an array of slopes.
    """
    m = material or Material()
    lam = (scales or Scales()).l_over_d
    s = np.asarray(slope, dtype=float)
    if np.any(~np.isfinite(s)) or np.any(s <= 0):
        raise ParameterError(f"slope = {slope!r} is out of range: valid range is (0, inf)")
    p, c = f_coefficients(s, m)
    f1 = 1.0 - p + c
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(f1 < 0, lam * np.pi / (2.0 * np.sqrt(np.where(f1 < 0, -f1, 1.0))), np.inf)
    return float(out) if out.ndim == 0 else out


@lru_cache(maxsize=8)
def _gauss(n: int):
    return np.polynomial.legendre.leggauss(n)


def _composite_gauss(a: float, b: float, width: float, n: int = 16, min_panels: int = 2):
    """Nodes and weights of composite Gauss-Legendre on [a, b] with panels <= width."""
    k = max(min_panels, int(math.ceil((b - a) / width)))
    x, w = _gauss(n)
    edges = np.linspace(a, b, k + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[:-1] + edges[1:])
    nodes = (mid[:, None] + half[:, None] * x[None, :])
    weights = half[:, None] * w[None, :]
    return nodes, weights, edges


@dataclass(frozen=True)
class _Piece:
    """One piece of the split integral in its smoothing variable w."""

    # rho(w) and d(depth)/dw on composite Gauss nodes; panel edges in rho
    rho_nodes: np.ndarray
    integrand: np.ndarray
    weights: np.ndarray
    rho_edges: np.ndarray


class _Hermite:
    """Piecewise cubic Hermite interpolant through ``(z, r)`` with slopes ``dr``."""

    def __init__(self, z, r, dr):
        self.z, self.r, self.dr = z, r, dr

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        z = self.z
        i = np.clip(np.searchsorted(z, x, side="right") - 1, 0, len(z) - 2)
        w = z[i + 1] - z[i]
        t = (x - z[i]) / w
        t2, t3 = t * t, t * t * t
        return ((2 * t3 - 3 * t2 + 1) * self.r[i] + (t3 - 2 * t2 + t) * w * self.dr[i]
                + (-2 * t3 + 3 * t2) * self.r[i + 1] + (t3 - t2) * w * self.dr[i + 1])


class FirstIntegral:
    r"""First-integral solution of the steady problem at one slope.

    Lengths returned are in grain diameters (scaled by ``l/d``).

    Parameters
    ----------
    slope
        Chute slope :math:`\delta = \tan\varphi`.
    material, scales
        Model parameters.
    panel_width, nodes
        Composite Gauss-Legendre rule in the smoothing variable; the defaults
        give ``h`` to about 1e-14 relative (checked against doubled rules in
        the tests).
    """

    def __init__(self, slope, material: Material | None = None, scales: Scales | None = None,
                 panel_width: float = 1.0, nodes: int = 16):
        self.slope = check_slope(slope)
        self.material = m = material or Material()
        self.scales = scales or Scales()
        self.lam = self.scales.l_over_d
        self.panel_width = panel_width
        self.nodes = nodes
        p, c = f_coefficients(self.slope, m)
        self.p, self.c = float(p), float(c)
        self.B = 2.0 - self.p
        self.C = 1.0 - self.p + self.c  # f(1, delta)
        r1, r2 = roots(self.slope, m)
        self.rho1, self.rho2 = float(r1), float(r2)
        self.flows = False
        self.rho_bar_max = math.nan
        self._fold = None
        self._deepest = None
        if math.isfinite(self.rho1):
            if self.C <= 0.0:
                self.flows = True
                self.rho_bar_max = 1.0
            elif self._F(self.rho1) < 0.0:
                self.flows = True
                self.rho_bar_max = brentq(self._F, self.rho1, self.rho2, xtol=1e-16,
                                          rtol=4 * np.finfo(float).eps, maxiter=500)

    # -- the free energy and its expansion about the surface value ----------
    def _F(self, rho):
        return float(free_energy(rho, self.slope, self.material))

    def _coeffs(self, rb: float):
        """Coefficients of F(rb + s) - F(rb) = c1 s + c2 s^2 + c3 s^3 + s^4/4."""
        fb = (rb - self.rho1) * (rb - self.rho2)  # factored: exact near the roots
        dfb = 2.0 * rb - self.p
        c1 = (rb - 1.0) * fb
        c2 = 0.5 * (fb + (rb - 1.0) * dfb)
        c3 = (2.0 * dfb + 2.0 * (rb - 1.0)) / 6.0
        return c1, c2, c3

    def _check_rho_bar(self, rb: float):
        if not self.flows:
            raise NoFlowError(
                f"no flowing solution at slope {self.slope:g}: it is below delta_stop = "
                f"{delta_stop(self.material):.6g}", math.inf)
        if not (self.rho1 < rb < self.rho_bar_max):
            raise ParameterError(
                f"surface value {rb!r} is outside the range of flowing solutions "
                f"({self.rho1:.12g}, {self.rho_bar_max:.12g})")

    def _pieces(self, rb: float, width: float) -> list[_Piece]:
        c1, c2, c3 = self._coeffs(rb)
        two_piece = self.C > 0.0
        rho_m = self.rho2 if two_piece else 1.0
        pieces = []
        # lower piece [rb, rho_m]: rho = rb + t^2, then t = a sinh(w)
        T = math.sqrt(rho_m - rb)
        if c2 > 0.0 and c1 > 0.0:
            a = math.sqrt(c1 / c2)
            W = math.asinh(T / a)
            w, wt, edges = _composite_gauss(0.0, W, width, self.nodes)
            t = a * np.sinh(w)
            u = t * t
            integ = math.sqrt(2.0 / c2) / np.sqrt(1.0 + (c3 * u * u + 0.25 * u**3) / (c1 + c2 * u))
            r_edges = rb + (a * np.sinh(edges)) ** 2
        else:
            w, wt, edges = _composite_gauss(0.0, T, width * max(T, 1e-3) / 4.0, self.nodes)
            u = w * w
            integ = 2.0 / np.sqrt(2.0 * (c1 + c2 * u + c3 * u * u + 0.25 * u**3))
            r_edges = rb + edges**2
            t = w
        pieces.append(_Piece(rb + t * t, integ, wt, r_edges))
        if two_piece:
            # upper piece [rho_m, 1]: y = 1 - rho, y = b sinh(w)
            g0 = -self._F(rb)
            Y = 1.0 - rho_m
            C, B = self.C, self.B
            b = math.sqrt(2.0 * g0 / C)
            W = math.asinh(Y / b)
            w, wt, edges = _composite_gauss(0.0, W, width, self.nodes)
            y = b * np.sinh(w)
            integ = (1.0 / math.sqrt(C)) / np.sqrt(
                1.0 + (0.5 * y**4 - (2.0 / 3.0) * B * y**3) / (C * (b * b + y * y)))
            pieces.append(_Piece(1.0 - y, integ, wt, 1.0 - b * np.sinh(edges)))
        return pieces

    # -- public -------------------------------------------------------------
    def height(self, rho_bar) -> float:
        r"""Depth :math:`h(\bar\rho)` of the steady profile with surface value
        ``rho_bar`` (Eq. 24 without the minimum), in grains."""
        rb = float(rho_bar)
        self._check_rho_bar(rb)
        pieces = self._pieces(rb, self.panel_width)
        total = sum(float(np.sum(pc.integrand * pc.weights)) for pc in pieces)
        return self.lam * total

    def _sigma_to_rho(self, sigma):
        return self.rho1 + sigma * (self.rho_bar_max - self.rho1)

    def fold(self):
        r"""Return ``(h_stop, rho_bar_stop)``: the minimum of :math:`h(\bar\rho)`.

        Where the minimum is at the end :math:`\bar\rho\to1` (possible above
        :math:`\delta_{start}`), the flowing branch ends on the jammed state at
        :math:`h_{start}` and ``(h_start, 1.0)`` is returned.
        """
        if self._fold is None:
            self._fold = self._compute_fold()
        return self._fold

    def _compute_fold(self):
        if not self.flows:
            return math.inf, math.nan

        def obj(sig):
            return self.height(self._sigma_to_rho(sig))

        res = minimize_scalar(obj, bounds=(1e-13, 1.0 - 1e-13), method="bounded",
                              options={"xatol": 1e-11, "maxiter": 500})
        sig = float(res.x)
        if self.C <= 0.0:
            hs = h_start(self.slope, self.material, self.scales)
            if sig > 1.0 - 1e-7 or res.fun >= hs:
                return hs, 1.0
        return float(res.fun), float(self._sigma_to_rho(sig))

    def rho_bar_for_height(self, h: float, branch: str, xtol: float = 1e-15):
        r"""Surface value :math:`\bar\rho` of the steady profile of depth ``h`` on
        ``branch`` (``"fluidized"``: :math:`\bar\rho` below the fold value,
        ``"weak"``: above it), to ``xtol`` in the branch parameter (a looser value
        is enough to seed Newton).  Raises :class:`NoFlowError` below ``h_stop``."""
        hs, rb_s = self.fold()
        if not math.isfinite(hs):
            raise NoFlowError(
                f"no steady flow at slope {self.slope:g} (below delta_stop = "
                f"{delta_stop(self.material):.6g}); h_stop = inf", math.inf)
        if h < hs:
            raise NoFlowError(
                f"h = {h:g} is below h_stop = {hs:.10g} at slope {self.slope:g}: no steady "
                f"flowing profile exists; use h >= h_stop", hs)
        if h == hs:
            return rb_s
        s_fold = (rb_s - self.rho1) / (self.rho_bar_max - self.rho1)

        def g(sig):
            return self.height(self._sigma_to_rho(sig)) - h

        if branch == "fluidized":
            # in u = ln(sigma) the depth grows nearly linearly for deep flows, at the
            # rate l / sqrt(F''(rho_1)) (the trajectory lingers near rho_1)
            kappa2 = (self.rho1 - 1.0) * (2.0 * self.rho1 - self.p)
            rate = self.lam / math.sqrt(kappa2) if kappa2 > 0 else self.lam
            b = math.log(s_fold)
            a = b - max((h - hs) / rate, 0.5)

            def gu(u):
                return g(math.exp(u))

            floor = math.log(SIGMA_FLOOR)  # below, rho_bar = rho_1 in floating point
            while a > floor and gu(a) <= 0:
                a = max(b - 2.0 * (b - a), floor)
            if gu(a) <= 0:
                raise NoFlowError(f"h = {h:g} is too deep for the first-integral profile at slope "
                                  f"{self.slope:g} (its surface value is within 1e-15 of "
                                  f"rho_1 = {self.rho1:.12g})", hs)
            u = brentq(gu, a, b, xtol=xtol, rtol=max(xtol, 1e-15))
            return float(self._sigma_to_rho(math.exp(u)))
        if branch == "weak":
            hi = 1.0 - 1e-15
            if g(hi) < 0:  # the branch ends at h_start (delta > delta_start)
                raise NoFlowError(
                    f"the weak branch at slope {self.slope:g} exists only for h_stop <= h < "
                    f"h_start = {self.height(self._sigma_to_rho(hi)):.8g}; got h = {h:g}", hs)
            sig = brentq(g, s_fold, hi, xtol=xtol, rtol=max(xtol, 1e-15))
            return float(self._sigma_to_rho(sig))
        raise ParameterError(f"unknown branch {branch!r}; valid branches: 'fluidized', 'weak'")

    def deepest(self):
        r"""``(h, rho_bar)`` of the deepest fluidized profile the first integral resolves:
        its surface value is :data:`SIGMA_FLOOR` of the branch's range above
        :math:`\rho_1` (closer, :math:`\bar\rho = \rho_1` in floating point).  A deeper
        profile is this one with a layer of uniform :math:`\bar\rho` on top, to within
        that distance (the trajectory lingers at the fixed point :math:`\rho_1`)."""
        if self._deepest is None:
            rb = float(self._sigma_to_rho(SIGMA_FLOOR))
            self._deepest = (self.height(rb), rb)
        return self._deepest

    def seed(self, h: float, branch: str, xtol: float = 1e-15):
        r"""``(rho_bar, rho_of_z)``: the surface value and the profile on ``[0, h]`` of
        the steady flow of depth ``h`` on ``branch``, from the first integral.  A
        fluidized profile deeper than :meth:`deepest` is the deepest one with uniform
        :math:`\bar\rho` above it.  Raises :class:`NoFlowError` below ``h_stop``."""
        h = float(h)
        if branch == "fluidized" and self.flows and h > self.deepest()[0]:
            top, rb = self.deepest()
        else:
            rb = self.rho_bar_for_height(h, branch, xtol)
            top = h
        _, prof = self.profile(rb)
        return rb, lambda z: prof(np.clip(z, 0.0, top))

    def profile(self, rho_bar, width: float = 0.1):
        r"""Semi-analytic profile :math:`\rho(z)` with surface value ``rho_bar``.

        Returns ``(h, rho_of_z)`` with ``rho_of_z`` the cubic Hermite interpolant
        on ``[0, h]`` of the cumulative quadrature of (23) at the panel edges,
        with the exact slopes :math:`\rho' = -\sqrt{2(F(\rho)-F(\bar\rho))}/\lambda`
        of the first integral there (used to seed Newton and as an independent
        check).
        """
        rb = float(rho_bar)
        self._check_rho_bar(rb)
        pieces = self._pieces(rb, width)
        depths = []  # cumulative integral at panel edges of each piece
        for pc in pieces:
            per_panel = np.sum(pc.integrand * pc.weights, axis=1)
            depths.append(np.concatenate([[0.0], np.cumsum(per_panel)]) * self.lam)
        h = float(sum(d[-1] for d in depths))
        # lower piece is measured down from the surface, upper piece up from the bed
        z_low = h - depths[0]
        r_low = pieces[0].rho_edges
        if len(pieces) == 2:
            z_up = depths[1]
            r_up = pieces[1].rho_edges
            z = np.concatenate([z_up, z_low[::-1]])
            r = np.concatenate([r_up, r_low[::-1]])
        else:
            z = z_low[::-1]
            r = r_low[::-1]
        z[0] = 0.0
        order = np.argsort(z, kind="stable")
        z, r = z[order], r[order]
        keep = np.concatenate([[True], np.diff(z) > 1e-14 * h])
        z, r = z[keep], r[keep]
        c1, c2, c3 = self._coeffs(rb)
        d = np.maximum(r - rb, 0.0)
        slope = -np.sqrt(np.maximum(2.0 * d * (c1 + d * (c2 + d * (c3 + 0.25 * d))), 0.0))
        return h, _Hermite(z, r, slope / self.lam)


@lru_cache(maxsize=256)
def _cached_first_integral(slope: float, material: Material, scales: Scales) -> FirstIntegral:
    return FirstIntegral(slope, material, scales)


def first_integral(slope, material: Material | None = None,
                   scales: Scales | None = None) -> FirstIntegral:
    """The :class:`FirstIntegral` of a slope, kept for reuse (its fold, i.e.
    ``h_stop``, is computed once per slope, material and scales)."""
    return _cached_first_integral(check_slope(slope), material or Material(), scales or Scales())


def h_stop_quadrature(slope, material: Material | None = None, scales: Scales | None = None):
    """``h_stop`` from the first-integral quadrature, Eq. (24); ``inf`` below
    ``delta_stop``.  Accepts a scalar or an array of slopes."""
    s = np.asarray(slope, dtype=float)
    out = np.array([first_integral(x, material, scales).fold()[0] for x in s.ravel()])
    out = out.reshape(s.shape)
    return float(out) if out.ndim == 0 else out
