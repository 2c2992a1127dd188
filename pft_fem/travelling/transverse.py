r"""Transverse stability of a travelling wave: perturbations across the slope.

A 2-D travelling wave :math:`(\rho_0(\xi, s), h_0(\xi), c)` is a solution of the 3-D
model uniform in ``y``.  A perturbation :math:`(\rho_1(\xi, s), h_1(\xi))\,e^{iky +
\sigma t}` obeys, to first order,

.. math:: \sigma\,M q = -\big(J_0 + k^2 J_2\big)\,q,

``J_0`` and ``M`` the 2-D wave's Jacobian and mass (:mod:`.spectrum`), ``J_2`` the
:math:`k^2` terms of the 3-D forms for one Fourier mode
(:func:`~pft_fem.fem.forms.avalanche3d.transverse_rho_terms`,
:func:`~pft_fem.fem.forms.avalanche3d.transverse_h_terms`) assembled on the wave's mesh:
the transverse diffusion of rho, the stretching of the mesh under it, the transverse
stream function's share of the vertical velocity (incompressibility), and the
transverse flux, a diffusion of ``h`` with coefficient
:math:`K = (C/\delta_0)\hat I h^{5/2}`.  The operator is real and even in ``k``; at
``k = 0`` it is the 2-D one (the translation mode at 0, the mass mode).

At ``k > 0`` no mode is neutral: the translation mode becomes the **bending mode** of
the front (a front shifted by an amount varying across the slope), whose rate is
:math:`\sigma_b(k) = -D_b k^2 + O(k^4)`.  Its coefficient :math:`D_b` is
first-order perturbation theory of the zero eigenvalue,
:math:`D_b = w^{\mathsf T} J_2 v / w^{\mathsf T} M v` with ``v`` the translation
mode and ``w`` the left null vector of ``J_0`` (:func:`bending_coefficient`, an
independent computation the tests compare the eigenvalues with): a negative
:math:`D_b` is a straight front that is unstable to long transverse waves (fingers),
a positive one a front that straightens.

:func:`transverse_spectrum` computes the leading eigenvalues at each ``k`` with
:func:`~pft_fem.travelling.spectrum.leading_eigenvalues` (one factorization per ``k``
of the same sparsity pattern) and follows the bending branch from ``k = 0`` by the
overlap of its eigenvectors with the previous wavenumber's (lost where that overlap falls
below :data:`MIN_OVERLAP`: steps in ``k`` too large to follow it; the branch's rate is
then NaN).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..fem.forms import avalanche3d as forms3d
from ..params import ParameterError
from .spectrum import EigenvalueError, leading_eigenvalues
from .wave import TravellingWave, TravellingWaveProblem

__all__ = ["TransverseOperator", "TransverseSpectrum", "TransverseResult", "transverse_operator",
           "transverse_spectrum", "bending_coefficient", "band", "analyse", "ROW_NAN",
           "PERTURBATION_RTOL", "CHECK_K"]

#: the largest wavenumber (1/grain) a transverse analysis accepts: a wavelength of 2 grains
K_MAX = math.pi
#: the overlap |v_k . v_prev| (unit vectors) with which the bending branch is followed
#: from one wavenumber to the next: measured 0.999 for steps of 0.035 on the small test
#: wave, the next mode's 0.86 (the operator is far from normal); a smaller one halves the
#: step (at most FOLLOW_DEPTH times), and the branch is lost (NaN from there) if that
#: does not get there
MIN_OVERLAP = 0.95
FOLLOW_DEPTH = 5


def _follow(eig, track, k1, V1, depth):
    """The index among the eigenvectors ``V1`` at ``k1`` of the branch whose unit vector
    at ``track[0]`` is ``track[1]``, halving the step in ``k`` where the overlap is below
    :data:`MIN_OVERLAP` (``eig(k, start, count)``: the eigenpairs at ``k``); None if
    lost."""
    k0, v = track
    ov = np.abs(np.conj(V1).T @ v) / np.linalg.norm(V1, axis=0)
    j = int(np.argmax(ov))
    if ov[j] >= MIN_OVERLAP:
        return j
    if depth == 0:
        return None
    km = 0.5 * (k0 + k1)
    _, Vm, _ = eig(km, np.real(v), 6)
    jm = _follow(eig, track, km, Vm, depth - 1)
    if jm is None:
        return None
    return _follow(eig, (km, Vm[:, jm] / np.linalg.norm(Vm[:, jm])), k1, V1, depth - 1)


@dataclass
class TransverseOperator:
    r"""The linearization of the 3-D model about a 2-D wave for one Fourier mode:
    ``J0 + k**2 J2`` (CSC) and the mass ``M`` of :math:`\sigma M q = -(J_0 + k^2 J_2) q`.
    Unknowns ``[rho; h]`` of the wave's mesh (the phase condition is not imposed: the
    translation mode is the eigenvalue 0 at ``k = 0``)."""

    J0: sp.csc_matrix
    J2: sp.csc_matrix
    M: sp.csc_matrix
    N: int
    nc: int

    def jacobian(self, k: float) -> sp.csc_matrix:
        return (self.J0 + (k * k) * self.J2).tocsc()


def transverse_operator(twp: TravellingWaveProblem, wave: TravellingWave) -> TransverseOperator:
    """:class:`TransverseOperator` of ``wave`` (from ``twp``'s discretization)."""
    p = twp.problem
    if p.prescribed.thickness is not None or p.prescribed.velocity is not None:
        raise ParameterError("transverse stability needs the model's thickness and velocity "
                             "(nothing prescribed)")
    rho, h, c = wave.rho, wave.h, wave.speed
    J0 = twp.steady_jacobian(rho, h, c)
    M = (twp.steady_jacobian(rho, h, c, rate=1.0) - J0).tocsc()
    F, ctx, Ihat = twp._fields(rho, h, c)
    asm, hasm = p.asm, p.hasm
    rs = asm.gradients(rho)[1]
    F3 = forms3d.Fields3D(F.h, F.hx, np.zeros_like(F.h), F.hdot, F.delta, F.vx,
                          np.zeros_like(F.h), F.W, F.s, F.rate, F.rho_rest, F.frame)
    terms = forms3d.transverse_rho_terms(rs, F3, p.T, p.lam2)
    Q, Psi, _ = p.column_integrals(rho)
    phi = p.velocity_dofs(Q, Psi, h, np.ones(p.ref.ncol))[1]  # psi per unit slope
    S = p.S
    Jrr = p._interior_rows @ asm.matrix(mass=terms["rho"])  # rho = 1 rows: no k terms
    Jrh = p._interior_rows @ (asm.matrix(mass=terms["h"]) @ S
                              + asm.matrix(mass=terms["stream"]) @ sp.diags(phi) @ S)
    K = forms3d.flux3d(hasm.values(h), hasm.gradient(h, 0), 0.0, hasm.values(Ihat), p.C,
                       p.slope)[2]
    upwind = p.upwind_weight(h, Ihat, c) if c else None
    Jhh = hasm.matrix(**forms3d.transverse_h_terms(K, upwind)).tolil()
    if not p.ref.periodic:
        Jhh[p.h_in_col, :] = 0.0  # the bed entering: h = h_bed
    Jhr = sp.csr_matrix((p.ref.ncol, p.ref.N))
    J2 = sp.bmat([[Jrr, Jrh], [Jhr, Jhh.tocsr()]], format="csc")
    return TransverseOperator(J0.tocsc(), J2, M, p.ref.N, p.ref.ncol)


def bending_coefficient(op: TransverseOperator, tol: float = 1e-8) -> float:
    r""":math:`D_b = w^{\mathsf T} J_2 v / w^{\mathsf T} M v`: the bending branch is
    :math:`\sigma_b = -D_b k^2 + O(k^4)` (``v``, ``w`` the right and left null vectors of
    ``J0``, by shift-invert with a tiny shift; first-order perturbation theory of a
    simple zero eigenvalue).  Raises :class:`ValueError` if ``J0`` has no eigenvalue
    within ``tol`` of zero."""
    import scipy.sparse.linalg as spla

    vecs = []
    for A in (op.J0, op.J0.T.tocsc()):
        lu = spla.splu((A - 1e-9 * sp.identity(A.shape[0])).tocsc())
        x = np.random.default_rng(0).standard_normal(A.shape[0])
        for _ in range(6):  # inverse iteration: converges in one or two steps
            x = lu.solve(x)
            x /= np.linalg.norm(x)
        if np.linalg.norm(A @ x) > tol * spla.norm(A, 1):
            raise ValueError("the wave's Jacobian has no null vector (no translation mode)")
        vecs.append(x)
    v, w = vecs
    return float((w @ (op.J2 @ v)) / (w @ (op.M @ v)))


@dataclass
class TransverseSpectrum:
    """Leading eigenvalues at each wavenumber and the bending branch."""

    k: np.ndarray
    #: eigenvalues found at each k (a list of arrays, largest real part first)
    eigenvalues: list
    #: eigenvectors at each k (``[rho; h]`` columns), same order
    vectors: list = field(repr=False)
    #: index, at each k, of the bending branch (the translation mode at k = 0; None where
    #: it was lost: an overlap below MIN_OVERLAP with the previous wavenumber's)
    bending: list = field(default_factory=list)
    #: the 2-D translation eigenvalue (k = 0)
    translation: complex = 0.0
    #: at each k, the ``(shift, radius)`` of each shift-invert pass: every eigenvalue in
    #: those discs is among those found (:func:`~.spectrum.leading_eigenvalues`)
    searched: list = field(default_factory=list)

    @property
    def radius(self) -> np.ndarray:
        """The first disc's radius at each k (around the shift)."""
        return np.array([s[0][1] if s else math.nan for s in self.searched])

    def leading(self, i: int):
        """``(eigenvalue, vector)`` of the largest real part at ``k[i]``, the translation
        mode excluded at ``k = 0``."""
        lam = self.eigenvalues[i]
        idx = [j for j in range(len(lam))
               if not (self.k[i] == 0.0 and j == self.bending[i])]
        j = idx[int(np.argmax(lam[idx].real))]
        return lam[j], self.vectors[i][:, j]

    @property
    def growth_rate(self) -> np.ndarray:
        return np.array([self.leading(i)[0].real for i in range(len(self.k))])

    @property
    def phase_speed(self) -> np.ndarray:
        r"""Speed across the slope of the leading mode's crests, :math:`|\mathrm{Im}\,
        \sigma|/k` (a conjugate pair travels both ways; 0 at ``k = 0``)."""
        im = np.array([abs(self.leading(i)[0].imag) for i in range(len(self.k))])
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.k > 0, im / np.where(self.k > 0, self.k, 1.0), 0.0)

    @property
    def bending_rate(self) -> np.ndarray:
        return np.array([self.eigenvalues[i][b].real if b is not None else math.nan
                         for i, b in enumerate(self.bending)])


def band(k, rate):
    """``(most_unstable_k, max_rate, cutoff_k)`` of a growth-rate curve: the ``k`` of the
    largest rate, that rate, and the first ``k`` above it where the rate falls through 0
    (linear interpolation; NaN if the curve has no positive rate, or stays positive)."""
    k, rate = np.asarray(k, float), np.asarray(rate, float)
    i = int(np.nanargmax(rate))
    if not rate[i] > 0.0:
        return math.nan, float(rate[i]), math.nan
    for j in range(i, len(k) - 1):
        if rate[j] > 0.0 >= rate[j + 1]:
            return float(k[i]), float(rate[i]), float(
                k[j] + (k[j + 1] - k[j]) * rate[j] / (rate[j] - rate[j + 1]))
    return float(k[i]), float(rate[i]), math.nan


def transverse_spectrum(twp: TravellingWaveProblem, wave: TravellingWave, ks,
                        n: int = 10, shift: float = 0.01, tol: float = 1e-10,
                        scan_to: float = 0.0, progress=None) -> TransverseSpectrum:
    """The ``n`` eigenvalues nearest ``shift`` (and, up to ``scan_to``, those to their
    right: :func:`~pft_fem.travelling.spectrum.leading_eigenvalues`) of the
    transverse operator at each wavenumber of ``ks`` (1/grain, in ``[0, K_MAX]``; 0 is
    added first if absent, for the bending branch), and the bending branch followed by
    eigenvector overlap.  ``progress(i, n)``: called after each wavenumber."""
    ks = np.asarray(ks, float)
    if ks.ndim != 1 or not ks.size or not np.all(np.isfinite(ks)):
        raise ParameterError("the wavenumbers must be a non-empty list of numbers")
    if np.any(ks < 0.0) or np.any(ks > K_MAX):
        raise ParameterError(f"wavenumbers out of range [0, {K_MAX:.6g}] (1/grain; the "
                             "largest is a wavelength of 2 grains)")
    ks = np.unique(np.concatenate([[0.0], ks]))
    op = transverse_operator(twp, wave)
    lams, vecs, bending, searched = [], [], [], []
    v0 = None
    ncv = min(op.M.shape[0] - 1, max(3 * n, 2 * n + 1))

    def eig(k, start=None, count=n):
        # (3n Arnoldi vectors: 2.3x fewer solves than ARPACK's 2n + 1 on the paper's wave
        # mesh; the start: the previous wavenumber's eigenvectors)
        lam, V, disc = leading_eigenvalues(-op.jacobian(k), op.M, count, shift, tol,
                                           scan_to if count == n else 0.0,
                                           factorize=twp.lu_of, ncv=ncv, v0=start)
        order = np.argsort(-lam.real)
        return lam[order], V[:, order], disc

    track = None  # (k, unit vector) of the bending branch at the last wavenumber
    for i, k in enumerate(ks):
        lam, V, disc = eig(k, v0)
        v0 = np.real(V).sum(axis=1)
        if track is None and i == 0:
            j = int(np.argmin(np.abs(lam)))
        else:
            j = _follow(eig, track, k, V, FOLLOW_DEPTH) if track is not None else None
        track = (k, V[:, j] / np.linalg.norm(V[:, j])) if j is not None else None
        lams.append(lam)
        vecs.append(V)
        bending.append(j)
        searched.append(disc)
        if progress is not None:
            progress(i + 1, len(ks))
    return TransverseSpectrum(ks, lams, vecs, bending, lams[0][bending[0]], searched)


#: the largest relative difference between the first-order law -D_b k^2 and the bending
#: branch computed at :data:`CHECK_K` for which D_b is reported: beyond it the zero
#: eigenvalue is too close to another (the mass mode of a wave at the tangency speed,
#: whose rate is 1e-7 or less) for first-order perturbation theory
PERTURBATION_RTOL = 0.1
#: the wavenumber of that check (1/grain): its O(k^4) deviation from the law is 1e-4 of
#: it on the 32.3 deg wave, while a pair split by 1e-7 is far from the law there
CHECK_K = 0.01


@dataclass
class TransverseResult:
    r""":func:`analyse`'s result: the spectrum, the bending coefficient and the band.

    ``bending_coefficient`` is first-order perturbation theory of the translation mode
    (:func:`bending_coefficient`), NaN where it is not valid: where the bending branch
    computed at :data:`CHECK_K` (``check_rate``) differs by more than
    :data:`PERTURBATION_RTOL` from its law (the zero eigenvalue nearly degenerate with
    another: the pair splits otherwise than as :math:`k^2`).  ``perturbation_theory``
    is that first-order value in any case; ``bending_fit`` =
    :math:`-\sigma_b(k_1)/k_1^2` at the smallest positive wavenumber of the spectrum,
    ``bending_fit_k``."""

    spectrum: TransverseSpectrum
    perturbation_theory: float
    most_unstable_k: float
    max_growth_rate: float
    cutoff_k: float
    check_rate: float = math.nan

    @property
    def bending_fit_k(self) -> float:
        pos = np.nonzero(self.spectrum.k > 0)[0]
        return float(self.spectrum.k[pos[0]]) if pos.size else math.nan

    @property
    def bending_fit(self) -> float:
        r""":math:`-\sigma_b(k_1)/k_1^2` at ``bending_fit_k`` (NaN without a positive k)."""
        ts = self.spectrum
        pos = np.nonzero(ts.k > 0)[0]
        if not pos.size:
            return math.nan
        return float(-ts.bending_rate[pos[0]] / ts.k[pos[0]] ** 2)

    @property
    def bending_coefficient(self) -> float:
        Db, rate = self.perturbation_theory, self.check_rate
        if not (math.isfinite(Db) and math.isfinite(rate)) or Db == 0.0:
            return math.nan
        return Db if abs(-rate / (Db * CHECK_K**2) - 1.0) <= PERTURBATION_RTOL else math.nan

    @property
    def growth_rate_2d(self) -> float:
        """The leading eigenvalue at k = 0 (the translation mode excluded)."""
        return float(self.spectrum.growth_rate[0])

    @property
    def transversely_unstable(self) -> bool:
        """Whether a mode with k > 0 grows."""
        ts = self.spectrum
        return bool(np.any(ts.growth_rate[ts.k > 0] > 0.0))

    @property
    def fingers(self) -> bool:
        """Whether the most unstable wavenumber is a finite one (k > 0, growing faster
        than every 2-D perturbation): a selected transverse wavelength."""
        return bool(math.isfinite(self.most_unstable_k) and self.most_unstable_k > 0.0)

    def row(self, prefix: str = "transverse_") -> dict:
        """The scalar figures, for a summary or a family's row (``finger_k``: the most
        unstable wavenumber where it is a finite one, :attr:`fingers`; else 0)."""
        return {f"{prefix}growth_rate_2d": self.growth_rate_2d,
                f"{prefix}most_unstable_k": self.most_unstable_k,
                f"{prefix}max_growth_rate": self.max_growth_rate,
                f"{prefix}cutoff_k": self.cutoff_k,
                f"{prefix}unstable": self.transversely_unstable,
                f"{prefix}finger_k": self.most_unstable_k if self.fingers else 0.0,
                "bending_coefficient": self.bending_coefficient,
                "bending_fit": self.bending_fit, "bending_fit_k": self.bending_fit_k,
                "bending_perturbation_theory": self.perturbation_theory,
                "bending_check_rate": self.check_rate}


#: :meth:`TransverseResult.row`'s columns, NaN where no transverse spectrum was computed
ROW_NAN = {"transverse_growth_rate_2d": math.nan, "transverse_most_unstable_k": math.nan,
           "transverse_max_growth_rate": math.nan, "transverse_cutoff_k": math.nan,
           "transverse_unstable": "not computed", "transverse_finger_k": math.nan,
           "bending_coefficient": math.nan, "bending_fit": math.nan,
           "bending_fit_k": math.nan, "bending_perturbation_theory": math.nan,
           "bending_check_rate": math.nan}


def analyse(twp: TravellingWaveProblem, wave: TravellingWave, ks, n: int = 10,
            shift: float = 0.01, scan_to: float = 0.0, progress=None) -> TransverseResult:
    """:func:`transverse_spectrum` at ``ks``, :func:`bending_coefficient` (NaN if the
    wave's Jacobian has no null vector) and :func:`band` of the leading growth rate
    (see :class:`TransverseResult`)."""
    ts = transverse_spectrum(twp, wave, ks, n, shift, scan_to=scan_to, progress=progress)
    try:
        Db = bending_coefficient(transverse_operator(twp, wave))
    except ValueError:
        Db = math.nan
    try:
        check = float(transverse_spectrum(twp, wave, [CHECK_K], min(n, 6), shift)
                      .bending_rate[1])
    except EigenvalueError:  # the law is then unchecked: D_b is not reported
        check = math.nan
    return TransverseResult(ts, Db, *band(ts.k, ts.growth_rate), check_rate=check)
