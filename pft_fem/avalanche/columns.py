r"""Column integrals on the tensor grid of degrees of freedom (Eqs. 27, 31).

In the scaled coordinate :math:`s = z/h` of a column,

.. math::
    v_x(s) = C\,\frac{\delta}{\delta_0}\,h^{3/2}\,Q(s), \quad
    Q(s) = \int_0^s q\sqrt{1-\sigma}\,d\sigma, \qquad
    \psi(s) = \int_0^z v_x\,dz' = C\,\frac{\delta}{\delta_0}\,h^{5/2}\,\Psi(s),
    \quad \Psi(s) = \int_0^s q\sqrt{1-\sigma}\,(s-\sigma)\,d\sigma,

with :math:`C = \sin\varphi_0/(\mu_0\sqrt{\cos\varphi_0})`, and the flux of
Eq. (31) is :math:`J = \psi(1) = C(\delta/\delta_0)h^{5/2}\hat I`,
:math:`\hat I = \int_0^1 q(1-\sigma)^{3/2}d\sigma`.

``q(rho)`` at the levels of a column is interpolated by the column's 1-D
Lagrange polynomials (degree of the mesh) and the weights are integrated
exactly (Gauss-Jacobi on the top element for the :math:`\sqrt{1-\sigma}`
end-point singularity), so :math:`Q`, :math:`\Psi` and :math:`\hat I` are
linear maps of the nodal ``q`` values, applied to all columns at once as
matrix products.
"""

from __future__ import annotations

import numpy as np
from scipy.special import roots_jacobi

__all__ = ["ColumnWeights"]


def _lagrange(nodes, x):
    """Lagrange basis on ``nodes`` evaluated at ``x``: shape (len(x), len(nodes))."""
    out = np.ones((len(x), len(nodes)))
    for j, xj in enumerate(nodes):
        for m, xm in enumerate(nodes):
            if m != j:
                out[:, j] *= (x - xm) / (xj - xm)
    return out


def _moments(nodes, a, b, weight_power, extra_power=0, top=False, n=24):
    r""":math:`\int_a^b \ell_j(\sigma)\,\sigma^{extra}(1-\sigma)^{p}\,d\sigma` for each
    Lagrange basis function on ``nodes``; exact Gauss-Jacobi when ``b = 1``."""
    if top and abs(b - 1.0) < 1e-14:
        x, w = roots_jacobi(n, weight_power, 0.0)
        sig = a + (1.0 - a) * (1.0 + x) / 2.0
        w = w * ((1.0 - a) / 2.0) ** (weight_power + 1.0)
        f = sig**extra_power
    else:
        x, w = np.polynomial.legendre.leggauss(n)
        sig = 0.5 * (a + b) + 0.5 * (b - a) * x
        w = w * 0.5 * (b - a)
        f = sig**extra_power * (1.0 - sig) ** weight_power
    L = _lagrange(nodes, sig)
    return (w * f) @ L


class ColumnWeights:
    """Linear maps from nodal ``q`` on the levels of a column to ``Q``, ``Psi``, ``I``.

    Parameters
    ----------
    s_lev
        Levels of the dof grid, ``0 = s_0 < ... < s_M = 1``.
    degree
        1 (elements ``[s_k, s_{k+1}]``) or 2 (``[s_{2j}, s_{2j+2}]`` with the
        midpoint level in between).
    """

    def __init__(self, s_lev, degree: int):
        s = np.asarray(s_lev, dtype=float)
        M = len(s) - 1
        if degree == 2 and M % 2:
            raise ValueError("P2 column needs an even number of level intervals")
        step = degree
        nlev = M + 1
        Wq = np.zeros((nlev, nlev))  # Q(s_k) = Wq[k] @ q
        Vq = np.zeros((nlev, nlev))  # int_0^{s_k} q sigma sqrt(1-sigma) = Vq[k] @ q
        F = np.zeros(nlev)
        cumW = np.zeros(nlev)
        cumV = np.zeros(nlev)
        for e0 in range(0, M, step):
            idx = np.arange(e0, e0 + step + 1)
            nodes = s[idx]
            a, b = nodes[0], nodes[-1]
            top = e0 + step == M
            mW = _moments(nodes, a, b, 0.5, 0, top)
            mV = _moments(nodes, a, b, 0.5, 1, top)
            F[idx] += _moments(nodes, a, b, 1.5, 0, top)
            # interior levels of this element (P2 midpoint): partial integrals
            for k in idx[1:-1]:
                Wq[k] = cumW
                Vq[k] = cumV
                Wq[k, idx] += _moments(nodes, a, s[k], 0.5, 0, False)
                Vq[k, idx] += _moments(nodes, a, s[k], 0.5, 1, False)
            cumW = cumW.copy()
            cumV = cumV.copy()
            cumW[idx] += mW
            cumV[idx] += mV
            Wq[idx[-1]] = cumW
            Vq[idx[-1]] = cumV
        self.s = s
        self.Q = Wq
        self.Psi = s[:, None] * Wq - Vq
        self.I = F

    def apply(self, q_grid):
        """``(Q, Psi, I)`` for ``q_grid`` of shape ``(ncol, nlev)``."""
        return q_grid @ self.Q.T, q_grid @ self.Psi.T, q_grid @ self.I
