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
eigenvalue found has a negative real part.  Shift-invert finds the eigenvalues nearest
its shift only: further passes, shifted to ``scan_to`` and stepping back towards the
first one, cover the real axis up to ``scan_to`` (:func:`leading_eigenvalues`), so that
an unstable eigenvalue on or near the real axis far from zero is not missed (a complex
pair with a large imaginary part may lie outside every disc: ``stable`` is decided on
the eigenvalues found).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from ..nonlinear import BORDERED, ConvergenceError, splu
from .wave import TravellingWave, TravellingWaveProblem

__all__ = ["Spectrum", "spectrum", "leading_eigenvalues", "MassMode", "mass_mode",
           "EigenvalueError", "ARPACK_RESTARTS"]

#: ARPACK's restarts before a shift-invert pass is tried again with twice the Arnoldi
#: vectors (twice at most).  The transverse spectra of the paper's 32.3 deg wave need
#: at most 11; a pair within 1e-7 of each other, a wave's translation and mass mode,
#: kept one pass of the mu0 = 0.5 Fig. 11 family at 40.5 deg restarting for over 20
#: minutes without a bound.
ARPACK_RESTARTS = 200


class EigenvalueError(ConvergenceError):
    """A shift-invert Arnoldi pass did not converge, with every number of Arnoldi vectors
    it was given (no residual history: ARPACK reports how many eigenvalues converged)."""

    def __init__(self, message: str):
        super().__init__(message)
        self.args = (message,)

    def __str__(self) -> str:
        return self.what


@dataclass
class Spectrum:
    """Leading eigenvalues of a wave's linearization (largest real part first)."""

    eigenvalues: np.ndarray
    vectors: np.ndarray = field(repr=False)
    translation: int | None
    #: change of the excess mass along each eigenvector scaled to a largest thickness
    #: change of 1
    mass_change: np.ndarray = field(repr=False)
    #: ``(shift, radius)`` of each shift-invert pass (:func:`leading_eigenvalues`)
    searched: list = field(default_factory=list)

    @property
    def scanned_to(self) -> float:
        """Every real eigenvalue between the first pass's disc and this one is among those
        found (the right end of the discs, if they join up; else the first disc's)."""
        if not self.searched:
            return float("nan")
        (s0, r0), rest = self.searched[0], self.searched[1:]
        if not rest:
            return s0 + r0
        joined = rest[-1][0] - rest[-1][1] <= s0 + r0
        return rest[0][0] + rest[0][1] if joined else s0 + r0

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


def _nearest(A, M, k, shift, tol, ncv=None, factorize=None, v0=None):
    """The ``k`` eigenvalues of ``sigma M q = A q`` nearest ``shift`` and their vectors
    (shift-invert Arnoldi, ``ncv`` Lanczos vectors, starting vector ``v0``;
    ``factorize``: the LU of ``A - shift M``, default SuperLU with the :data:`BORDERED`
    ordering)."""
    S = (A - shift * M).tocsc()
    lu = factorize(S) if factorize else splu(S, BORDERED)
    op = spla.LinearOperator(A.shape, matvec=lambda v: lu.solve(M @ v), dtype=float)
    n = A.shape[0]
    ncv = ncv or min(n - 1, max(2 * k + 1, 20))  # ARPACK's default
    tried = []
    while True:
        try:
            nu, V = spla.eigs(op, k=k, which="LM", tol=tol, ncv=ncv, v0=v0,
                              maxiter=ARPACK_RESTARTS)
            return shift + 1.0 / nu, V
        except spla.ArpackNoConvergence as e:
            tried.append(f"{len(e.eigenvalues)} with {ncv} vectors")
        if len(tried) == 3 or ncv >= n - 1:  # with 1, 2 and 4 times the vectors
            raise EigenvalueError(
                f"the {k} eigenvalues nearest {shift:.4g} not found to {tol:.0e} within "
                f"{ARPACK_RESTARTS} restarts of ARPACK (converged: {', '.join(tried)})")
        ncv = min(n - 1, 2 * ncv)


def already_found(lam, V, mu, v, rtol=1e-5, parallel=1e-3):
    """Whether the eigenpair ``(mu, v)`` of a later pass is one of ``(lam, V)`` already
    found: an eigenvalue within ``rtol`` (relative, at least absolute) whose vector is
    parallel to ``v`` to ``parallel``, or an eigenvalue equal to 1e-8.  Near-zero
    eigenvalues of a nearly defective pair (a wave's translation and its mass mode)
    come back from a pass shifted far away with errors of 1e-8 and more; their vectors
    tell them apart from a second eigenvalue nearby."""
    d = np.abs(lam - mu)
    scale = max(1.0, abs(mu))
    if np.any(d <= 1e-8 * scale):
        return True
    for j in np.nonzero(d <= rtol * scale)[0]:
        cos = abs(np.vdot(V[:, j], v)) / (np.linalg.norm(V[:, j]) * np.linalg.norm(v))
        if cos > 1.0 - parallel:
            return True
    return False


def leading_eigenvalues(A, M, k: int = 10, shift: float = 0.01, tol: float = 1e-10,
                        scan_to: float = 0.0, k_scan: int = 2, max_passes: int = 8,
                        factorize=None, ncv=None, v0=None):
    r"""Eigenvalues of :math:`\sigma M q = A q`: the ``k`` nearest ``shift``, then those
    of further shift-invert passes that cover the real axis up to ``scan_to``.

    The nearest-``shift`` pass alone sees only its disc: an unstable eigenvalue farther
    from the shift than the ``k``-th nearest one is missed (the upper mu0 = 0.5 wave on a
    bed at h_stop, docs/results/joint_fit.md, has +0.55 on the joint fit's mesh, outside
    the disc of radius 0.04 of its 10 nearest ones).  Each further pass is shifted to the
    right end ``b`` of the stretch of the real axis not yet covered, ``[a, b]`` (first
    ``b = scan_to``), and finds the ``k_scan`` eigenvalues nearest ``b`` (a shift far
    right of a cluster separates them well: an
    eigenvalue between it and the cluster is found in a few Arnoldi steps); its disc,
    of radius ``r`` the distance of the farthest of them, covers ``[b - r, b + r]``, and
    the next pass is shifted to ``b - r`` until ``b - r <= a`` (at most ``max_passes``).
    Returns ``(eigenvalues, vectors, searched)``, ``searched`` the ``(shift, radius)`` of
    each pass, in order; every eigenvalue inside the discs is among those returned.
    ``factorize``, and the first pass's ``ncv`` and ``v0``: as in :func:`_nearest`."""
    lam, V = _nearest(A, M, k, shift, tol, ncv=ncv, factorize=factorize, v0=v0)
    searched = [(float(shift), float(np.max(np.abs(lam - shift))))]
    a, b = shift + searched[0][1], scan_to
    while b > a and len(searched) <= max_passes:
        ls, Vs = _nearest(A, M, k_scan, b, max(tol, 1e-8),
                          ncv=min(A.shape[0] - 1, max(4 * k_scan + 1, 20)),
                          factorize=factorize)
        r = float(np.max(np.abs(ls - b)))
        searched.append((float(b), r))
        new = [i for i in range(len(ls)) if not already_found(lam, V, ls[i], Vs[:, i])]
        if new:
            lam, V = np.concatenate([lam, ls[new]]), np.concatenate([V, Vs[:, new]], axis=1)
        b -= max(r, 1e-6 * (1.0 + abs(b)))
    return lam, V, searched


def spectrum(twp: TravellingWaveProblem, wave: TravellingWave, k: int = 10,
             shift: float = 0.01, tol: float = 1e-10, scan_to: float = 0.0) -> Spectrum:
    """The ``k`` eigenvalues nearest ``shift`` and, up to ``scan_to``, those to their
    right (:func:`leading_eigenvalues`; see the module docstring)."""
    J0 = twp.steady_jacobian(wave.rho, wave.h, wave.speed)
    M = (twp.steady_jacobian(wave.rho, wave.h, wave.speed, rate=1.0) - J0).tocsc()
    A = -J0
    lam, V, searched = leading_eigenvalues(A, M, k, shift, tol, scan_to,
                                           factorize=twp.lu_of)
    order = np.argsort(-lam.real)
    lam, V = lam[order], V[:, order]
    N, nc = twp.N, twp.nc
    dh = V[N: N + nc]
    big = dh[np.argmax(np.abs(dh), axis=0), np.arange(V.shape[1])]
    mass = np.real(twp.weights @ (dh / big))
    near = np.nonzero(np.abs(lam) < 1e-7)[0]
    trans = int(near[np.argmin(np.abs(lam[near]))]) if near.size else None
    return Spectrum(lam, V, trans, mass, searched)


@dataclass(frozen=True)
class MassMode:
    r"""The family's slope in the excess mass at a wave, and the quasi-static growth
    rate of a mass perturbation on the wave's bed.

    A wave of excess mass :math:`M + \delta M` on the bed of the wave of mass
    :math:`M` lays down, at first, the bed of its own family member,
    :math:`h_{bed}(M + \delta M)`, while :math:`h_{bed}(M)` enters ahead; its mass
    then changes at :math:`\dot{\delta M} = c\,(h_{bed}(M) - h_{bed}(M + \delta M))`,
    i.e. at the rate :math:`\sigma_{qs} = -c\,dh_{bed}/dM` (``rate``).  Where the
    family's bed falls as its mass grows, a heavier wave grows and a lighter one decays:
    the wave is unstable on its bed through its mass.  Its sign held on every front
    resolution tried (its value moves, e.g. by 25 % between 0.25- and 0.125-grain fronts
    where it is small), unlike the eigenvalues near zero, which come as a nearly
    defective pair with the translation and scatter with the front's columns
    (docs/results/travelling_waves_methods.md, "The mass mode"); time-dependent runs give
    the same sign and, at 32.3 deg (mu0 = 2), a late
    rate about half of ``rate`` (its deposit adjusts part of the way), at 35.25 deg
    within 5-15 %."""

    dh_bed_dM: float
    dspeed_dM: float
    speed: float

    @property
    def rate(self) -> float:
        r"""The quasi-static growth rate :math:`-c\,dh_{bed}/dM` (per time unit)."""
        return -self.speed * self.dh_bed_dM

    @property
    def stable(self) -> bool | None:
        """Whether a mass perturbation decays (None if the rate is not finite)."""
        return bool(self.rate < 0.0) if math.isfinite(self.rate) else None


#: the relative correction below which iterative refinement with the exact Jacobian's own
#: LU has reached round-off once the corrections no longer halve (measured: 1e-11 on the
#: µ0 = 0.5 family past its fold with 0.25-grain front columns, 1e-12 or less before)
ROUNDOFF_FLOOR = 1e-9


def mass_mode(twp: TravellingWaveProblem, wave: TravellingWave, lu=None,
              refinements: int = 10, rtol: float = 1e-12) -> MassMode:
    """:class:`MassMode` of ``wave``: the derivative of the wave (its bed and speed) in
    its excess mass at fixed parameters, from one linear solve with the Jacobian of the
    fixed-mass problem (bordered by the phase and mass rows).

    The phase row is ``twp``'s if the wave meets its condition (a wave ``twp`` solved);
    else it is put at the wave's own front (the column nearest
    ``h = h_bed + threshold``): on a graded mesh the discrete translation changes the
    mass a little, so the derivative is that of the family with its front held at that
    column, and a phase column away from the front gives another (or a singular)
    system.  ``lu``: a factorization of a nearby Jacobian of that problem (e.g.
    ``twp.last_lu`` after a fixed-mass solve), used with iterative refinement against the
    exact Jacobian (until a correction is below ``rtol`` of the solution: the system's
    condition, about 1e7, makes a small residual alone no test), and replaced by a fresh
    one if ``refinements`` corrections do not get there.  With the fresh LU (of the
    Jacobian itself) the solve is also accepted where the corrections stop halving below
    :data:`ROUNDOFF_FLOOR` of the solution: the round-off floor of an ill-conditioned
    system, which ``rtol`` may lie under.  Raises
    :class:`~pft_fem.nonlinear.ConvergenceError` if the fresh one does not either (a
    fold of the family in the mass, where the system is singular)."""
    from ..avalanche.frame import front_position

    pc = twp.phase_col
    if abs(wave.h[pc] - wave.h_bed - twp.threshold) > 1e-8 * (1.0 + abs(wave.h_bed)):
        xf = front_position(wave.problem.ref.x_col, wave.h, wave.h_bed, twp.threshold)
        if not math.isfinite(xf):
            raise ConvergenceError("mass mode: the wave has no front (h = h_bed + "
                                   f"{twp.threshold:g} is not crossed)")
        pc = int(np.argmin(np.abs(wave.problem.ref.x_col - xf)))
    tm = twp
    if twp.fixed != "excess_mass" or twp.problem is not wave.problem or pc != twp.phase_col:
        mass = float(twp.weights @ (wave.h - wave.h_bed))
        tm = TravellingWaveProblem(wave.problem, None, twp.threshold, "excess_mass", mass)
        tm.phase_col = pc
        lu = None
    x = tm.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
    A = tm.jacobian(x)
    b = np.zeros(A.shape[0])
    b[-1] = 1.0  # the mass row is W (h - h_bed) - M: A dx/dM = e_last
    history, why = [], ""
    for fresh in ((False, True) if lu is not None else (True,)):
        try:
            if fresh:
                lu = tm.lu_of(A)
            y, last = lu.solve(b), math.inf
            for _ in range(refinements):
                r = b - A @ y
                history.append(float(np.max(np.abs(r))))
                dy = lu.solve(r)
                y = y + dy
                rel = float(np.max(np.abs(dy)) / np.max(np.abs(y)))
                if rel <= rtol or (fresh and rel <= ROUNDOFF_FLOOR and rel >= 0.5 * last):
                    return MassMode(float(y[-1]), float(y[tm.N + tm.nc]), float(wave.speed))
                last = rel
        except (ValueError, RuntimeError) as e:  # a factorization of another size; singular
            history.append(math.inf)
            why = f" ({type(e).__name__}: {e})"
    raise ConvergenceError("mass mode: the linear solve with the fixed-mass Jacobian did not "
                           f"converge{why} -- a fold of the family in the mass?", history)
