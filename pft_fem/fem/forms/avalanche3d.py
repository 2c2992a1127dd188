r"""The 3-D avalanche equations (x down the slope, y across it) as pure pointwise forms.

The plain generalization of the paper's lubrication closure (``model.md``, "Three
dimensions"; nothing here is in the paper).  On the reference domain
:math:`(\xi, y, s)`, :math:`z = s\,h(\xi, y, t)`, in a frame moving down the slope with
speed ``c``, the local slope vector is :math:`\mathbf s = (\delta_0 - h_\xi, -h_y)`,
:math:`\delta = |\mathbf s|`, the horizontal velocity is parallel to it,
:math:`\mathbf v_\parallel = \mathbf s\,G(z)`, and so are the stream function
:math:`\boldsymbol\psi = \int_0^z \mathbf v_\parallel\,dz' = \mathbf s\,\Phi` and the flux
:math:`\mathbf J = \mathbf s\,K`, with, per unit slope,

.. math:: \Phi = \frac{C}{\delta_0}h^{5/2}\Psi(s), \qquad K = \frac{C}{\delta_0}h^{5/2}\hat I

(the 2-D model's column integrals: in 2-D :math:`\psi = (\delta_0 - h_\xi)\Phi`,
:math:`J = (\delta_0 - h_\xi)K`, Eq. 31).  The order-parameter equation multiplied by
the Jacobian ``h`` of the map has the weak form

.. math::
    \int \big[T(\dot\rho + (v_x - c)\rho_\xi + v_y\rho_y + W\rho_s) + (\rho - 1)f(\rho,
    \delta)\big]\phi\,h + \lambda^2\,\hat\nabla\phi^{\mathsf T} A\,\hat\nabla\rho = 0,

    A = h\,B^{\mathsf T}B, \quad B = \begin{pmatrix}1 & 0 & -s h_\xi/h\\ 0 & 1 & -s h_y/h
    \\ 0 & 0 & 1/h\end{pmatrix}, \qquad
    W = -\big(\partial_\xi\psi_x|_s + \partial_y\psi_y|_s + s(\dot h - c\,h_\xi)\big)/h,

(``W`` from incompressibility, :math:`v_z(0) = 0`: the terms :math:`s h_\xi v_x` and
:math:`s h_y v_y` of :math:`\partial_x\psi_x|_z`, :math:`\partial_y\psi_y|_z` cancel those
of the mesh's slope), and the thickness equation in conservation form
:math:`\int \dot h\,\phi - (J_x - c\,h)\phi_\xi - J_y\phi_y = 0`.  With
:math:`h_y = \rho_y = 0` every term is the 2-D one of :mod:`pft_fem.fem.forms.avalanche`
(``tests/test_transverse.py`` checks it term by term).

**One Fourier mode.**  About a state uniform in ``y`` (the 2-D solution:
:math:`h_y = \rho_y = \psi_y = v_y = J_y = 0`), a perturbation
:math:`(\rho_1, h_1)\,e^{i k y}` changes, to first order, only the terms that carry a
``y``-derivative: :math:`\delta` does not change (:math:`\partial\delta/\partial h_y =
-s_y/\delta = 0`), nor :math:`v_y\rho_y`.  A weak term :math:`\int g_y\phi_y` with
:math:`g_{y,1} = a\,\partial_y u_1` gives :math:`k^2 a\,u_1\phi` (the test function's
:math:`\partial_y = -i k` of the conjugate mode), a value term
:math:`b\,\partial_y\psi_{y,1}` with :math:`\psi_{y,1} = c\,\partial_y h_1` gives
:math:`-k^2 b c\,h_1\phi`.  So the linearization for one mode is the 2-D Jacobian plus
:math:`k^2` times the coefficients of :func:`transverse_rho_terms` and
:func:`transverse_h_terms`, which are these derivatives of :func:`rho_residual3d` and
:func:`h_residual3d` (:func:`rho_y_derivatives`, :func:`h_y_derivatives`) at the
``y``-uniform state: the transverse diffusion of rho, the mesh's stretching under it, the
transverse stream function in ``W``, and the transverse flux (a diffusion of ``h``).  All
are real and even in ``k``: so is the operator, and :math:`\sigma(k)` is real or comes in
conjugate pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...laws import reaction, reaction_derivative
from ...params import Material

__all__ = [
    "Fields3D",
    "local_slope",
    "metric3d",
    "contravariant_velocity3d",
    "rho_residual3d",
    "flux3d",
    "h_residual3d",
    "rho_jacobian_rho3d",
    "rho_jacobian_h3d",
    "rho_jacobian_velocity3d",
    "h_jacobian3d",
    "surface_residual3d",
    "surface_jacobian3d",
    "rho_y_derivatives",
    "h_y_derivatives",
    "transverse_rho_terms",
    "transverse_h_terms",
]


@dataclass
class Fields3D:
    """What the 3-D rho equation needs at the quadrature points: as
    :class:`~pft_fem.fem.forms.avalanche.Fields` with ``hy`` (the thickness's transverse
    slope), ``vy`` (the transverse velocity) and ``W`` the 3-D contravariant velocity."""

    h: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    hdot: np.ndarray
    delta: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    W: np.ndarray
    s: np.ndarray
    rate: float
    rho_rest: np.ndarray
    frame: float = 0.0


def local_slope(hx, hy, slope: float):
    r"""The slope vector :math:`(\delta_0 - h_\xi, -h_y)` and its length :math:`\delta`."""
    sx, sy = slope - hx, -hy
    return sx, sy, np.hypot(sx, sy)


def metric3d(h, hx, hy, s):
    r"""Entries ``(A11, A12, A13, A22, A23, A33)`` of the mapped diffusion tensor
    :math:`h\,B^{\mathsf T}B` (``A12 = 0``)."""
    zero = np.zeros(np.broadcast(h, hx, hy, s).shape)
    return (h + zero, zero, -s * hx + zero, h + zero, -s * hy + zero,
            (1.0 + (s * hx) ** 2 + (s * hy) ** 2) / h)


def contravariant_velocity3d(psi_x_x, psi_y_y, s, hdot, hx, h, frame=0.0):
    r""":math:`W = -(\partial_\xi\psi_x|_s + \partial_y\psi_y|_s + s(\dot h - c\,h_\xi))/h`."""
    return -(psi_x_x + psi_y_y + s * (hdot - frame * hx)) / h


def rho_residual3d(r, rx, ry, rs, F: Fields3D, m: Material, T: float, lam2: float):
    """``(value, (grad_x, grad_y, grad_s))`` coefficients of the 3-D rho residual."""
    rdot = F.rate * r + F.rho_rest
    val = F.h * (T * (rdot + (F.vx - F.frame) * rx + F.vy * ry + F.W * rs)
                 + reaction(r, F.delta, m))
    A11, A12, A13, A22, A23, A33 = metric3d(F.h, F.hx, F.hy, F.s)
    return val, (lam2 * (A11 * rx + A12 * ry + A13 * rs),
                 lam2 * (A12 * rx + A22 * ry + A23 * rs),
                 lam2 * (A13 * rx + A23 * ry + A33 * rs))


def flux3d(h, hx, hy, Ihat, C: float, slope: float):
    r"""The flux :math:`\mathbf J = K\,\mathbf s`, :math:`K = (C/\delta_0)\hat I h^{5/2}`:
    ``(J_x, J_y, K)``."""
    K = C / slope * Ihat * np.maximum(h, 0.0) ** 2.5
    sx, sy, _ = local_slope(hx, hy, slope)
    return K * sx, K * sy, K


def h_residual3d(hdot, Jx, Jy, h, frame: float = 0.0):
    """``(value, (grad_x, grad_y))`` coefficients of the 3-D thickness residual."""
    return hdot, (-(Jx - frame * h), -Jy)


def rho_jacobian_rho3d(r, F: Fields3D, m: Material, T: float, lam2: float) -> dict:
    """Derivative of :func:`rho_residual3d` with respect to rho (velocity held fixed)."""
    A11, A12, A13, A22, A23, A33 = metric3d(F.h, F.hx, F.hy, F.s)
    return {
        "mass": F.h * (T * F.rate + reaction_derivative(r, F.delta, m)),
        "advection": T * F.h * np.stack([F.vx - F.frame, F.vy, F.W]),
        "diffusion": lam2 * np.array([[A11, A12, A13], [A12, A22, A23], [A13, A23, A33]]),
    }


def rho_jacobian_h3d(r, rx, ry, rs, F: Fields3D, m: Material, T: float, lam2: float) -> dict:
    r"""Derivative of :func:`rho_residual3d` with respect to the thickness field through the
    geometry (``h``, its two slopes, the mesh velocity :math:`s\dot h` and the frame term
    of ``W``), the trial field constant in ``s``.  With :math:`hW = -(\partial_\xi\psi_x
    + \partial_y\psi_y + s(\dot h - c h_\xi))` the value is :math:`hT(\dot\rho + (v_x -
    c)\rho_\xi + v_y\rho_y) - T\rho_s(\ldots) + h(\rho - 1)f`; the local slope and the
    velocity are separate (:func:`~pft_fem.fem.forms.avalanche.rho_jacobian_delta`,
    :func:`rho_jacobian_velocity3d`).  Keys as :func:`rho_jacobian_rho3d`'s; the
    ``diffusion`` entry ``[a, b]`` is the gradient test ``a`` against the trial's slope
    ``b`` (``b = 2``, along ``s``, is zero)."""
    s, hx, hy, hq = F.s, F.hx, F.hy, F.h
    rdot = F.rate * r + F.rho_rest
    out = {
        "mass": (T * (rdot + (F.vx - F.frame) * rx + F.vy * ry) + reaction(r, F.delta, m)
                 - F.rate * T * s * rs),
        "test_gradient": lam2 * np.stack([rx, ry, -(1.0 + (s * hx) ** 2 + (s * hy) ** 2)
                                          / hq**2 * rs]),
    }
    D = np.zeros((3, 3) + np.shape(s))
    D[0, 0] = -lam2 * s * rs
    D[1, 1] = -lam2 * s * rs
    D[2, 0] = lam2 * (-s * rx + 2.0 * s * s * hx * rs / hq)
    D[2, 1] = lam2 * (-s * ry + 2.0 * s * s * hy * rs / hq)
    out["diffusion"] = D
    if F.frame:
        zero = np.zeros_like(rs)
        out["advection"] = np.stack([T * s * F.frame * rs, zero, zero])
    return out


def rho_jacobian_velocity3d(rx, ry, rs, F: Fields3D, T: float):
    r"""Coefficients of a change of the velocity in :func:`rho_residual3d`:
    ``(mass of v_x, mass of v_y, advection of psi_x, advection of psi_y)`` -- the values
    :math:`v_x, v_y` and, through ``W``, the divergence of the stream function."""
    zero = np.zeros_like(rs)
    return (T * F.h * rx, T * F.h * ry, np.stack([-T * rs, zero, zero]),
            np.stack([zero, -T * rs, zero]))


def h_jacobian3d(rate, K, K_h, sx, sy, frame: float = 0.0) -> dict:
    r"""Derivative of :func:`h_residual3d` with respect to ``h`` (:math:`\mathbf J = K\mathbf
    s`, ``K_h`` its derivative in ``h``): the time term, the flux's value dependence
    (gradient test) and its slope dependence, an isotropic diffusion ``K``."""
    return {"mass": rate, "test_gradient": -np.stack([K_h * sx - frame, K_h * sy]),
            "diffusion": K}


def surface_residual3d(hx, hy, top_x, top_y, lam2: float):
    r"""The 3-D :func:`~pft_fem.fem.forms.avalanche.surface_residual`: on :math:`s = 1` the
    conormal flux of the weak form is :math:`-h_\xi\rho_\xi - h_y\rho_y + (1 + |\nabla
    h|^2)\rho_s/h`; prescribing it as its value at :math:`\partial_z\rho = 0` adds
    :math:`\lambda^2\int_{s=1}\phi\,(h_\xi\rho_\xi + h_y\rho_y)`."""
    return lam2 * (hx * top_x + hy * top_y)


def surface_jacobian3d(hx, hy, top_x, top_y, lam2: float):
    """``(d/d rho_top, d/d h)`` advection coefficients (bed gradients x, y) of
    :func:`surface_residual3d`."""
    return lam2 * np.stack([hx, hy]), lam2 * np.stack([top_x, top_y])


def rho_y_derivatives(rs, F: Fields3D, T: float, lam2: float):
    r"""Derivatives of :func:`rho_residual3d`'s coefficients in its transverse arguments:
    ``(dgy_dry, dgy_dhy, dval_dpsiyy)`` -- :math:`\partial g_y/\partial\rho_y = \lambda^2
    A_{22}`, :math:`\partial g_y/\partial h_y = \lambda^2\,\partial A_{23}/\partial h_y\,
    \rho_s` (at :math:`\rho_y = 0`), :math:`\partial\,\mathrm{value}/\partial(\partial_y
    \psi_y) = h\,T\rho_s\,\partial W/\partial(\partial_y\psi_y) = -T\rho_s`."""
    return lam2 * F.h, -lam2 * F.s * rs, -T * rs


def h_y_derivatives(K):
    r""":math:`\partial g_y/\partial h_y` of :func:`h_residual3d` (:math:`g_y = -J_y =
    K h_y`): ``K``."""
    return K


def transverse_rho_terms(rs, F: Fields3D, T: float, lam2: float) -> dict:
    r"""The :math:`k^2` coefficients of one Fourier mode in the rho equation, from
    :func:`rho_y_derivatives` at a ``y``-uniform state, as mass terms (value test):
    ``rho`` of the rho trial, ``h`` of the thickness trial, and ``stream`` of the field
    :math:`\Phi h_1` (``Phi`` the stream function per unit slope at the dofs: the
    transverse stream function is :math:`\psi_{y,1} = -\Phi\,\partial_y h_1`, and
    :math:`b\,\partial_y\psi_{y,1} = k^2 b\,\Phi h_1`)."""
    dgy_dry, dgy_dhy, dval_dpsi = rho_y_derivatives(rs, F, T, lam2)
    return {"rho": dgy_dry, "h": dgy_dhy, "stream": dval_dpsi}


def transverse_h_terms(K, upwind=None) -> dict:
    r"""The :math:`k^2` coefficients of one Fourier mode in the thickness equation:
    ``mass`` from :func:`h_y_derivatives` (the transverse flux, a diffusion of ``h``)
    and, with ``upwind`` the streamline-upwind weight :math:`\tau a` of the 2-D form
    (:func:`~pft_fem.fem.forms.avalanche.h_supg`), its ``test_gradient``: the
    transverse divergence :math:`\partial_y J_{y,1} = k^2 K h_1` in the upwind residual
    (so that it vanishes with the residual, as in 2-D)."""
    out = {"mass": h_y_derivatives(K)}
    if upwind is not None:
        out["test_gradient"] = (upwind * K)[None]  # (d = 1, elements, points)
    return out
