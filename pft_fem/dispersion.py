r"""Linear stability of uniform flow: the dispersion relation of the full model.

Base state: the steady profile :math:`\rho_0(s)`, :math:`h_0` of
:func:`~pft_fem.steady.profile.steady_profile` at slope :math:`\delta_0`.  A
perturbation :math:`(\hat\rho(s), \hat h)\,e^{ikx + \sigma t}` of Eqs. (29)-(31) in the
mapped coordinate :math:`s = z/h` (with the mesh velocity, the local slope
:math:`\delta = \delta_0 - \partial_x h` in ``f`` and in ``J``, and the column
velocity and stream function) obeys

.. math:: \sigma\,M \binom{\hat\rho}{\hat h} = -A(k) \binom{\hat\rho}{\hat h},

assembled from **the same pointwise forms as the 2-D solver**
(:mod:`pft_fem.fem.forms.avalanche`: the rho equation's Jacobian terms with
respect to rho, to ``h``, to the local slope and to the velocity, evaluated at the
uniform base state) on the 1-D depth space of the steady solver, with every
derivative along the slope replaced by :math:`ik` on the trial function and
:math:`-ik` on the test function.  The column integrals
(:math:`v_x`, :math:`\psi`, :math:`\hat I`) are the 2-D solver's linear maps
(:class:`~pft_fem.avalanche.columns.ColumnWeights`) on the levels of the 1-D space.
The thickness equation :math:`\sigma\hat h = -ik\hat J`.  Only the bed row is
Dirichlet (:math:`\hat\rho(0) = 0`).  The surface condition does not enter: the two
conditions ``dn`` and ``dz`` differ by :math:`h_x\rho_x`, of second order about a flat
uniform flow.

:func:`dispersion` returns, for each ``k``, every finite eigenvalue; the *leading*
one has the largest real part, and the *long-wave* one is the branch that tends
to :math:`\sigma = 0` as :math:`k \to 0` (the thickness mode: mass is conserved),
followed in ``k`` by continuity.  Its phase speed :math:`-\mathrm{Im}\,\sigma/k` tends to
the kinematic wave speed :math:`\partial J/\partial h` of the flow rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .avalanche.columns import ColumnWeights
from .fem.forms import avalanche as forms
from .fem.forms.avalanche import Fields
from .laws import stress_partition, stress_partition_derivative
from .params import Material, ParameterError, Scales
from .steady.profile import SteadyProfile, steady_profile

__all__ = ["Dispersion", "dispersion", "LinearizedFlow", "max_growth", "neutral_depth",
           "neutral_curve",
           "NeutralPoint", "default_dispersion_elements", "long_wave_growth"]


class LinearizedFlow:
    """The blocks of ``A(k) = A0 + ik A1 + (ik)^2 A2`` and the mass ``M`` about a
    steady profile (dense, unknowns ``[rho dofs; h]``)."""

    def __init__(self, profile: SteadyProfile):
        p = profile._problem
        self.profile = profile
        sp_ = p.space
        self.asm = asm = sp_.asm
        m, sc = p.material, p.scales
        self.material, self.scales = m, sc
        self.T, self.lam2 = sc.tau, sc.l_over_d**2
        h0, S = profile.h, profile.slope
        self.h0, self.slope = h0, S
        phi = math.atan(S)
        self.C = math.sin(phi) / (m.mu0 * math.sqrt(math.cos(phi)))
        self.N = asm.N
        self.bed = sp_.bed
        rho0 = profile._dofs
        self.rho0 = rho0
        self.levels = sp_.order  # level k of the column is dof order[k]
        self.weights = ColumnWeights(sp_.s[sp_.order], p.degree)
        self._base_fields(rho0)
        self._assemble()

    def _level_values(self, dofs):
        return np.asarray(dofs)[self.levels]

    def _dofs_from_levels(self, vals):
        out = np.empty(self.N)
        out[self.levels] = vals
        return out

    def _base_fields(self, rho0):
        asm, S, h0 = self.asm, self.slope, self.h0
        s_q = asm.values(self.asm.basis.doflocs[0])
        q0 = stress_partition(self._level_values(rho0), self.material)
        W = self.weights
        Q0, Psi0, I0 = q0 @ W.Q.T, q0 @ W.Psi.T, float(q0 @ W.I)
        self.vx0 = asm.values(self._dofs_from_levels(self.C * h0**1.5 * Q0))
        self.Psi0_q = asm.values(self._dofs_from_levels(Psi0))  # psi0 / (C h0^2.5)
        self.I0 = I0
        shape = s_q.shape
        zero = np.zeros(shape)
        self.F = Fields(np.full(shape, h0), zero, zero, np.full(shape, S), self.vx0, zero,
                        s_q, 0.0, zero, 0.0)
        self.r0 = asm.values(rho0)
        self.rs0 = asm.gradients(rho0)[0]  # d rho0 / ds (the mesh is s in [0, 1])
        self.qp_levels = stress_partition_derivative(self._level_values(rho0), self.material)

    def _matrices(self, terms):
        """Real matrices of the terms, split by the power of ``ik`` they carry."""
        asm = self.asm
        A = [np.zeros((self.N, self.N)) for _ in range(3)]
        if "mass" in terms:
            A[0] += asm.matrix(mass=terms["mass"]).toarray()
        if "advection" in terms:
            b = terms["advection"]
            A[1] += asm.matrix(mass=b[0]).toarray()  # value test, xi trial: ik
            A[0] += asm.matrix(advection=b[1][None]).toarray()
        if "diffusion" in terms:
            D = terms["diffusion"]
            A[2] -= asm.matrix(mass=D[0, 0]).toarray()  # (-ik)(ik) = -(ik)^2
            A[1] -= asm.matrix(advection=D[0, 1][None]).toarray()  # xi test: -ik
            A[1] += asm.matrix(test_gradient=D[1, 0][None]).toarray()
            A[0] += asm.matrix(diffusion=D[1, 1]).toarray()
        return A

    def _columns(self, terms):
        """Vectors of the rho rows for a trial ``h`` constant in ``s``, by power of ik."""
        asm = self.asm
        v = [np.zeros(self.N) for _ in range(3)]
        if "mass" in terms:
            v[0] += asm.vector(value=terms["mass"])
        if "test_gradient" in terms:
            g = terms["test_gradient"]
            v[1] -= asm.vector(value=g[0])
            v[0] += asm.vector(grad=g[1][None])
        if "diffusion" in terms:
            D = terms["diffusion"]
            v[2] -= asm.vector(value=D[0, 0])
            v[1] += asm.vector(grad=D[1, 0][None])
        return v

    def _assemble(self):
        m, T, lam2, F = self.material, self.T, self.lam2, self.F
        r, rs = self.r0, self.rs0
        N, C, h0, S = self.N, self.C, self.h0, self.slope
        Arr = self._matrices(forms.rho_jacobian_rho(r, F, m, T, lam2))
        col = self._columns(forms.rho_jacobian_h(r, np.zeros_like(r), rs, F, m, T, lam2))
        # the local slope delta = S - h_x in f: mass coefficient times (-ik) h
        col[1] -= self.asm.vector(value=forms.rho_jacobian_delta(r, F, m))
        # the stream function through W: advection (-T rho_s, 0) on d_xi psi, psi_hat =
        # C h0^2.5 [(delta_hat / S + 2.5 h_hat / h0) Psi0 + Psi[q'(rho0) rho_hat]]
        _, kp = forms.rho_jacobian_velocity(np.zeros_like(r), rs, F, T)
        wpsi = kp[0] * C * h0**2.5  # value test, xi-derivative of psi: ik
        col[1] += 2.5 / h0 * self.asm.vector(value=wpsi * self.Psi0_q)
        col[2] -= 1.0 / S * self.asm.vector(value=wpsi * self.Psi0_q)  # delta_hat = -ik h_hat
        P = self.weights.Psi  # psi levels from q levels
        dpsi = np.zeros((N, N))  # psi dofs from rho dofs
        lv = self.levels
        dpsi[np.ix_(lv, lv)] = P * self.qp_levels[None, :]
        Arr[1] += self.asm.matrix(mass=wpsi).toarray() @ dpsi
        # the thickness equation: sigma h + ik J = 0,
        # J_hat = C h0^2.5 [(-ik h_hat / S + 2.5 h_hat / h0) I0 + I[q'(rho0) rho_hat]]
        dI = np.zeros(N)
        dI[lv] = self.weights.I * self.qp_levels
        self.A = [np.zeros((N + 1, N + 1)) for _ in range(3)]
        for j in range(3):
            self.A[j][:N, :N] = Arr[j]
            self.A[j][:N, N] = col[j]
        k2 = C * h0**2.5
        self.A[1][N, :N] = k2 * dI
        self.A[1][N, N] = k2 * 2.5 / h0 * self.I0
        self.A[2][N, N] = -k2 * self.I0 / S
        # the Dirichlet bed row
        for j in range(3):
            self.A[j][self.bed, :] = 0.0
        self.A[0][self.bed, self.bed] = 1.0
        # the mass: T h0 phi phi, the mesh-velocity coupling -T s rho_s to h_dot, and 1
        M = np.zeros((N + 1, N + 1))
        M[:N, :N] = self.asm.matrix(mass=forms.rho_rate(F, T)).toarray()
        M[:N, N] = self.asm.vector(value=forms.rho_h_rate(rs, F.s, T))
        M[N, N] = 1.0
        M[self.bed, :] = 0.0
        self.M = M

        # without the bed row and column the mass is invertible: a standard problem
        keep = np.setdiff1d(np.arange(self.N + 1), [self.bed])
        self.keep = keep
        Minv = np.linalg.inv(M[np.ix_(keep, keep)])
        self.B = [-Minv @ a[np.ix_(keep, keep)] for a in self.A]

    def matrix(self, k: float):
        ik = 1j * k
        return self.A[0] + ik * self.A[1] + ik * ik * self.A[2]

    def eigenvalues(self, k: float, vectors: bool = True):
        """Finite eigenvalues (real part descending) and, if asked, right eigenvectors
        (on all unknowns, zero at the bed) at wavenumber ``k``."""
        ik = 1j * k
        B = self.B[0] + ik * self.B[1] + ik * ik * self.B[2]
        if not vectors:
            w = np.linalg.eigvals(B)
            return w[np.argsort(-w.real)], None
        w, Vr = np.linalg.eig(B)
        o = np.argsort(-w.real)
        V = np.zeros((self.N + 1, len(w)), dtype=complex)
        V[self.keep] = Vr[:, o]
        return w[o], V


@dataclass
class Dispersion:
    """Growth rates and phase speeds of the leading and the long-wave modes."""

    k: np.ndarray
    growth_rate: np.ndarray  # Re sigma of the leading mode
    phase_speed: np.ndarray  # -Im sigma / k of the leading mode
    long_wave_growth: np.ndarray
    long_wave_speed: np.ndarray
    eigenvalues: list = field(repr=False)  # every finite eigenvalue at each k
    vectors: list = field(repr=False)
    profile: SteadyProfile = field(repr=False, default=None)
    long_wave_index: list = field(repr=False, default_factory=list)

    @property
    def unstable(self) -> bool:
        return bool(np.any(self.growth_rate > 0))

    def seeded_state(self, nx: int, amplitude: float = 1e-3, i: int = 0):
        """``(problem, state)`` of the 2-D solver on one periodic wavelength of the
        ``i``-th wavenumber (P1, ``nx`` columns, the depth levels of the 1-D space),
        seeded with the leading eigenmode scaled to ``amplitude`` in h (needs
        ``dispersion(..., vectors=True)``)."""
        from .avalanche.mesh import structured_mesh
        from .avalanche.problem import AvalancheProblem, AvalancheState

        k, v = float(self.k[i]), self.vectors[i][:, 0]
        space = self.profile._problem.space
        order = space.order
        ref = structured_mesh(2 * math.pi / k, nx, len(order) - 1, "tri", 1,
                              s_levels=space.s[order])
        prob = AvalancheProblem(ref, self.profile.slope, self.profile.material)
        rho0, rhat, hhat = self.profile._dofs[order], v[:-1][order], v[-1]
        amp = amplitude / abs(hhat)
        E = np.exp(1j * k * ref.x_col)
        h = self.profile.h + amp * np.real(hhat * E)
        rho = np.minimum(rho0[None, :] + amp * np.real(rhat[None, :] * E[:, None]), 1.0)
        return prob, AvalancheState(0.0, rho.ravel(), h)


def dispersion(h, slope, material: Material | None = None, k=(0.1,),
               scales: Scales | None = None, branch: str = "fluidized", degree: int = 2,
               n_elements: int | None = None, vectors: bool = False) -> Dispersion:
    """The dispersion relation of uniform flow of depth ``h`` at ``slope`` (see the
    module docstring); ``k`` a number or an array of wavenumbers (1/grain)."""
    n_elements = n_elements or default_dispersion_elements(
        h, degree, (scales or Scales()).l_over_d)
    prof = steady_profile(h, slope, material, degree=degree, n_elements=n_elements,
                          branch=branch, scales=scales)
    ks = np.atleast_1d(np.asarray(k, dtype=float))
    if np.any(~np.isfinite(ks)) or np.any(ks <= 0):
        raise ParameterError(f"wavenumbers k must be finite and > 0, got {k!r}")
    lin = LinearizedFlow(prof)
    order = np.argsort(ks)
    eig, vec, lead, lspd, lw_g, lw_c, lw_i = [None] * len(ks), [None] * len(ks), \
        np.empty(len(ks)), np.empty(len(ks)), np.empty(len(ks)), np.empty(len(ks)), \
        [0] * len(ks)
    prev = 0.0 + 0.0j
    for i in order:
        w, V = lin.eigenvalues(ks[i], vectors)
        eig[i] = w
        vec[i] = V if vectors else None
        lead[i] = w[0].real
        lspd[i] = -w[0].imag / ks[i]
        j = int(np.argmin(np.abs(w - prev)))  # the long-wave branch, by continuity in k
        lw_i[i] = j
        lw_g[i], lw_c[i] = w[j].real, -w[j].imag / ks[i]
        prev = w[j]
    return Dispersion(ks, lead, lspd, lw_g, lw_c, eig, vec, prof, lw_i)


def default_dispersion_elements(h: float, degree: int = 2, l_over_d: float = 1.0) -> int:
    """Elements of the depth mesh for the dispersion analysis: 0.25 l for P2 (the
    leading eigenvalues are then converged to about 1e-7 relative; the steady
    solver's 0.06 l is for the flow rule's 1e-8), 0.1 l for P1; at least 16."""
    dz = (0.25 if degree == 2 else 0.1) * l_over_d
    return max(16, int(math.ceil(h / dz)))


def max_growth(h, slope, material=None, scales=None, k_range=(1e-3, 3.0), n_k: int = 24,
               branch="fluidized", degree=2, n_elements=None):
    """``(max_k Re sigma, k at the max)``: a log-spaced scan refined by a golden-section
    search around its best point."""
    sc = scales or Scales()
    n = n_elements or default_dispersion_elements(h, degree, sc.l_over_d)
    prof = steady_profile(h, slope, material, degree=degree, n_elements=n, branch=branch,
                          scales=sc)
    lin = LinearizedFlow(prof)

    def g(k):
        return float(lin.eigenvalues(k, vectors=False)[0][0].real)

    ks = np.geomspace(k_range[0], k_range[1], n_k)
    gs = np.array([g(k) for k in ks])
    i = int(np.argmax(gs))
    lo, hi = math.log(ks[max(i - 1, 0)]), math.log(ks[min(i + 1, n_k - 1)])
    phi = (math.sqrt(5) - 1) / 2
    a, b = hi - phi * (hi - lo), lo + phi * (hi - lo)
    ga, gb = g(math.exp(a)), g(math.exp(b))
    for _ in range(20):
        if ga > gb:
            hi, b, gb = b, a, ga
            a = hi - phi * (hi - lo)
            ga = g(math.exp(a))
        else:
            lo, a, ga = a, b, gb
            b = lo + phi * (hi - lo)
            gb = g(math.exp(b))
    best = max((gs[i], ks[i]), (ga, math.exp(a)), (gb, math.exp(b)))
    return float(best[0]), float(best[1])


@dataclass
class NeutralPoint:
    """Where uniform flow of one slope turns from unstable to stable."""

    slope: float
    h_stop: float
    h_neutral: float  # nan: stable at every depth scanned
    k_unstable: float  # the most unstable k at the last unstable depth scanned
    froude: float
    unstable_below: bool = True


def long_wave_growth(h, slope, material=None, scales=None, k: float = 1e-3, branch="fluidized",
                     degree=2, n_elements=None):
    """Re sigma of the long-wave (thickness) mode at a small ``k``: its sign is the sign
    of the k^2 term, ``-J_delta + (relaxation)``, the long-wave stability."""
    sc = scales or Scales()
    n = n_elements or default_dispersion_elements(h, degree, sc.l_over_d)
    prof = steady_profile(h, slope, material, degree=degree, n_elements=n, branch=branch,
                          scales=sc)
    w, _ = LinearizedFlow(prof).eigenvalues(k, vectors=False)
    return float(w[int(np.argmin(np.abs(w)))].real)


RATIOS = (1.0005, 1.002, 1.005, 1.01, 1.02, 1.05, 1.1, 1.3, 1.6, 2.0, 3.0)


def neutral_depth(slope, material=None, scales=None, ratios=RATIOS,
                  xtol=1e-5, criterion="long_wave", **kw) -> NeutralPoint:
    """The depth, as a multiple of ``h_stop``, where uniform flow at ``slope`` turns
    stable: the first sign change among ``ratios`` (thin to deep), refined by Brent's
    method, of the long-wave growth rate (``criterion = "long_wave"``, one eigenvalue
    per depth) or of the growth rate maximized over ``k`` (``"all_k"``).  The tests
    check that both give the same threshold for the paper's materials."""
    from scipy.optimize import brentq

    from .steady.thresholds import first_integral

    m, sc = material or Material(), scales or Scales()
    hs = first_integral(slope, m, sc).fold()[0]
    if criterion == "long_wave":
        def g(r):
            return long_wave_growth(r * hs, slope, m, sc, k=1e-3 / hs)
    elif criterion == "all_k":
        def g(r):
            return max_growth(r * hs, slope, m, sc, **kw)[0]
    else:
        raise ParameterError(f"criterion = {criterion!r} is not valid; valid values: "
                             "'long_wave', 'all_k'")
    vals = []
    for r in ratios:
        vals.append((r, g(r)))
        if len(vals) >= 2 and (vals[-2][1] > 0) != (vals[-1][1] > 0):
            break
    if not any(v[1] > 0 for v in vals):
        return NeutralPoint(slope, hs, math.nan, math.nan, math.nan, True)
    if len(vals) < 2 or (vals[-2][1] > 0) == (vals[-1][1] > 0):  # unstable throughout
        return NeutralPoint(slope, hs, math.inf, math.nan, math.nan, True)
    rc = brentq(g, vals[-2][0], vals[-1][0], xtol=xtol)
    hc = rc * hs
    _, kmax = max_growth(vals[-2][0] * hs, slope, m, sc)  # inside the unstable band
    prof = steady_profile(hc, slope, m, scales=sc)
    return NeutralPoint(slope, hs, hc, kmax, prof.froude, vals[-2][1] > 0)


def neutral_curve(slopes, material=None, scales=None, criterion="long_wave", xtol=1e-5,
                  progress=None) -> list[NeutralPoint]:
    """:func:`neutral_depth` at each slope, continued: each slope's scan starts with
    the bracket ``1 + (0.6, 1.6) (h_c/h_stop - 1)`` of the previous slope's threshold
    and falls back to the full scan when its thin end is not unstable.
    ``progress(i, n)`` after each slope."""
    slopes = np.atleast_1d(np.asarray(slopes, float))
    out, prev = [], None
    for i, s in enumerate(slopes):
        pt = None
        if prev is not None:
            e = prev - 1.0
            near = (1.0 + 0.6 * e, 1.0 + 1.6 * e) + tuple(r for r in RATIOS if r > 1 + 1.6 * e)
            pt = neutral_depth(float(s), material, scales, ratios=near, xtol=xtol,
                               criterion=criterion)
            if not math.isfinite(pt.h_neutral):
                pt = None  # the bracket missed: scan from the thinnest depth
        if pt is None:
            pt = neutral_depth(float(s), material, scales, xtol=xtol, criterion=criterion)
        out.append(pt)
        r = pt.h_neutral / pt.h_stop
        prev = r if math.isfinite(r) and r > 1.0 else None
        if progress:
            progress(i + 1, len(slopes))
    return out
