r"""Weak forms of the order-parameter equation as pure coefficient functions.

Each form returns the coefficient arrays, at the quadrature points, of the
terms that :class:`~pft_fem.assembly.Assembler` assembles; residual and
Jacobian stand side by side.  The pointwise physics is
:func:`~pft_fem.laws.reaction` and :func:`~pft_fem.laws.reaction_derivative`,
shared by the 1-D steady solver and the 2-D avalanche solver.

Steady chute flow in the scaled coordinate :math:`s = z/h`, multiplied by
``h`` (Eq. 21 with :math:`\lambda = l/d`):

.. math::
    R(\rho; \phi) = \int_0^1 \lambda^2 \rho_s\phi_s
                  + h^2\,[(\rho-1) f(\rho,\delta) - S]\,\phi \; ds = 0,
    \qquad \rho(0) = 1,

with the zero-flux surface condition natural.  ``S`` is an optional source
(manufactured solutions).
"""

from __future__ import annotations

import numpy as np

from ...laws import reaction, reaction_derivative
from ...params import Material

__all__ = ["steady_residual_terms", "steady_jacobian_terms", "steady_dh_terms"]


def steady_residual_terms(rho_q, drho_q, h, delta, m: Material, lam2: float, source_q=None):
    """Coefficients ``(value, grad)`` of the steady residual at the quadrature points."""
    g = reaction(rho_q, delta, m)
    if source_q is not None:
        g = g - source_q
    return h * h * g, lam2 * drho_q


def steady_jacobian_terms(rho_q, h, delta, m: Material, lam2: float):
    """Coefficients ``(mass, diffusion)`` of the Jacobian of the steady residual."""
    return h * h * reaction_derivative(rho_q, delta, m), lam2


def steady_dh_terms(rho_q, h, delta, m: Material, source_q=None, dsource_dh_q=None):
    r"""Value coefficient of :math:`\partial R/\partial h` (for continuation in ``h``)."""
    g = reaction(rho_q, delta, m)
    if source_q is not None:
        g = g - source_q
    out = 2.0 * h * g
    if dsource_dh_q is not None:
        out = out - h * h * dsource_dh_q
    return out


def as_grad(d):
    """(ne, nq) derivative array as the (1, ne, nq) gradient the assembler takes."""
    return np.asarray(d)[None]
