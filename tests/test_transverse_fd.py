r"""An independent check of the transverse operator's k**2 terms (J2 of
:func:`pft_fem.travelling.transverse.transverse_operator`) by finite differences of a
nonlinear 3-D residual.

The residual (``residual3d`` of ``benchmarks/studies/transverse_growth.py``, which the
seeded 3-D runs integrate in time) is written from ``model.md`` ("Three dimensions"),
not from :mod:`pft_fem.fem.forms.avalanche3d`: the 2-D mesh of the wave times a periodic
``y``-interval of length ``2 pi / k`` sampled at ``NY`` equal points, the state
``rho(xi, s, y_j)``, ``h(xi, y_j)``, and at each sample the 3-D weak form tested with
the 2-D test functions; every ``y``-derivative is an FFT derivative in ``y``.  With
:math:`\mathbf s = (\delta_0 - h_\xi, -h_y)` (``x``-part the recovered slope of the
columns, as in 2-D), :math:`\delta = |\mathbf s|` in ``f``, the velocity and the stream
function parallel to it (:math:`\mathbf v = \mathbf s\,(C/\delta_0) h^{3/2} Q`,
:math:`\boldsymbol\psi = \mathbf s\,(C/\delta_0) h^{5/2}\Psi`, the 2-D column integrals),
on :math:`z = s h(\xi, y)`:

* :math:`\nabla = B\hat\nabla`, :math:`B = [[1, 0, -s h_\xi/h], [0, 1, -s h_y/h],
  [0, 0, 1/h]]`, so the weak Laplacian is :math:`\hat\nabla\phi^{\mathsf T} h B^{\mathsf
  T}B\,\hat\nabla\rho`, :math:`hB^{\mathsf T}B = [[h, 0, -s h_\xi], [0, h, -s h_y],
  [-s h_\xi, -s h_y, (1 + s^2 h_\xi^2 + s^2 h_y^2)/h]]`; its ``y``-row
  :math:`g_y = \lambda^2(h\rho_y - s h_y\rho_s)` tested with :math:`\phi_y`, integrated
  by parts in ``y``, is the value term :math:`-\partial_y g_y`;
* :math:`v_z = -\partial_x\psi_x|_z - \partial_y\psi_y|_z` (incompressibility,
  :math:`v_z(0) = 0`), hence :math:`W = \dot s = -(\partial_\xi\psi_x|_s +
  \partial_y\psi_y|_s + s(\dot h - c h_\xi))/h` and the advection
  :math:`(v_x - c)\rho_\xi + v_y\rho_y + W\rho_s`;
* the paper's surface condition :math:`\partial_z\rho = 0`: the conormal flux
  :math:`(hB^{\mathsf T}B\hat\nabla\rho)_s` replaced by its value at :math:`\rho_s = 0`,
  :math:`-h_\xi\rho_\xi - h_y\rho_y`, i.e. :math:`+\lambda^2\int_{s=1}\phi\,(h_\xi
  \rho_\xi + h_y\rho_y)`;
* the flux :math:`\mathbf J = K\mathbf s`, :math:`K = (C/\delta_0)\hat I h^{5/2}`, the
  thickness equation :math:`\int\dot h\phi - (J_x - ch)\phi_\xi + (\partial_y J_y)\phi`,
  and :math:`\partial_y J_y` added to the streamline-upwind residual (tested with the 2-D
  weight :math:`\tau a\,\phi_\xi`).

At a ``y``-uniform state this residual is the 2-D one (checked to round-off), so the
central difference along :math:`\epsilon\,q\cos ky`, projected on :math:`\cos ky`, is
:math:`(J_0 + k^2 J_2)\,q` up to :math:`O(\epsilon^2)`."""

import numpy as np
import pytest

from benchmarks.studies.transverse_growth import residual3d, small_wave
from pft_fem import Material
from pft_fem.steady import h_stop
from pft_fem.travelling.transverse import transverse_operator

M = Material()
SLOPE = 0.633
HS = h_stop(SLOPE, M)
HB = 1.045 * HS
NY = 8  # samples across the slope: the mode, its harmonics up to 3 k unaliased
EPS = 1e-6
#: tolerance on ``|FD - J(k) q| / |J(k) q|`` per row block.  Measured at eps = 1e-6:
#: 2e-11 to 7e-11 in the rho rows, 5e-10 in the h rows (with a correct J2), the same at
#: eps = 1e-5 and ten times more at 1e-7: round-off, ~1e-16 |R| / eps, not the O(eps^2)
#: truncation (below 3e-11 even at eps = 1e-5).  1e-7 keeps a margin of 200 over the
#: worst and is still 1500 times below the k**2 J2 share of J(k) q at k = 0.05 (1.5e-4
#: to 6e-4 of it): dropping J2 fails it by far
TOL = 1e-7
#: tolerance on the k**2 part alone, ``|FD - J0 q - k^2 J2 q| / |k^2 J2 q|``: measured
#: 1e-7 to 1.4e-6 at k = 0.05 (the round-off above over a share of 1e-4), 1e-9 to
#: 1.4e-8 at k = 0.5; so a term of J2 off by 1e-4 of the k**2 product fails at both k
TOL_K2 = 1e-4


# -- the wave (as tests/test_travelling_wave.py's `start` and `wave` fixtures) ---------

@pytest.fixture(scope="module")
def wave():
    """A co-moving run of a bump on a small open domain (1 grain, 8 levels) to t = 200,
    then Newton onto the travelling wave of its excess mass."""
    return small_wave()


# -- the 3-D residual, pseudo-spectral in y: its samples and its differences ------------

def samples(k):
    return 2.0 * np.pi / k * np.arange(NY) / NY


def fd_mode(p, w, q, k, eps=EPS, **kw):
    """Central difference of :func:`residual3d` along ``eps q cos(k y)``, projected on
    ``cos(k y)``."""
    N = p.ref.N
    cy = np.cos(k * samples(k))
    base = np.concatenate([w.rho, w.h])

    def R(e):
        X = base[None, :] + e * cy[:, None] * q[None, :]
        return residual3d(p, X[:, :N], X[:, N:], w.speed, k, **kw)

    D = (R(eps) - R(-eps)) / (2.0 * eps)
    return 2.0 / NY * (cy @ D)


def perturbation(p, seed, rho=True, h=True):
    rng = np.random.default_rng(seed)
    N, nc = p.ref.N, p.ref.ncol
    q = rng.standard_normal(N + nc)
    q[p.rho_dirichlet] = 0.0  # rho = 1 on the bed and the inflow column
    q[N + p.h_in_col] = 0.0  # h = h_bed entering
    if not rho:
        q[:N] = 0.0
    if not h:
        q[N:] = 0.0
    return q


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


# -- the tests ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def op(wave):
    return transverse_operator(*wave)


def check_rows(twp, w, op, k, block):
    """Errors of ``op.jacobian(k) q`` against the finite differences in the row block
    ``block`` ("rho" or "h") for a rho-only, an h-only and a full perturbation:
    ``{trial: (total, k**2 part, share of k**2 J2 q in J(k) q)}``; asserts them."""
    p = twp.problem
    sl = slice(0, op.N) if block == "rho" else slice(op.N, op.N + op.nc)
    out = {}
    for trial, q in (("rho", perturbation(p, 3, h=False)), ("h", perturbation(p, 4, rho=False)),
                     ("both", perturbation(p, 5))):
        fd = fd_mode(p, w, q, k)[sl]
        Jq, J0q, J2q = ((op.jacobian(k) @ q)[sl], (op.J0 @ q)[sl],
                        (k * k) * (op.J2 @ q)[sl])
        total = rel(fd, Jq)
        if np.linalg.norm(J2q) == 0.0:  # J2 has no h -> rho... block: J0 alone
            out[trial] = (total, None, 0.0)
            assert total < TOL, (block, trial, total)
            continue
        k2 = rel(fd - J0q, J2q)
        out[trial] = (total, k2, float(np.linalg.norm(J2q) / np.linalg.norm(Jq)))
        assert total < TOL and k2 < TOL_K2, (block, trial, total, k2)
        assert rel(fd, J0q) > 100 * TOL, (block, trial)  # J2 is seen: without it, fails
    return out


def test_y_uniform_residual_is_the_2d_one(wave):
    """With h_y = rho_y = 0 every sample is the 2-D steady residual (to round-off):
    the 2-D part of the 3-D residual is the solver's."""
    twp, w = wave
    p = twp.problem
    rng = np.random.default_rng(1)
    # off the wave too (there the residual is not small), with the same state at each y
    rho = np.minimum(w.rho + 0.01 * rng.standard_normal(w.rho.size), 1.0)
    h = w.h * (1.0 + 0.01 * rng.standard_normal(w.h.size))
    for r0, h0 in ((w.rho, w.h), (rho, h)):
        R2 = twp.steady_residual(r0, h0, w.speed)
        R3 = residual3d(p, np.tile(r0, (NY, 1)), np.tile(h0, (NY, 1)), w.speed, 0.5)
        scale = max(np.max(np.abs(R2)), 1.0)
        assert np.max(np.abs(R3 - R2[None, :])) < 1e-13 * scale


@pytest.mark.parametrize("k", [0.05, 0.5])
def test_rho_rows_match_the_finite_differences(wave, op, k):
    """The rho rows of (J0 + k**2 J2) q against central differences of the 3-D residual
    along eps q cos(k y), projected on cos(k y), for rho-only, h-only and full q: the
    transverse diffusion of rho (J2 rho-rho), the mesh's stretching and the transverse
    stream function in W (J2 rho-h).  Dropping J2 misses by more than 100 TOL."""
    check_rows(*wave, op, k, "rho")


@pytest.mark.parametrize("k", [0.05, 0.5])
def test_h_rows_match_the_finite_differences(wave, op, k):
    """The h rows likewise: the transverse flux K (a diffusion of h) and d_y J_y in the
    streamline-upwind residual (J2 h-h); J2 has no h-rho block (checked: the h rows of
    a rho-only q are J0's)."""
    check_rows(*wave, op, k, "h")


def test_the_upwind_term_is_resolved(wave, op):
    """The check resolves the smallest transverse term: d_y J_y in the upwind residual
    moves the h rows by far more than the tolerance."""
    twp, w = wave
    p = twp.problem
    q = perturbation(p, 4, rho=False)
    sl = slice(op.N, op.N + op.nc)
    with_y = fd_mode(p, w, q, 0.5)[sl]
    without = fd_mode(p, w, q, 0.5, upwind_y=False)[sl]
    assert rel(without, with_y) > 100 * TOL


def test_dirichlet_rows_do_not_depend_on_k(wave, op):
    """With q nonzero in the Dirichlet rows (rho = 1 on the bed and at the inflow,
    h = h_bed entering) their finite differences are q itself at every k: so must be
    those rows of J(k) q."""
    twp, w = wave
    p = twp.problem
    q = np.random.default_rng(7).standard_normal(op.N + op.nc)
    rows = np.concatenate([p.rho_dirichlet, [op.N + p.h_in_col]])
    fd = fd_mode(p, w, q, 0.5)[rows]
    assert rel(fd, q[rows]) < TOL
    assert rel((op.jacobian(0.5) @ q)[rows], fd) < TOL
