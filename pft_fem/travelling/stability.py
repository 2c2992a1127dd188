r"""Spectral stability of a travelling wave.

A perturbation :math:`e^{\sigma t}\,q` of the wave, in the frame moving with the
wave's speed, obeys the linearized co-moving equations
:math:`\sigma\,M q = -J q`, with ``J`` the exact Jacobian of the steady residual and
``M`` the coefficient of the time derivatives (the order parameter's ``T h`` mass,
its coupling to :math:`\dot h` through the mesh velocity, the thickness mass and the
time derivative in the upwind term; zero in the Dirichlet rows, whose eigenvalues
are infinite).  The leading eigenvalues (largest real part) are found by
shift-invert Arnoldi (ARPACK through ``scipy.sparse.linalg.eigs``) on
:math:`(-J - \sigma_0 M)^{-1} M`, whose largest eigenvalues :math:`\nu` give
:math:`\sigma = \sigma_0 + 1/\nu`: the eigenvalues nearest the shift
:math:`\sigma_0`, a little right of zero, where an instability would be.

The **translation mode** (:math:`\sigma = 0`) is the neutral direction that the
phase condition of the travelling-wave problem removes: the unbordered Jacobian is
singular to round-off (measured :math:`|\sigma| \approx 10^{-14}`), the bordered one
is not.  Its eigenvector is the discrete counterpart of the shift
:math:`\partial_\xi(\rho, h)`, not a finite-difference derivative of the wave (at the
steep front, two to four columns wide, :math:`|J\,\partial_\xi q| / |\partial_\xi q|`
is 0.05–0.15 of the Jacobian's scale).  It is identified by
:math:`|\sigma| < 10^{-7}` and excluded.  The wave is *stable* when every other
eigenvalue found has a negative real part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from ..nonlinear import BORDERED, splu
from .wave import TravellingWave, TravellingWaveProblem

__all__ = ["Spectrum", "spectrum"]


@dataclass
class Spectrum:
    """Leading eigenvalues of a wave's linearization (largest real part first)."""

    eigenvalues: np.ndarray
    vectors: np.ndarray = field(repr=False)
    translation: int | None
    #: change of the excess mass along each eigenvector scaled to a largest thickness
    #: change of 1
    mass_change: np.ndarray = field(repr=False)

    @property
    def others(self):
        """Indices of the eigenvalues other than the translation mode's."""
        return [i for i in range(len(self.eigenvalues)) if i != self.translation]

    @property
    def growth_rate(self) -> float:
        """Largest real part of the eigenvalues other than the translation mode's."""
        o = self.others
        return float(np.max(self.eigenvalues[o].real)) if o else float("nan")

    @property
    def stable(self) -> bool:
        return self.growth_rate < 0.0

    def leading_mode(self):
        """``(eigenvalue, eigenvector)`` of the largest real part besides translation."""
        o = self.others
        i = o[int(np.argmax(self.eigenvalues[o].real))]
        return self.eigenvalues[i], self.vectors[:, i]


def spectrum(twp: TravellingWaveProblem, wave: TravellingWave, k: int = 10,
             shift: float = 0.01, tol: float = 1e-10) -> Spectrum:
    """The ``k`` eigenvalues nearest ``shift`` (see the module docstring)."""
    J0 = twp.steady_jacobian(wave.rho, wave.h, wave.speed)
    M = (twp.steady_jacobian(wave.rho, wave.h, wave.speed, rate=1.0) - J0).tocsc()
    A = -J0
    lu = splu((A - shift * M).tocsc(), BORDERED)
    op = spla.LinearOperator(A.shape, matvec=lambda v: lu.solve(M @ v), dtype=float)
    nu, V = spla.eigs(op, k=k, which="LM", tol=tol)
    lam = shift + 1.0 / nu
    order = np.argsort(-lam.real)
    lam, V = lam[order], V[:, order]
    N, nc = twp.N, twp.nc
    dh = V[N: N + nc]
    big = dh[np.argmax(np.abs(dh), axis=0), np.arange(V.shape[1])]
    mass = np.real(twp.weights @ (dh / big))
    near = np.nonzero(np.abs(lam) < 1e-7)[0]
    trans = int(near[np.argmin(np.abs(lam[near]))]) if near.size else None
    return Spectrum(lam, V, trans, mass)
