"""The avalanche Newton's helpers: the travelling-wave start (translation
estimate, periodic shift) and Anderson acceleration of the kept-LU iteration.
Each changes the iterations only; the converged steps must not change."""

import numpy as np
import pytest

from pft_fem import Material
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, StepContext
from pft_fem.avalanche.shift import column_period as _column_period
from pft_fem.avalanche.shift import periodic_shift as _periodic_shift
from pft_fem.avalanche.shift import translation as _translation
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.nonlinear import Anderson

SLOPE = 0.633


def _gauss(x, c, L, w=5.0):
    d = (x - c + L / 2) % L - L / 2  # periodic distance
    return 6.0 + 3.0 * np.exp(-(d / w) ** 2)


@pytest.mark.parametrize("c0,shift", [(30.0, 1.37), (97.0, 4.2), (50.0, -2.61), (10.0, 0.05)])
def test_translation_estimate_recovers_a_known_shift(c0, shift):
    L, n = 100.0, 200
    dx = L / n
    x = np.arange(n) * dx
    h0, h1 = _gauss(x, c0, L), _gauss(x, c0 + shift, L)  # h1(x) = h0(x - shift)
    assert _translation(h1, h0, dx) == pytest.approx(shift, abs=0.02 * dx)
    assert _translation(h0, h0, dx) == pytest.approx(0.0, abs=1e-12)
    assert _translation(np.full(n, 5.0), h0, dx) is None  # nothing to follow


def test_periodic_shift_interpolates_and_conserves():
    L, n = 100.0, 400
    dx = L / n
    x = np.arange(n) * dx
    h = _gauss(x, 99.0, L)  # straddles x = L
    assert np.array_equal(_periodic_shift(h, 3 * dx, dx), np.roll(h, 3))
    moved = _periodic_shift(h, 2.3, dx)
    # linear interpolation: error O(dx^2 h'') against the exact translate
    assert np.max(np.abs(moved - _gauss(x, 101.3, L))) < 0.5 * dx**2 * 6.0 / 25.0
    assert np.mean(moved) == pytest.approx(np.mean(h), rel=1e-14)
    rho = np.stack([np.linspace(0.4, 1.0, n)] * 3, axis=1)  # columns x levels
    r = _periodic_shift(rho, -7.9, dx)
    assert r.shape == rho.shape and r.min() >= 0.4 - 1e-15 and r.max() <= 1.0 + 1e-15


def test_anderson_on_a_linear_problem_terminates_like_gmres():
    """For R(u) = A u - b and a fixed preconditioner P, the type-II Anderson
    iteration of depth m >= n is GMRES: it reaches the solution in at most
    n + 1 iterations, where the plain iteration u + P^-1(b - A u) crawls."""
    rng = np.random.default_rng(3)
    n = 8
    A = 4.0 * np.eye(n) + rng.normal(scale=0.9, size=(n, n))
    b = rng.normal(size=n)
    P = np.diag(np.diag(A))
    exact = np.linalg.solve(A, b)

    def run(depth, iters):
        aa = Anderson(depth)
        u = np.zeros(n)
        for _ in range(iters):
            d = np.linalg.solve(P, b - A @ u)
            step = aa.step(u, d) if aa.active else d
            aa.record(u, d)
            u = u + step
        return np.max(np.abs(u - exact))

    plain = run(0, n + 1)
    assert plain > 1e-3  # the plain iteration is far from converged
    assert run(n, n + 1) < 1e-10 * np.max(np.abs(exact))


def test_newton_start_changes_iterations_not_the_solution():
    """Fixed steps on a travelling bump: the extrapolated and the translated
    start give the same discrete solution to the Newton tolerance, and the
    automatic choice does take the translated start."""
    ref = structured_mesh(40.0, 80, 10, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, Material())
    st = initial_state(prob, None, 4.0, 5.0, 10.0)
    out = {}
    for start in ("extrapolation", "auto", "travelling"):
        ts = TimeStepper(prob, st, "bdf2", dt=0.25, adaptive=False, newton_tol=1e-10,
                         newton_max=40, newton_start=start)
        for _ in ts.advance(8.0):
            pass
        out[start] = ts
    ref_state = out["extrapolation"].state
    assert all(ts.stats["cuts"] == 0 for ts in out.values())  # the same steps
    assert out["extrapolation"].stats["travelling_starts"] == 0
    assert out["auto"].stats["travelling_starts"] > 0
    assert out["travelling"].stats["travelling_starts"] == out["travelling"].nstep - 1
    for start in ("auto", "travelling"):
        s = out[start].state
        assert np.max(np.abs(s.h - ref_state.h)) < 1e-7
        assert np.max(np.abs(s.rho - ref_state.rho)) < 1e-7
    assert np.max(ref_state.h) < np.max(st.h) - 0.1  # the bump did move and spread


def test_unknown_newton_start_is_refused():
    ref = structured_mesh(10.0, 10, 2, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, Material())
    st = initial_state(prob, None, 1.0, 2.0, 5.0)
    with pytest.raises(ValueError, match="valid values: 'auto', 'extrapolation', 'travelling'"):
        TimeStepper(prob, st, newton_start="shifted")


@pytest.mark.parametrize("cells,degree,period", [("tri", 1, 1), ("tri", 2, 2), ("quad", 1, 1),
                                                 ("quad", 2, 2)])
def test_translated_state_has_the_translated_jacobian(cells, degree, period):
    """The kept LU is reused in the wave's frame: on a periodic, uniform mesh the
    Jacobian at a state moved by whole mesh periods is the permuted Jacobian
    (S J S^T, S the column shift), which the stepper's solve relies on."""
    ref = structured_mesh(20.0, 20, 4, cells, degree)
    assert _column_period(ref) == period
    prob = AvalancheProblem(ref, SLOPE, Material())
    st = initial_state(prob, None, 3.0, 3.0, 6.0)
    N, nl, nc = ref.N, ref.nlev, ref.ncol
    m = 3 * period
    perm = np.concatenate([np.roll(np.arange(N), m * nl), N + np.roll(np.arange(nc), m)])

    def jac(rho, h):
        ctx = StepContext(0.3, 0.3, 1.0, -rho, -h)
        Q, Psi, Ih = prob.column_integrals(rho)
        F = prob.fields(rho, h, ctx, Q, Psi)
        return prob.coupled_jacobian(rho, h, F, ctx, Ih).toarray()

    J0 = jac(st.rho, st.h)
    x = np.concatenate([st.rho, st.h])[perm]  # the state moved by m columns
    J1 = jac(x[:N], x[N:])
    assert np.max(np.abs(J1 - J0[np.ix_(perm, perm)])) < 1e-10 * np.max(np.abs(J0))
    # and a shift by a non-period (P2: a vertex column onto a midpoint column) is not one
    if period == 2:
        bad = np.concatenate([np.roll(np.arange(N), nl), N + np.roll(np.arange(nc), 1)])
        x = np.concatenate([st.rho, st.h])[bad]
        assert np.max(np.abs(jac(x[:N], x[N:]) - J0[np.ix_(bad, bad)])) > 1e-3


def test_kept_factorization_follows_the_wave():
    """On a travelling wave the factorization is kept across steps (moved with
    the wave), and the solution is that of a run refactorizing every step."""
    ref = structured_mesh(40.0, 80, 10, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, Material())
    st = initial_state(prob, None, 4.0, 5.0, 10.0)
    out = {}
    for age in (1, 25):
        ts = TimeStepper(prob, st, "bdf2", dt=0.25, adaptive=False, newton_tol=1e-10,
                         newton_max=40, jacobian_age=age)
        for _ in ts.advance(8.0):
            pass
        out[age] = ts
    assert out[1].stats["jacobians"] >= out[1].nstep
    assert out[25].stats["translated_factorizations"] > 0
    assert out[25].stats["jacobians"] < out[1].stats["jacobians"]
    assert np.max(np.abs(out[25].state.h - out[1].state.h)) < 1e-7
    assert np.max(np.abs(out[25].state.rho - out[1].state.rho)) < 1e-7
