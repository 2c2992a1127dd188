r"""Velocity and flux of a column from its order-parameter profile (Eqs. 26-28).

With the shear stress :math:`\sigma_{xz} = \cos\varphi_0\,\delta\,(h-z)` and
pressure :math:`p = \cos\varphi_0 (h-z)` (``delta`` the local slope, equal to
:math:`\tan\varphi_0` on a uniform chute), the fluid part of the stress
:math:`\sigma^f = q(\rho)\sigma_{xz}` gives the fluid friction
:math:`\mu_f = q(\rho)\,\delta` and a shear rate :math:`\dot\gamma(\mu_f, p)`
from the fluid law:

* Eq. (26), rigid grains: :math:`\dot\gamma = \mu_f\sqrt p/\mu_0`, so that

  .. math:: v(z) = \frac{\sin\varphi}{\mu_0\sqrt{\cos\varphi}}
            \int_0^z q(\rho)\sqrt{h-z'}\,dz' \qquad (27)

* Eq. (19), soft grains: :math:`\dot\gamma = I\sqrt p` with :math:`I` solving
  :math:`\mu_f = I[\mu_0 + (\alpha/S-\mu_0)e^{-\beta I/S}]`.

The flux is :math:`J = \int_0^h v\,dz = \int_0^h\dot\gamma\,(h-z)\,dz` and the
mean velocity :math:`U_f = J/h` (Eq. 28 with its missing :math:`1/h`
restored, see ``docs/model.md``, *The paper's slips*).

Integrals are taken element by element in the scaled coordinate
:math:`s = z/h` with rules that absorb the end-point singularities: the
:math:`\sqrt{1-s}` of Eq. (27) by Gauss-Jacobi quadrature on the top element,
and :math:`q \sim (1-\rho)^u \sim s^u` at the bed by Gauss-Jacobi with weight
:math:`s^u` on the bottom element (so ``u = 0.1`` is as accurate as
``u = 2.7``).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq
from scipy.special import roots_jacobi

from ..fem.line import LineSpace
from ..laws import MixingFunction, soft_grain_branch_margin, soft_grain_inertial_number
from ..params import Material, SoftGrainLaw

__all__ = ["RigidGrainLaw", "SoftGrainRate", "make_fluid_law", "ColumnIntegrals"]


class RigidGrainLaw:
    r"""Eq. (26): :math:`\sigma^f = \mu_0\sqrt p\,\dot\gamma`."""

    name = "rigid"
    sqrt_pressure = True  # shear rate = (smooth in s) * sqrt(1 - s)

    def __init__(self, mu0: float):
        self.mu0 = float(mu0)

    def shear_rate(self, mu_f, p):
        return mu_f * np.sqrt(np.maximum(p, 0.0)) / self.mu0


class SoftGrainRate:
    """Eq. (19): shear rate from the soft-grain law."""

    name = "soft"
    sqrt_pressure = False

    def __init__(self, mu0: float, law: SoftGrainLaw):
        self.mu0 = float(mu0)
        self.law = law

    def shear_rate(self, mu_f, p):
        p = np.maximum(p, 0.0)
        inertial = soft_grain_inertial_number(mu_f, p, self.mu0, self.law)
        return inertial * np.sqrt(p)

    def branch_margin(self, mu_f, p):
        """Where this changes sign the shear rate jumps between the branches of Eq. (19)
        (see :func:`pft_fem.laws.soft_grain_branch_margin`)."""
        return soft_grain_branch_margin(mu_f, np.maximum(p, 0.0), self.mu0, self.law)


def make_fluid_law(material: Material, soft: SoftGrainLaw | None = None):
    """The rigid-grain law (Eq. 26), or the soft-grain law (Eq. 19) if given."""
    return RigidGrainLaw(material.mu0) if soft is None else SoftGrainRate(material.mu0, soft)


@lru_cache(maxsize=64)
def _jacobi(n: int, alpha: float, beta: float):
    x, w = roots_jacobi(n, alpha, beta)
    return x, w


@lru_cache(maxsize=8)
def _legendre(n: int):
    return np.polynomial.legendre.leggauss(n)


def _sqrt_end_rule(n: int, end: float, other: float):
    """Points and weights on the interval between ``end`` and ``other`` for an integrand
    that behaves like a + b sqrt(|s - end|) at ``end``: Gauss-Legendre in
    t = sqrt(|s - end|), where it is smooth."""
    x, w = _legendre(n)
    T = math.sqrt(abs(other - end))
    t = T * (1.0 + x) / 2.0
    sign = 1.0 if other > end else -1.0
    return end + sign * t * t, T / 2.0 * w * 2.0 * t


class ColumnIntegrals:
    r"""Velocity, flux and static layer of one column ``0 <= z <= h``.

    Works on the scaled coordinate :math:`s = z/h` of a 1-D finite-element
    function ``rho`` (dof values on a :class:`~pft_fem.fem.line.LineSpace`).

    Parameters
    ----------
    line
        The :class:`~pft_fem.fem.line.LineSpace` of the mesh on ``[0, 1]``.
    material
        Supplies ``q(rho)`` (:class:`~pft_fem.laws.MixingFunction`; ``mu0`` through
        ``law``).
    law
        :class:`RigidGrainLaw` or :class:`SoftGrainRate`.
    n
        Gauss points per element.
    """

    def __init__(self, line: LineSpace, material: Material, law, n: int = 8):
        self.line = line
        self.mixing = MixingFunction.of(material)
        # q = (1 - rho)^p times a smooth factor at the bed, where rho -> 1 as (1 - rho) ~ s:
        # the bottom element's Gauss-Jacobi weight is s^p
        self.p = self.mixing.bottom_power
        self.law = law
        self.n = n
        v = line.vertices
        if v[0] != 0.0 or v[-1] != 1.0 or line.n_elements < 2:
            raise ValueError("ColumnIntegrals needs a mesh of [0, 1] with at least 2 elements")
        # the rules depend on the space, q's bottom power and the law's kind only: kept
        # with the space (the partial rules too: both depend on q through p only)
        key = ("column_rules", self.p, bool(law.sqrt_pressure), n)
        if key not in line.cache:
            rules = {kind: self._element_rules(self._top_power(kind))
                     for kind in ("velocity", "flux")}
            evals = {kind: line.evaluator(rules[kind][0]) for kind in rules}
            line.cache[key] = (rules, evals, {})
        self._rules, self._evals, self._partial_cache = line.cache[key]

    # -- quadrature rules ----------------------------------------------------
    def _top_power(self, kind):
        """Power of (1 - s) absorbed into the top element's Gauss-Jacobi weight (none
        for a law without the pressure root: its top element is integrated in
        t = sqrt(1 - s), see :meth:`_element_rules`)."""
        if not self.law.sqrt_pressure:
            return 0.0
        return (0.0 if kind == "velocity" else 1.0) + 0.5

    def _element_rules(self, top_power):
        """Points and weights (ne, n) for each element.  The weights include
        ``s**p`` on the bottom element and ``(1 - s)**top_power`` on the top one."""
        n, u = self.n, self.p
        v = self.line.vertices
        x, w = _legendre(n)
        a, b = v[:-1], v[1:]
        pts = 0.5 * (a + b)[:, None] + 0.5 * (b - a)[:, None] * x[None, :]
        wts = 0.5 * (b - a)[:, None] * w[None, :]
        xj, wj = _jacobi(n, 0.0, u)
        pts[0] = b[0] * (1.0 + xj) / 2.0
        wts[0] = (b[0] / 2.0) ** (u + 1.0) * wj
        A = a[-1]
        if self.law.sqrt_pressure:
            xj, wj = _jacobi(n, top_power, 0.0)
            pts[-1] = A + (1.0 - A) * (1.0 + xj) / 2.0
            wts[-1] = ((1.0 - A) / 2.0) ** (top_power + 1.0) * wj
        else:
            # the soft law's rate is I sqrt(p) with I -> mu_f / mu0 on the upper branch
            # as p -> 0: a sqrt(1 - s) part plus a smooth part, both smooth in t
            pts[-1], wts[-1] = _sqrt_end_rule(n, 1.0, A)
        return pts, wts

    def _rate_over_weight(self, r, pts, h, cos_phi, delta, k, bottom, top_power):
        """Shear rate times (1 - s)**k divided by the element's weight function.

        ``bottom``: divide by s**p (q = ((1-rho)/s)**p s**p times the smooth factor,
        the first factor smooth too); ``top_power``: power of (1 - s) already in the
        weights (None for an interior element)."""
        one_minus = 1.0 - pts
        if bottom:  # mu_f / s^p
            mu_f = ((np.maximum(1.0 - r, 0.0) / pts) ** self.p
                    * self.mixing.smooth_factor(r) * delta)
        else:
            mu_f = self.mixing.q(r) * delta
        if self.law.sqrt_pressure:
            rate = mu_f * math.sqrt(cos_phi * h) / self.law.mu0 * np.sqrt(one_minus)
            power = k + 0.5
        else:
            if bottom:  # the law is nonlinear in mu_f: evaluate it, then divide
                rate = self.law.shear_rate(mu_f * pts**self.p, cos_phi * h * one_minus)
                rate = rate / pts**self.p
            else:
                rate = self.law.shear_rate(mu_f, cos_phi * h * one_minus)
            power = k
        if top_power is None:
            return rate * one_minus**k
        # rate carries sqrt(1-s) for the rigid law: remove what the weight holds
        if self.law.sqrt_pressure:
            return mu_f * math.sqrt(cos_phi * h) / self.law.mu0 * one_minus ** (power - top_power)
        return rate * one_minus ** (power - top_power)

    def _rate(self, rho_vals, s, h, cos_phi, delta):
        """Shear rate at the scaled points s (array) with depth h."""
        mu_f = self.mixing.q(rho_vals) * delta
        return self.law.shear_rate(mu_f, cos_phi * h * (1.0 - s))

    def _element_integrals(self, rho, kind, h, cos_phi, delta):
        pts, wts = self._rules[kind]
        k = 0 if kind == "velocity" else 1
        tp = self._top_power(kind)
        r = self._evals[kind](rho)
        f = self._rate_over_weight(r, pts, h, cos_phi, delta, k, False, None)
        f[0] = self._rate_over_weight(r[0], pts[0], h, cos_phi, delta, k, True, None)
        f[-1] = self._rate_over_weight(r[-1], pts[-1], h, cos_phi, delta, k, False, tp)
        out = np.sum(f * wts, axis=1)
        if hasattr(self.law, "branch_margin"):
            self._split_at_branch_switches(out, rho, kind, h, cos_phi, delta)
        return out

    def _split_at_branch_switches(self, out, rho, kind, h, cos_phi, delta):
        """Redo, in place, the integrals of the elements in which the shear rate jumps
        between two branches of a non-monotone law (Eq. 19 with alpha/S > mu0 (1 + e^2)),
        as sums over the pieces between the jumps.

        A fixed Gauss rule across the jump errs by O(jump x element / n) and that error
        changes discontinuously as the jump's depth moves through a Gauss point (the
        Froude number then jumps by ~1e-3 under a 1e-6 change of a parameter, which a
        finite-difference Jacobian turns into a spurious correlation).  The jumps are
        located (Brent's method, to 1e-13 in s) where the branch margin changes sign between
        neighbours among the element's vertices and Gauss points (two roots between
        neighbours are not seen; nor is a sign change next to a point where the law is
        monotone, at the edge of the non-monotone depths, where the jump vanishes); each
        piece takes an ``n``-point rule (:meth:`_piece`)."""
        if self.law.sqrt_pressure:  # the pressure-root law is monotone: nothing jumps
            return
        k = 0 if kind == "velocity" else 1
        pts = self._rules[kind][0]
        v = self.line.vertices
        ne = self.line.n_elements
        # (sorted: the top element's points run from the surface down)
        samples = np.sort(np.concatenate([v[:-1, None], pts, v[1:, None]], axis=1), axis=1)
        margin = self._branch_margin(rho, samples, h, cos_phi, delta)
        sgn = np.sign(margin)
        change = (sgn[:, 1:] * sgn[:, :-1]) < 0  # nan compares false: monotone points
        elements = np.flatnonzero(np.any(change, axis=1))
        for e in elements:
            cuts = []
            for j in np.flatnonzero(change[e]):
                def margin_at(x):
                    return self._branch_margin(rho, np.array([x]), h, cos_phi, delta)[0]

                cuts.append(brentq(margin_at, samples[e, j], samples[e, j + 1],
                                   xtol=1e-13, rtol=4 * np.finfo(float).eps))
            edges = [v[e]] + sorted(cuts) + [v[e + 1]]
            total = 0.0
            for i, (c, d) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
                upper = self._branch_margin(rho, np.array([0.5 * (c + d)]), h, cos_phi,
                                            delta)[0] > 0
                total += self._piece(rho, c, d, k, h, cos_phi, delta,
                                     fold_lo=upper and i > 0,
                                     fold_hi=upper and i < len(cuts),
                                     surface=e == ne - 1 and i == len(cuts))
            out[e] = total

    def _piece(self, rho, c, d, k, h, cos_phi, delta, fold_lo, fold_hi, surface):
        """Integral of rate (1 - s)**k over [c, d] inside one element, the rate smooth
        there but for a square root at an end that is a fold of Eq. (19) (the upper
        branch's root I(mu_f) ~ I_b + sqrt(mu_f - mu_min) where it meets the local
        minimum; ``fold_lo``/``fold_hi``), or at the surface (``surface``): such an end
        is integrated in t = sqrt(|s - end|).  A piece starting at the bed takes the
        Gauss-Jacobi rule with the weight s**p."""
        if (fold_lo or c == 0.0) and (fold_hi or surface):
            mid = 0.5 * (c + d)
            return (self._piece(rho, c, mid, k, h, cos_phi, delta, fold_lo, False, False)
                    + self._piece(rho, mid, d, k, h, cos_phi, delta, False, fold_hi,
                                  surface))
        if c == 0.0:
            xj, wj = _jacobi(self.n, 0.0, self.p)
            q = d * (1.0 + xj) / 2.0
            f = self._rate_over_weight(self.line(rho, q), q, h, cos_phi, delta, k, True,
                                       None)
            return float(np.sum(f * (d / 2.0) ** (self.p + 1.0) * wj))
        if fold_lo:
            q, w = _sqrt_end_rule(self.n, c, d)
        elif fold_hi or surface:
            q, w = _sqrt_end_rule(self.n, d, c)
        else:
            x, w = _legendre(self.n)
            q, w = c + (d - c) * (1.0 + x) / 2.0, (d - c) / 2.0 * w
        f = self._rate(self.line(rho, q), q, h, cos_phi, delta) * (1.0 - q) ** k
        return float(np.sum(f * w))

    def _branch_margin(self, rho, s, h, cos_phi, delta):
        """The law's branch margin at the scaled points ``s`` (any shape)."""
        r = self.line(rho, s.ravel())
        mu_f = self.mixing.q(r) * delta
        return self.law.branch_margin(mu_f, cos_phi * h * (1.0 - s.ravel())).reshape(s.shape)

    # -- public --------------------------------------------------------------
    def evaluate(self, rho, h, slope, delta=None):
        """Velocity at the vertices and at the dofs, flux, mean and surface velocity.

        Returns a dict with ``v_vertices`` (ne+1), ``flux`` J, ``mean`` U_f,
        ``surface`` V_s.
        """
        cos_phi = 1.0 / math.sqrt(1.0 + slope * slope)
        delta = slope if delta is None else delta
        per_el = self._element_integrals(rho, "velocity", h, cos_phi, delta) * h
        v_vert = np.concatenate([[0.0], np.cumsum(per_el)])
        flux = float(np.sum(self._element_integrals(rho, "flux", h, cos_phi, delta))) * h * h
        return {"v_vertices": v_vert, "flux": flux, "mean": flux / h, "surface": v_vert[-1],
                "cos_phi": cos_phi, "delta": delta}

    def _partial_rules(self, s):
        """Quadrature groups for the partial integrals from each point's element
        start (bottom element: weight s^p from 0; top element: 1 minus a tail
        with weight (1-s)^(1/2); interior: Gauss-Legendre)."""
        n, u = self.n, self.p
        v = self.line.vertices
        e = np.clip(np.searchsorted(v, s, side="right") - 1, 0, self.line.n_elements - 1)
        a = v[e]
        bottom = (e == 0) & (s > 0)
        top = (e == self.line.n_elements - 1) & self.law.sqrt_pressure & (s > a)
        inner = (s > a) & ~bottom & ~top
        groups = []
        if np.any(inner):
            x, w = _legendre(n)
            sa, sb = a[inner][:, None], s[inner][:, None]
            pts = sa + (sb - sa) * (1.0 + x) / 2.0
            groups.append(("inner", inner, pts, (sb - sa) / 2.0 * w, self.line.evaluator(pts)))
        if np.any(bottom):
            xj, wj = _jacobi(n, 0.0, u)
            sb = s[bottom][:, None]
            pts = sb * (1.0 + xj) / 2.0
            groups.append(("bottom", bottom, pts, (sb / 2.0) ** (u + 1.0) * wj,
                           self.line.evaluator(pts)))
        if np.any(top):
            xj, wj = _jacobi(n, 0.5, 0.0)
            sa = s[top][:, None]
            pts = sa + (1.0 - sa) * (1.0 + xj) / 2.0
            groups.append(("top", top, pts, ((1.0 - sa) / 2.0) ** 1.5 * wj,
                           self.line.evaluator(pts)))
        return e, groups

    def velocity_at(self, rho, s, h, slope, v_vertices, delta=None, cache_key=None):
        """Velocity at scaled points ``s`` (vertex value plus a partial element integral).

        ``cache_key``: reuse the quadrature set-up for the same points."""
        cos_phi = 1.0 / math.sqrt(1.0 + slope * slope)
        delta = slope if delta is None else delta
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if cache_key is not None and cache_key in self._partial_cache:
            e, groups = self._partial_cache[cache_key]
        else:
            e, groups = self._partial_rules(s)
            if cache_key is not None:
                self._partial_cache[cache_key] = (e, groups)
        out = np.asarray(v_vertices)[e].astype(float)
        rho = np.asarray(rho)
        for kind, mask, pts, wts, ev in groups:
            r = ev(rho)
            if kind == "inner":
                f = self._rate(r, pts, h, cos_phi, delta)
                out[mask] += np.sum(wts * f, axis=1) * h
            elif kind == "bottom":
                f = self._rate_over_weight(r, pts, h, cos_phi, delta, 0, True, None)
                out[mask] = np.sum(wts * f, axis=1) * h
            else:
                f = self._rate_over_weight(r, pts, h, cos_phi, delta, 0, False, 0.5)
                out[mask] = v_vertices[-1] - np.sum(wts * f, axis=1) * h
        return out

    def _hermite_crossing(self, rho, h, cos_phi, delta, lo, hi, vlo, vhi, target):
        """Where the cubic Hermite interpolant of ``v`` on ``[lo, hi]`` (values and
        slopes ``h * rate`` at both ends) reaches ``target``; linear if that fails."""
        lin = lo + (target - vlo) / (vhi - vlo) * (hi - lo) if vhi > vlo else 0.5 * (lo + hi)
        ends = np.array([lo, hi])
        d0, d1 = h * self._rate(self.line(rho, ends), ends, h, cos_phi, delta) * (hi - lo)
        if not (np.isfinite(d0) and np.isfinite(d1)):
            return lin
        # v(t) = vlo H00 + d0 H10 + vhi H01 + d1 H11, t in [0, 1]: a cubic in t
        c3 = 2 * vlo + d0 - 2 * vhi + d1
        c2 = -3 * vlo - 2 * d0 + 3 * vhi - d1
        roots = np.roots([c3, c2, d0, vlo - target])
        t = [r.real for r in roots if abs(r.imag) < 1e-12 and -1e-12 <= r.real <= 1 + 1e-12]
        return lo + min(max(t[0], 0.0), 1.0) * (hi - lo) if len(t) == 1 else lin

    def static_layer(self, rho, h, slope, v_vertices, fraction=0.1, delta=None):
        r"""Depth :math:`z_{stat}` where :math:`v = \mathrm{fraction}\cdot v(h)` (Sec. IV.B).

        Safeguarded Newton iteration in the element where the crossing lies
        (:math:`dv/ds = h\dot\gamma`), falling back to bisection, started from
        the crossing of the cubic Hermite interpolant of ``v`` on that element."""
        target = fraction * v_vertices[-1]
        if not target > 0:
            return math.nan
        cos_phi = 1.0 / math.sqrt(1.0 + slope * slope)
        delta_ = slope if delta is None else delta
        k = int(np.searchsorted(v_vertices, target))  # v is non-decreasing
        v = self.line.vertices
        ne = self.line.n_elements
        lo, hi = v[max(k - 1, 0)], v[min(k, ne)]
        vlo, vhi = v_vertices[max(k - 1, 0)], v_vertices[min(k, ne)]
        if vlo >= target:
            return lo * h
        x = self._hermite_crossing(rho, h, cos_phi, delta_, lo, hi, vlo, vhi, target)
        for _ in range(60):
            r = self.velocity_at(rho, x, h, slope, v_vertices, delta)[0] - target
            if r > 0:
                hi = x
            else:
                lo = x
            if abs(r) <= 1e-14 * target or hi - lo <= 1e-15:
                break
            d = h * float(self._rate(self.line(rho, np.array([x])), np.array([x]), h,
                                     cos_phi, delta_)[0])
            xn = x - r / d if d > 0 else 0.5 * (lo + hi)
            x = xn if lo < xn < hi else 0.5 * (lo + hi)
        return x * h
