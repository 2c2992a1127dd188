r"""The 2-D avalanche equations (Sec. V) as pure pointwise forms.

On the reference domain :math:`(\xi, s)`, :math:`z = s\,h(\xi, t)`, in a frame
moving down the slope with speed ``c`` (:math:`\xi = x - \int c\,dt`; ``c = 0``
is the lab frame), with :math:`T = \tau\sqrt{g/d}` and :math:`\lambda = l/d`,
the order-parameter equation (29) multiplied by the Jacobian ``h`` of the map
has the weak form

.. math::
    \int \big[T(\dot\rho + (v_x - c)\rho_\xi + W\rho_s) + (\rho-1) f(\rho, \delta)\big]
    \phi\,h + \lambda^2\,\hat\nabla\phi^{\mathsf T} A\,\hat\nabla\rho = 0, \quad
    A = \begin{pmatrix} h & -s h_\xi\\ -s h_\xi & (1 + s^2h_\xi^2)/h\end{pmatrix},

with the contravariant velocity
:math:`W = -(\partial_\xi\psi|_s + s(\dot h - c\,h_\xi))/h` (``psi`` the stream
function of the column velocity; :func:`contravariant_velocity`), and the
thickness equation (30, 31) in conservation form

.. math:: \int \dot h\,\phi - (J - c\,h)\,\phi_\xi\,d\xi + \text{boundary terms} = 0, \qquad
          J = C\,\frac{\delta}{\delta_0}\,h^{5/2}\,\hat I .

Dots are time derivatives at fixed :math:`(\xi, s)`.  A time scheme gives
:math:`\dot y = \mathrm{rate}\,y + \mathrm{rest}`; a steady problem has
``rate = rest = 0``; the coefficient of :math:`\dot y` alone (the "mass" of a
generalized eigenproblem) is returned by the ``*_rate`` functions.

Every function here takes arrays at quadrature points and returns coefficient
arrays; residual terms and their Jacobian terms stand side by side.  Keys of a
Jacobian dictionary are the :class:`~pft_fem.fem.assembly.Assembler` term
kinds: ``mass`` (value test, value trial), ``advection`` (value test, gradient
trial), ``test_gradient`` (gradient test, value trial), ``diffusion``
(gradient test, gradient trial).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ...laws import reaction, reaction_derivative, transition_ddelta
from ...params import Material

__all__ = [
    "Fields",
    "metric",
    "contravariant_velocity",
    "rho_residual",
    "rho_jacobian_rho",
    "rho_jacobian_h",
    "rho_jacobian_delta",
    "rho_jacobian_velocity",
    "rho_rate",
    "rho_frame_derivative",
    "rho_h_rate",
    "flux",
    "h_residual",
    "h_jacobian",
    "h_supg",
    "upwind_weight",
    "surface_residual",
    "surface_jacobian",
]


@dataclass
class Fields:
    """Everything the rho equation needs at the quadrature points.

    ``h, hx`` thickness and its slope, ``hdot`` its time derivative (at fixed
    xi), ``delta`` the local slope of ``f``, ``vx`` the fluid velocity, ``W``
    the contravariant velocity, ``s`` the reference coordinate, ``rate`` and
    ``rho_rest`` the time scheme (:math:`\\dot\\rho = \\mathrm{rate}\\,\\rho +
    \\mathrm{rest}`), ``frame`` the frame speed ``c``, ``source`` an optional
    right-hand side (manufactured solutions)."""

    h: np.ndarray
    hx: np.ndarray
    hdot: np.ndarray
    delta: np.ndarray
    vx: np.ndarray
    W: np.ndarray
    s: np.ndarray
    rate: float
    rho_rest: np.ndarray
    frame: float = 0.0
    source: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def metric(h, hx, s):
    r"""Entries :math:`(A_{11}, A_{12}, A_{22})` of the mapped diffusion tensor."""
    return h, -s * hx, (1.0 + (s * hx) ** 2) / h


def contravariant_velocity(psi_x, s, hdot, hx, h, frame=0.0):
    r""":math:`W = -(\partial_\xi\psi|_s + s(\dot h - c\,h_\xi))/h`: zero on the bed and,
    by the thickness equation, on the surface."""
    return -(psi_x + s * (hdot - frame * hx)) / h


def rho_residual(r, rx, rs, F: Fields, m: Material, T: float, lam2: float):
    """``(value, (grad_x, grad_s))`` coefficients of the rho residual."""
    rdot = F.rate * r + F.rho_rest
    val = F.h * (T * (rdot + (F.vx - F.frame) * rx + F.W * rs) + reaction(r, F.delta, m))
    if F.source is not None:
        val = val - F.h * F.source
    A11, A12, A22 = metric(F.h, F.hx, F.s)
    return val, (lam2 * (A11 * rx + A12 * rs), lam2 * (A12 * rx + A22 * rs))


def rho_frame_derivative(rx, rs, F: Fields, T: float):
    r"""Value coefficient of :math:`\partial/\partial c` of the rho residual at fixed
    fields (``c`` the frame speed): through :math:`v_x - c` and the frame term of
    :math:`W` (:math:`\partial W/\partial c = s\,h_\xi/h`); the diffusion does not
    depend on ``c``."""
    return T * (F.s * F.hx * rs - F.h * rx)


def rho_rate(F: Fields, T: float):
    r"""Coefficient of :math:`\dot\rho` in the rho residual (mass term)."""
    return T * F.h


def rho_jacobian_rho(r, F: Fields, m: Material, T: float, lam2: float) -> dict:
    """Derivative of the rho residual with respect to rho (velocity held fixed)."""
    A11, A12, A22 = metric(F.h, F.hx, F.s)
    return {
        "mass": F.h * (T * F.rate + reaction_derivative(r, F.delta, m)),
        "advection": T * F.h * np.stack([F.vx - F.frame, F.W]),
        "diffusion": lam2 * np.array([[A11, A12], [A12, A22]]),
    }


def rho_h_rate(rs, s, T: float):
    r"""Coefficient of :math:`\dot h` in the rho residual (through ``W``)."""
    return -T * s * rs


def rho_jacobian_h(r, rx, rs, F: Fields, m: Material, T: float, lam2: float) -> dict:
    r"""Derivative of the rho residual with respect to the thickness field, through
    the geometry (``h``, ``h_xi``), the mesh velocity and the frame term of ``W``
    (the local slope and the velocity are separate: :func:`rho_jacobian_delta`,
    :func:`rho_jacobian_velocity`).  The thickness trial field is constant in
    ``s``."""
    s, hx, hq = F.s, F.hx, F.h
    rdot = F.rate * r + F.rho_rest
    out = {
        "mass": (T * (rdot + (F.vx - F.frame) * rx) + reaction(r, F.delta, m)
                 + F.rate * rho_h_rate(rs, s, T)),
        "test_gradient": lam2 * np.stack([rx, -(1.0 + (s * hx) ** 2) / hq**2 * rs]),
    }
    D = np.zeros((2, 2) + s.shape)
    D[0, 0] = -lam2 * s * rs
    D[1, 0] = lam2 * (-s * rx + 2.0 * s * s * hx * rs / hq)
    out["diffusion"] = D
    if F.frame:
        out["advection"] = np.stack([T * s * F.frame * rs, np.zeros_like(rs)])
    return out


def rho_jacobian_delta(r, F: Fields, m: Material):
    r"""Mass coefficient of a change of the local slope :math:`\delta` in ``f``."""
    return F.h * (r - 1.0) * transition_ddelta(r, F.delta, m)


def rho_jacobian_velocity(rx, rs, F: Fields, T: float):
    r"""``(mass, advection)`` coefficients of a change of :math:`v_x` (value) and of
    the stream function (its :math:`\xi`-gradient, through ``W``)."""
    return T * F.h * rx, np.stack([-T * rs, np.zeros_like(rs)])


# -- the thickness equation --------------------------------------------------------

def flux(h, hx, Ihat, C: float, slope: float):
    r"""Flux :math:`J = C(\delta/\delta_0) h^{5/2}\hat I` (Eq. 31, :math:`\delta = \delta_0 -
    h_\xi`) and its derivatives ``(J, dJ/dh, dJ/dh_xi, dJ/dI)``."""
    hp = np.maximum(h, 0.0)
    delta = slope - hx
    base = C / slope * Ihat
    J = base * delta * hp**2.5
    return J, base * delta * 2.5 * hp**1.5, -base * hp**2.5, C / slope * delta * hp**2.5


def h_residual(hdot, J, h=None, frame: float = 0.0):
    """``(value, grad)`` coefficients of the thickness residual (conservation form:
    the flux through a point of the moving frame is ``J - c h``)."""
    return hdot, (-(J - frame * h) if frame else -J)


def h_jacobian(rate, dJ_dh, dJ_dhx, frame: float = 0.0) -> dict:
    """Derivative of the thickness residual with respect to ``h``."""
    return {"mass": rate, "test_gradient": -(dJ_dh - frame)[None], "diffusion": -dJ_dhx}


def _upwind_parts(h, hx, Ihat, C, slope, frame, size):
    """The intermediate fields of :func:`h_supg`, ending with its weight ``tau a``."""
    hp = np.maximum(h, 0.0)
    k = C / slope
    delta = slope - hx
    J_h = k * Ihat * delta * 2.5 * hp**1.5
    J_I = k * delta * hp**2.5
    D = np.maximum(k * Ihat * hp**2.5, 1e-300)
    a = J_h - frame
    absa = np.abs(a)
    P = absa * size / (2.0 * D)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        Pc = np.minimum(P, 350.0)
        g = np.where(P > 1e-3, 1.0 / np.tanh(Pc) - 1.0 / P, P / 3.0)
        # 1/sinh^2 P, zero in double precision beyond P = 350 (not 1/sinh^2 350)
        s2 = np.where(P < 350.0, 1.0 / np.sinh(Pc) ** 2, 0.0)
    sgn = np.sign(a)
    ta = size / 2.0 * sgn * g  # tau * a
    return hp, k, delta, J_h, J_I, D, a, P, s2, g, sgn, ta


def _upwind_weight_derivatives(D, a, P, s2, sgn, size):
    r"""``(d(tau a)/da, d(tau a)/dD)`` with :math:`g' = 1/P^2 - 1/\sinh^2 P`, written so
    that they stay finite as ``D -> 0`` (a jammed column, ``P -> infinity``): there
    :math:`1/(P^2 D) = 4D/(a\ell)^2` and :math:`1/(P D) = 2/(|a|\ell)`, so the limits
    ``D/a^2 -> 0`` and ``-sgn(a)/|a|`` are reached, not ``0 * inf``."""
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        big = P > 1e-3
        absa = np.where(big, np.abs(a), 1.0)
        ta_a = np.where(big, D / absa**2 - size**2 / 4.0 * s2 / D, size**2 / (12.0 * D))
        ta_D = np.where(big, -sgn / absa + size / 2.0 * sgn * P * s2 / D,
                        -size / 2.0 * sgn * P / (3.0 * D))
    return ta_a, ta_D


def upwind_weight(h, hx, Ihat, C: float, slope: float, frame: float, size):
    r"""The weight :math:`\tau a` with which :func:`h_supg` tests its residual (the
    upwind residual's test function is :math:`\tau a\,\phi_\xi`)."""
    return _upwind_parts(h, hx, Ihat, C, slope, frame, size)[-1]


def h_supg(h, hdot, hx, Ihat, Ix, C: float, slope: float, frame: float, size, rate: float,
           hy=None, Iy=None):
    r"""Streamline-upwind Petrov-Galerkin term of the thickness equation in a moving
    frame: ``(grad coefficient, Jacobian coefficients)``.

    In a frame moving at ``c`` the jammed bed, where :math:`J = 0`, is carried
    through the mesh by :math:`\dot h = c\,h_\xi`, a pure advection that Galerkin
    elements do not damp: the front then sheds short waves that run ahead of it.
    The residual :math:`r = \dot h + a\,h_\xi + J_I I_\xi`, :math:`a = J_h - c` (the
    characteristic speed; the term :math:`J_{h_\xi} h_{\xi\xi}` is dropped, zero for
    P1), is added tested with :math:`\tau a\,\phi_\xi`,
    :math:`\tau a = \frac{\ell}{2}\,\mathrm{sgn}(a)\,g(P)`,
    :math:`g(P) = \coth P - 1/P`, :math:`P = |a|\ell/(2D)`, :math:`D = -J_{h_\xi} \ge 0`,
    ``size`` the element length :math:`\ell`.  It vanishes with the residual
    (consistent) and :math:`\sum_i \phi_{i,\xi} = 0` keeps :math:`\int h` conserved.

    The Jacobian is exact: keys ``h`` (value trial, gradient test), ``hx`` (gradient
    trial), ``I`` and ``Ix`` (the column integral :math:`\hat I` and its slope) and
    ``c`` (the frame speed).

    In 3-D (``hy``, ``Iy``: the slopes across the slope) the residual gains the
    divergence of the transverse flux :math:`J_y = -K h_y`,
    :math:`\partial_y J_y = s_y(K_h h_y + K_I I_y)` (:math:`s_y = -h_y`; the term
    :math:`-K h_{yy}` dropped as :math:`-K h_{\xi\xi}` is), so that the upwind term
    still vanishes with the residual; the weight, along the frame's motion, is the
    same, and the Jacobian gains the keys ``hy`` and ``Iy``."""
    hp, k, delta, J_h, J_I, D, a, P, s2, g, sgn, ta = _upwind_parts(
        h, hx, Ihat, C, slope, frame, size)
    ta_a, ta_D = _upwind_weight_derivatives(D, a, P, s2, sgn, size)
    r = hdot + a * hx + J_I * Ix
    # derivatives of a, D and J_I
    a_h, a_hx, a_I = k * Ihat * delta * 3.75 * hp**0.5, -k * Ihat * 2.5 * hp**1.5, \
        k * delta * 2.5 * hp**1.5
    D_h, D_I = k * Ihat * 2.5 * hp**1.5, k * hp**2.5
    JI_h, JI_hx = k * delta * 2.5 * hp**1.5, -k * hp**2.5
    # the weight's D is clamped at 1e-300: where I < 0 (a P2/Q2 interpolation of the
    # columns' I undershooting next to a jammed column) it does not vary; at I = 0
    # (a jammed column, which I leaves only upwards) the limit from I > 0
    live = Ihat >= 0.0
    wD_h, wD_I = ta_D * np.where(live, D_h, 0.0), ta_D * np.where(live, D_I, 0.0)
    if hy is None:
        jac = {
            "h": (ta_a * a_h + wD_h) * r + ta * (rate + a_h * hx + JI_h * Ix),
            "hx": ta_a * a_hx * r + ta * (a + a_hx * hx + JI_hx * Ix),
            "I": (ta_a * a_I + wD_I) * r + ta * a_I * hx,
            "Ix": ta * J_I,
            "c": -ta_a * r - ta * hx,
        }
        return ta * r, jac
    # the transverse divergence s_y (K_h h_y + K_I I_y), K_h = D_h, K_I = D_I
    sy = -hy
    r = r + sy * (D_h * hy + D_I * Iy)
    K_hh, K_hI = k * Ihat * 3.75 * hp**0.5, k * 2.5 * hp**1.5
    jac = {
        "h": (ta_a * a_h + wD_h) * r + ta * (rate + a_h * hx + JI_h * Ix
                                                   + sy * (K_hh * hy + K_hI * Iy)),
        "hx": ta_a * a_hx * r + ta * (a + a_hx * hx + JI_hx * Ix),
        "hy": ta * (-2.0 * D_h * hy - D_I * Iy),
        "I": (ta_a * a_I + wD_I) * r + ta * (a_I * hx + sy * K_hI * hy),
        "Ix": ta * J_I,
        "Iy": ta * sy * D_I,
        "c": -ta_a * r - ta * hx,
    }
    return ta * r, jac


# -- the paper's surface condition --------------------------------------------------

def surface_residual(hx, rho_top_x, lam2: float):
    r"""Value coefficient, on the surface line, of the term that turns the natural
    condition :math:`\partial_n\rho = 0` into the paper's :math:`\partial_z\rho = 0`.

    On :math:`s = 1` the conormal flux of the weak form is
    :math:`\sqrt{1+h_\xi^2}\,\partial_n\rho = -h_\xi\rho_\xi + (1+h_\xi^2)\rho_s/h`;
    prescribing it as :math:`-h_\xi\,\partial_\xi\rho|_{s=1}` (its value when
    :math:`\partial_z\rho = \rho_s/h = 0`) adds
    :math:`\lambda^2\int_{s=1}\phi\,h_\xi\,\partial_\xi\rho\,d\xi` to the residual."""
    return lam2 * hx * rho_top_x


def surface_jacobian(hx, rho_top_x, lam2: float):
    """``(d/d rho_top_xi, d/d h_xi)`` advection coefficients of :func:`surface_residual`."""
    return lam2 * hx, lam2 * rho_top_x
