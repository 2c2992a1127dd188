"""Travelling waves: the Newton solve, its exact Jacobian, the discrete mass balance,
the wave as a fixed point of the co-moving stepper, its stability against a
time-dependent run, continuation, and bad input."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from pft_fem import Material, ParameterError
from pft_fem.avalanche.frame import FrameController, FrameOptions
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem, AvalancheState, StepContext
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.nonlinear import ConvergenceError
from pft_fem.steady import h_stop
from pft_fem.travelling.continuation import continue_family, family_at
from pft_fem.travelling.spectrum import mass_mode, spectrum
from pft_fem.travelling.wave import TravellingWaveProblem

M = Material()
SLOPE = 0.633
HS = h_stop(SLOPE, M)


HB = 1.045 * HS  # near the bed of the family's waves of this size
# the [avalanche] section of the mesh of the `start` fixture, for the CLI tests
WAVE_MESH = f"""[avalanche]
slope = {SLOPE}
L = 250.0
Nx = 250
Nz = 8
domain = "open"
"""


@pytest.fixture(scope="module")
def start():
    """A co-moving run of a bump on a small open domain (1 grain, 8 levels) to t = 200:
    the state, its speed and excess mass."""
    ref = structured_mesh(250.0, 250, 8, "tri", 1, periodic=False)
    prob = AvalancheProblem(ref, SLOPE, M, inflow_thickness=HB)
    st = initial_state(prob, HB, 4.0, 10.0, 190.0)
    fc = FrameController(FrameOptions(mode="front", speed=1.0, target=0.85), ref.x_col, ref.L,
                         HB)
    ts = TimeStepper(prob, st, "bdf2", frame=fc, rtol=3e-3, atol=3e-3)
    for _ in ts.advance(200.0):
        pass
    s = ts.state
    mass = float(ref.column_weights() @ (s.h - HB))
    return prob, s.rho, s.h, ts.frame_speed, mass


@pytest.fixture(scope="module")
def wave(start):
    prob, rho, h, c, mass = start
    twp = TravellingWaveProblem(prob, fixed="excess_mass", mass=mass)
    return twp, twp.solve(twp.start_from(rho, h, c))


def test_the_window_mass_is_the_integral_of_h_behind_the_front(wave):
    """``window_mass``: the whole mass over the window behind the front, against
    adaptive quadrature of the interpolated thickness; with the window the excess mass
    and the bed's share add up; a window longer than the domain behind the front is nan."""
    from scipy.integrate import quad

    twp, w = wave
    x = twp.problem.ref.x_col
    m = w.measures(0.1, 80.0)
    xf = m["x_front"]
    ref = quad(lambda s: np.interp(s, x, w.h), xf - 80.0, xf, limit=400, points=x[
        (x > xf - 80.0) & (x < xf)][:390], epsabs=1e-11)[0]
    assert m["window_mass"] == pytest.approx(ref, rel=1e-10)
    full = w.measures(0.1, xf)  # the whole domain behind the front: bed plus excess
    ahead = float(np.trapezoid(np.interp(np.linspace(xf, x[-1], 2001), x, w.h),
                               np.linspace(xf, x[-1], 2001)))
    assert full["window_mass"] + ahead == pytest.approx(
        m["excess_mass"] + w.h_bed * float(x[-1] - x[0]), rel=1e-6)
    assert math.isnan(w.measures(0.1, xf + 1.0)["window_mass"])
    assert "window_mass" not in w.measures(0.1)


def test_newton_lands_on_a_wave_quadratically(wave):
    twp, w = wave
    r = np.array(w.newton.residuals)
    assert r[-1] < 1e-10 and len(r) <= 12
    # quadratic at the end (the exact Jacobian): r_{k+1} <= C r_k^2 while above round-off
    # (a linear rate q would give r_{k+1} / r_k^2 = q / r_k, growing without bound)
    k = np.nonzero((r[1:] > 1e-12) & (r[:-1] < 1e-2))[0][-2:]
    assert len(k) == 2 and np.all(r[k + 1] <= 1e4 * r[k] ** 2), r
    m = w.measures()
    assert m["h_max"] > w.h_bed + 0.3 and 0.3 < m["speed"] < 2.0


def test_bordered_jacobian_is_exact(wave):
    twp, w = wave
    x = twp.pack(w.rho, w.h, w.speed, w.h_bed)
    A = twp.jacobian(x)
    rng = np.random.default_rng(2)
    v = rng.normal(size=len(x))
    v[: twp.N] *= (twp.problem.ref.lev > 0)
    errs = []
    for e in (1e-5, 5e-6):
        d = (twp.residual(x + e * v) - twp.residual(x - e * v)) / (2 * e)
        errs.append(np.linalg.norm(d - A @ v) / np.linalg.norm(A @ v))
    twp.residual(x)  # restore the bed thickness
    assert errs[-1] < 1e-6, errs


@pytest.mark.parametrize("surface", ["dn", "dz"])
def test_the_frame_speed_derivative_is_exact(wave, surface):
    """dR/dc, assembled from the forms (advection, the frame term of W, the flux
    J - c h, its upwind term, the outflow), against central differences of the
    residual: their error falls as e^2 towards it, to 1e-8 relative."""
    twp0, w = wave
    p = AvalancheProblem(w.problem.ref, SLOPE, M, surface_condition=surface,
                         inflow_thickness=w.h_bed)
    twp = TravellingWaveProblem(p)
    rng = np.random.default_rng(5)
    rho = np.minimum(w.rho + 0.01 * rng.normal(size=w.rho.size), 1.0)  # off the wave
    h = w.h * (1.0 + 0.01 * rng.normal(size=w.h.size))
    c = w.speed
    exact = twp.dresidual_dc(rho, h, c)
    errs = []
    for e in (4e-4, 1e-4):
        d = (twp.steady_residual(rho, h, c + e) - twp.steady_residual(rho, h, c - e)) / (2 * e)
        errs.append(np.max(np.abs(d - exact)) / np.max(np.abs(exact)))
    assert errs[1] < 1e-8 and errs[1] < 0.2 * errs[0], errs  # e^2: 1/16
    with pytest.raises(ValueError, match="moving frame"):
        p.frame_derivative(rho, h, None, StepContext.steady(p.ref.N, p.ref.ncol), None)


def test_discrete_mass_balance_is_exact(wave):
    """The flux leaving behind equals the bed entering ahead: h(0) = h_bed + J(0)/c
    holds exactly, so a jammed deposit (J = 0) leaves with the bed's thickness."""
    twp, w = wave
    p = w.problem
    ctx = StepContext.steady(p.ref.N, p.ref.ncol, frame=w.speed)
    inflow, outflow = p.boundary_rates(w.rho, w.h, ctx)
    assert outflow == pytest.approx(inflow, rel=1e-10)
    assert inflow == pytest.approx(w.speed * w.h_bed, rel=1e-9)
    F0 = p.outflow_flux(w.h, p.column_integrals(w.rho)[2], w.speed)[0]  # J(0) - c h(0)
    J0 = F0 + w.speed * w.h[0]
    assert w.h[0] - w.h_bed == pytest.approx(J0 / w.speed, abs=1e-10)
    assert 0 <= J0 < 0.05 * np.max(p.column_velocity(w.rho, w.h)[1])  # nearly jammed


def test_the_columns_carry_the_flux_the_mass_balance_gives(wave):
    """In the wave frame J(xi) = c (h(xi) - h_bed) (Eq. 31, steady): the flux of every
    column behind the front computed from the field (the column integral of v_x, with
    the recovered slope) is the one the thickness and the speed give, to 1e-4 of the
    largest -- the premise of `benchmarks/studies/joint_fit.py balance`.  (The 10 grains at
    the front, where h jumps, are excluded: there the nodal flux is up to 8 % off on
    this 1-grain mesh, 1.4e-3 of the largest 4-6 grains behind.)"""
    from pft_fem.avalanche.frame import front_position

    twp, w = wave
    J = w.problem.column_velocity(w.rho, w.h)[1]
    bal = w.speed * (w.h - w.h_bed)
    x = w.problem.ref.x_col
    body = x < front_position(x, w.h, w.h_bed, 0.1) - 10.0
    assert body.sum() > 100 and bal[body].max() > 0.5 * bal.max()
    assert np.max(np.abs(J - bal)[body]) < 1e-4 * bal.max()


def test_the_wave_is_a_fixed_point_of_the_comoving_stepper(wave):
    """Time stepping in the frame of the wave's speed leaves it where it is (up to its
    slow instability, seeded by round-off)."""
    twp, w = wave
    p = w.problem
    fc = FrameController(FrameOptions(mode="fixed", speed=w.speed), p.ref.x_col, p.ref.L,
                         w.h_bed)
    ts = TimeStepper(p, w.state(), "bdf2", frame=fc, newton_tol=1e-10, dt=1.0, dt_max=5.0)
    for _ in ts.advance(40.0):
        pass
    assert np.max(np.abs(ts.state.h - w.h)) < 1e-6
    assert np.max(np.abs(ts.state.rho - w.rho)) < 1e-6


def test_growth_rate_agrees_with_the_time_dependent_run(wave):
    """The leading eigenvalue of the co-moving linearization against the growth of a
    small perturbation along its eigenvector in a time-dependent run (two solvers)."""
    twp, w = wave
    sp = spectrum(twp, w, k=6)
    assert sp.translation is not None  # the exact translation mode is found
    lam, v = sp.leading_mode()
    v = np.real(v * np.exp(-1j * np.angle(v[np.argmax(np.abs(v))])))
    p = w.problem
    N, nc = p.ref.N, p.ref.ncol
    v = v / np.max(np.abs(v[N: N + nc]))
    wts = p.ref.column_weights()
    eps = 0.02
    st = AvalancheState(0.0, np.minimum(w.rho + eps * v[:N], 1.0), w.h + eps * v[N: N + nc])
    fc = FrameController(FrameOptions(mode="fixed", speed=w.speed), p.ref.x_col, p.ref.L,
                         w.h_bed)
    ts = TimeStepper(p, st, "bdf2", frame=fc, rtol=1e-4, atol=1e-4, dt_max=2.0)
    t, dm = [], []
    m0 = float(wts @ (w.h - w.h_bed))
    for T in (30.0, 60.0, 90.0, 120.0):  # before the neutral drift of the frame shows
        for _ in ts.advance(T):
            pass
        t.append(ts.t)
        dm.append(float(wts @ (ts.state.h - w.h_bed)) - m0)
    rate = np.polyfit(t, np.log(np.abs(dm)), 1)[0]
    assert rate == pytest.approx(lam.real, rel=0.05, abs=2e-4), (rate, lam)


def test_continuation_in_the_excess_mass(wave):
    """Along the family, heavier waves are longer and ride thinner beds."""
    twp, w = wave
    mass0 = twp.mass
    fam = continue_family(twp, w, "excess_mass", ds=0.05, steps=3)
    twp.mass = mass0
    twp.problem.inflow_thickness = w.h_bed
    assert len(fam.points) == 4
    ms = [pt.wave.measures() for pt in fam.points]
    masses = [m["excess_mass"] for m in ms]
    assert np.all(np.diff(masses) > 0)
    assert np.all(np.diff([m["width"] for m in ms]) > 0)
    assert np.all(np.diff([m["h_bed"] for m in ms]) < 0)
    for pt, m in zip(fam.points, ms, strict=True):
        assert m["excess_mass"] == pytest.approx(pt.parameter, rel=1e-9)


def test_the_family_at_given_values_is_the_arclength_family(wave):
    """Natural continuation at given values (tangent predictor, no arclength) lands on
    the waves the pseudo-arclength family passes through at those values."""
    twp, w = wave
    mass0 = twp.mass
    arc = continue_family(twp, w, "excess_mass", ds=0.1, steps=3)
    twp.mass = mass0
    twp.problem.inflow_thickness = w.h_bed
    values = [pt.parameter for pt in arc.points[2:]]
    for corrector in ("newton", "chord"):
        nat = family_at(twp, w, "excess_mass", values, corrector=corrector)
        twp.mass = mass0
        twp.problem.inflow_thickness = w.h_bed
        assert [pt.parameter for pt in nat.points[1:]] == values, nat.stopped
        for a, b in zip(arc.points[2:], nat.points[1:], strict=True):
            assert b.wave.speed == pytest.approx(a.wave.speed, rel=1e-8)
            assert b.wave.h_bed == pytest.approx(a.wave.h_bed, rel=1e-8)
            if corrector == "newton":
                assert b.iterations <= 6


def test_the_bordered_lu_solves_as_colamd_without_filling_the_band(wave):
    """A band bordered by dense rows whose entries beat the diagonal: ``BorderedLU``
    (band first, border rows scaled, one refinement step) solves it to round-off with
    the band's fill, where the same order unscaled pivots the border rows into the band;
    the wave's Jacobian and its continuation bordering are factorized that way and solve
    as COLAMD does."""
    import scipy.sparse as sp

    from pft_fem.nonlinear import BORDERED, BorderedLU, splu
    from pft_fem.nonlinear.linear import OrderedLU
    from pft_fem.travelling.continuation import bordered

    rng = np.random.default_rng(4)
    n, k = 600, 2
    J = sp.diags([np.full(n - 1, 0.3), np.full(n, 1.0), np.full(n - 1, -0.2)], [-1, 0, 1])
    B, C = rng.normal(size=(n, k)), 50.0 * (1.0 + rng.random((k, n)))  # dense border rows
    A = sp.bmat([[J, sp.csr_matrix(B)], [sp.csr_matrix(C), sp.csr_matrix(rng.normal(size=(k, k)))]])
    b = rng.normal(size=n + k)
    lu = BorderedLU(A, np.arange(n))
    x = lu.solve(b)
    assert np.linalg.norm(A @ x - b) < 1e-12 * np.linalg.norm(b) * np.linalg.norm(x)
    assert np.allclose(x, splu(A, BORDERED).solve(b), rtol=0, atol=1e-10 * np.abs(x).max())
    assert lu.nnz < 10 * (n + k)  # L, U of the tridiagonal band, two dense rows and columns
    assert OrderedLU(A, np.arange(n + k)).nnz > 5 * lu.nnz  # unscaled: the rows pivot in
    with pytest.raises(ValueError, match="first 3 of the 602 unknowns"):
        BorderedLU(A, [0, 0, 1])
    twp, w = wave
    xw = twp.pack(w.rho, w.h, w.speed, w.h_bed)
    Aw = twp.jacobian(xw)
    T = bordered(Aw, rng.normal(size=Aw.shape[0]), 1e-3 * rng.normal(size=Aw.shape[0]), 0.5)
    for mat, lu in ((Aw, twp.factorize(xw)), (T, twp.lu_of(T))):
        assert isinstance(lu, BorderedLU)
        r = rng.normal(size=mat.shape[0])
        ref = splu(mat, BORDERED).solve(r)
        assert np.max(np.abs(lu.solve(r) - ref)) < 1e-9 * np.max(np.abs(ref))


def test_the_chord_corrector_lands_on_the_newton_waves_with_fewer_factorizations(wave):
    """Natural continuation in the slope: the chord iteration (a kept LU, Anderson)
    reaches the waves of the Newton corrector to the solver's tolerance, with fewer
    factorizations than Newton has iterations; a corrector that does not exist is
    refused."""
    twp, w = wave
    p0, mass0 = twp.problem.slope, twp.mass
    values = [p0 + 0.006, p0 + 0.012]
    fams = {}
    for corrector in ("newton", "chord"):
        fams[corrector] = family_at(twp, w, "slope", values, corrector=corrector)
        twp.set_parameter("slope", p0)
        twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed
        assert len(fams[corrector].points) == 3, fams[corrector].stopped
    for a, b in zip(fams["newton"].points[1:], fams["chord"].points[1:], strict=True):
        assert b.wave.speed == pytest.approx(a.wave.speed, rel=1e-8)
        assert b.wave.h_bed == pytest.approx(a.wave.h_bed, rel=1e-8)
        assert np.max(np.abs(b.wave.h - a.wave.h)) < 1e-8
        assert b.wave.newton.factorizations < a.wave.newton.iterations
    with pytest.raises(ValueError, match="'chord', 'newton'"):
        family_at(twp, w, "slope", values, corrector="broyden")


def test_a_step_shrinks_while_its_predictor_residual_is_too_large(wave, monkeypatch):
    """With a residual bound that no predictor meets, every step to a value shrinks the
    allowed number of times, down to the floor, before a corrector runs (more, smaller
    steps: corrector calls counted; at most 1 / floor per value) and the family still
    lands on the same waves at the given values."""
    import pft_fem.travelling.continuation as cont

    twp, w = wave
    p0, mass0 = twp.problem.slope, twp.mass
    values = [p0 + 0.006, p0 + 0.012]

    def family(control):
        monkeypatch.setattr(cont, "PREDICTOR", control)
        calls = []
        solve = TravellingWaveProblem.solve
        monkeypatch.setattr(TravellingWaveProblem, "solve",
                            lambda self, x0, **kw: calls.append(1) or solve(self, x0, **kw))
        fam = family_at(twp, w, "slope", values)
        monkeypatch.setattr(TravellingWaveProblem, "solve", solve)
        twp.set_parameter("slope", p0)
        twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed
        assert [pt.parameter for pt in fam.points[1:]] == values, fam.stopped
        return fam, len(calls)

    ref, n_ref = family(dict(cont.PREDICTOR))
    small, n_small = family({"residual": 1e-14, "smallest": 0.5, "shrinks": 2,
                             "floor": 0.125})
    # steps of a half, a quarter, then an eighth of the distance (the floor) at most
    assert n_ref == 2 and 4 * len(values) <= n_small <= 9 * len(values)
    for a, b in zip(ref.points[1:], small.points[1:], strict=True):
        assert b.wave.speed == pytest.approx(a.wave.speed, rel=1e-8)
        assert np.max(np.abs(b.wave.h - a.wave.h)) < 1e-8


@pytest.mark.parametrize("corrector", ["newton", "chord"])
def test_a_family_that_ends_before_the_value_stops_with_the_reason(wave, monkeypatch,
                                                                   corrector):
    """Correctors that fail beyond a slope p_end short of the value (a family ending
    there): the successful steps towards p_end get ever shorter; the family stops at the
    step floor with that reason, its last point below p_end, in a bounded number of
    corrector calls (they reset the halvings: without the floor this never ended)."""
    import pft_fem.travelling.continuation as cont

    twp, w = wave
    p0, mass0 = twp.problem.slope, twp.mass
    p_end = p0 + 0.0037
    monkeypatch.setattr(cont, "PREDICTOR", {"residual": 1.0, "smallest": 0.5,
                                            "shrinks": 1, "floor": 0.25})
    calls, real = [], cont.corrector_at

    def corrector_at(twp_, name, pn, guess, lu, corr, maxiter, tries=None):
        calls.append(pn)
        if len(calls) > 200:
            raise RuntimeError("the family did not stop")
        if pn > p_end:
            raise ConvergenceError(f"no wave beyond {p_end}", [1.0], [], guess)
        return real(twp_, name, pn, guess, lu, "newton", maxiter, tries)

    monkeypatch.setattr(cont, "corrector_at", corrector_at)
    monkeypatch.setattr(cont, "arclength_to", lambda *a: (None, "the family ends"))
    fam = family_at(twp, w, "slope", [p0 + 0.01], max_splits=2, corrector=corrector)
    twp.set_parameter("slope", p0)
    twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed
    assert len(fam.points) == 1 and "no wave reached" in fam.stopped, fam.stopped
    if corrector == "newton":
        assert "step fell below" in fam.stopped and "may end there" in fam.stopped
    assert max(c for c in calls if c <= p_end) < p_end and len(calls) < 100


def test_after_a_failed_chord_the_steps_to_the_same_value_go_to_newton(wave, monkeypatch):
    """A chord iteration that cannot converge (one iteration allowed) is tried on the
    first step to each value only; every step is then taken by Newton (the steps halved
    by the predictor control: several per value), and the waves are the Newton
    corrector's."""
    import pft_fem.travelling.continuation as cont
    import pft_fem.travelling.wave as wave_mod

    twp, w = wave
    p0, mass0 = twp.problem.slope, twp.mass
    values = [p0 + 0.006, p0 + 0.012]

    def reset():
        twp.set_parameter("slope", p0)
        twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed

    monkeypatch.setattr(cont, "PREDICTOR", {"residual": 1e-14, "smallest": 0.5,
                                            "shrinks": 1, "floor": 0.25})
    monkeypatch.setitem(wave_mod.CHORD, "iterations", 1)
    calls, solve = [], TravellingWaveProblem.solve
    monkeypatch.setattr(TravellingWaveProblem, "solve", lambda self, x0, **kw: calls.append(
        bool(kw.get("chord"))) or solve(self, x0, **kw))
    fam = family_at(twp, w, "slope", values)
    monkeypatch.setattr(TravellingWaveProblem, "solve", solve)
    reset()
    newton = family_at(twp, w, "slope", values, corrector="newton")
    reset()
    assert [pt.parameter for pt in fam.points[1:]] == values, fam.stopped
    assert calls.count(True) == len(values)  # one chord attempt per value
    assert calls.count(False) >= 2 * len(values)  # Newton on every step, >= 2 per value
    for a, b in zip(newton.points[1:], fam.points[1:], strict=True):
        assert b.wave.speed == pytest.approx(a.wave.speed, rel=1e-8)
        assert np.max(np.abs(b.wave.h - a.wave.h)) < 1e-8


def test_a_problem_with_other_parameters_is_the_problem_built_with_them(start):
    """``with_parameters`` (a copy sharing the mesh operators) gives the residual and
    Jacobian of a problem built from scratch with the new slope and material, and leaves
    the original unchanged."""
    prob, rho, h, c, mass = start
    m2 = M.replace(mu0=1.3, A=5.0)
    hb0 = prob.inflow_thickness
    new = prob.with_parameters(0.66, m2)
    new.inflow_thickness = 1.1 * hb0  # the copy's bed is its own
    assert prob.inflow_thickness == hb0
    new.inflow_thickness = hb0
    fresh = AvalancheProblem(prob.ref, 0.66, m2, inflow_thickness=prob.inflow_thickness,
                             velocity_jacobian=prob.velocity_jacobian)
    ctx = StepContext.steady(prob.ref.N, prob.ref.ncol, frame=c)

    def res_jac(p):
        Q, Psi, Ihat = p.column_integrals(rho)
        F = p.fields(rho, h, ctx, Q, Psi)
        r = np.concatenate([p.rho_residual(rho, F, ctx), p.h_residual(h, ctx, Ihat)])
        return r, p.coupled_jacobian(rho, h, F, ctx, Ihat)

    (r1, J1), (r2, J2), (r0, _) = res_jac(new), res_jac(fresh), res_jac(prob)
    assert np.max(np.abs(r1 - r2)) <= 1e-13 * np.max(np.abs(r2))
    assert abs(J1 - J2).max() <= 1e-13 * abs(J2).max()
    assert np.max(np.abs(r1 - r0)) > 1e-3  # a different problem
    assert (prob.slope, prob.material.mu0) == (SLOPE, M.mu0)


def test_bad_input(start):
    prob, rho, h, c, mass = start
    ref = structured_mesh(20.0, 20, 2, "tri", 1)
    with pytest.raises(ParameterError, match="open domain"):
        TravellingWaveProblem(AvalancheProblem(ref, SLOPE, M))
    twp = TravellingWaveProblem(prob)
    flat = twp.pack(np.ones_like(rho), np.full_like(h, HB), 1.0)
    with pytest.raises(ConvergenceError) as e:
        twp.solve(flat, maxiter=6)
    assert "residual history" in str(e.value)
    assert math.isfinite(e.value.residuals[0])


def _family_case(steps: str) -> str:
    """A travelling-wave case on the small test mesh from ``start.npz`` beside it, the
    family in the excess mass with these ``[continuation]`` lines."""
    return f"""kind = "travelling_wave"
{WAVE_MESH}[frame]
target = 0.85
[travelling_wave]
start = "file"
start_file = "start.npz"
fixed = "excess_mass"
eigenvalues = 0
[continuation]
parameter = "excess_mass"
{steps}
stability_every = 0
"""


@pytest.mark.slow  # 15 s
def test_family_case_resumes_from_its_last_point(wave, tmp_path):
    """A travelling_wave case started from a wave file writes its family point by point;
    run again with --resume and more steps, it keeps the points it has and goes on
    from the last one (the same points as one uninterrupted run)."""
    import csv

    from pft_fem.cli import main
    from pft_fem.io import save_npz

    twp, w = wave
    save_npz(tmp_path / "start.npz", **w.arrays())
    (tmp_path / "tw.toml").write_text(_family_case("ds = 0.05\ndirection = -1"))

    def family(out):
        with open(out / "family.csv", newline="") as fh:
            return [{k: float(v) for k, v in r.items() if k in ("excess_mass", "speed")}
                    for r in csv.DictReader(fh)]

    case = str(tmp_path / "tw.toml")
    assert main(["run", case, "--out", str(tmp_path / "a"), "-q", "--set",
                 "continuation.steps=2"]) == 0
    first = family(tmp_path / "a")
    assert main(["run", case, "--out", str(tmp_path / "a"), "-q", "--resume", "--set",
                 "continuation.steps=4"]) == 0
    resumed = family(tmp_path / "a")
    assert "resumed the family after point 2" in (tmp_path / "a" / "run.log").read_text()
    assert main(["run", case, "--out", str(tmp_path / "b"), "-q", "--set",
                 "continuation.steps=4"]) == 0
    straight = family(tmp_path / "b")
    assert len(first) == 2 and len(resumed) == len(straight) == 4
    assert resumed[:2] == first
    for r, s in zip(resumed, straight, strict=True):
        assert r["excess_mass"] == pytest.approx(s["excess_mass"], rel=1e-6)
        assert r["speed"] == pytest.approx(s["speed"], rel=1e-8)
    # the mass mode of each point is the family's slope between its neighbours, to the
    # family's own steps (ds = 0.05: 5.6 % at point 1 with the paper's dz condition, 3 %
    # at ds = 0.02; the exact check, at +-1 % of the mass with the phase column held, is
    # test_the_mass_mode_is_the_slope_of_the_family_of_re_solved_waves)
    with open(tmp_path / "b" / "family.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    m, hb, dh = ([float(r[k]) for r in rows] for k in ("excess_mass", "h_bed", "dh_bed_dM"))
    for i in (1, 2):
        assert dh[i] == pytest.approx((hb[i + 1] - hb[i - 1]) / (m[i + 1] - m[i - 1]),
                                      rel=0.08)
    for r in rows:
        assert float(r["mass_mode_rate"]) == pytest.approx(-float(r["speed"]) *
                                                           float(r["dh_bed_dM"]))
        assert r["mass_mode_stable"] == str(float(r["mass_mode_rate"]) < 0)
    with open(tmp_path / "b" / "summary.csv", newline="") as fh:
        summ = next(csv.DictReader(fh))
    assert float(summ["dh_bed_dM"]) == pytest.approx(mass_mode(twp, w).dh_bed_dM, rel=1e-6)


def test_the_family_s_flux_balance_is_that_of_each_point_s_wave(wave, tmp_path):
    """``[continuation] flux_balance``: family.csv's flux_fraction of each point is the
    mass balance of the wave saved for it against the steady flux, column by column
    here from the steady solver's flow rule (the weights its excess mass)."""
    import csv

    from pft_fem.cli import main
    from pft_fem.io import save_npz
    from pft_fem.steady.chute import flow_rule

    twp, w = wave
    save_npz(tmp_path / "start.npz", **w.arrays())
    (tmp_path / "tw.toml").write_text(_family_case("values = [40.0]\nflux_balance = true"))
    assert main(["run", str(tmp_path / "tw.toml"), "--out", str(tmp_path / "a"), "-q"]) == 0
    with open(tmp_path / "a" / "family.csv", newline="") as fh:
        row = next(csv.DictReader(fh))
    p = np.load(tmp_path / "a" / "points" / "0001.npz")
    x, h, c, hb = p["x_col"], p["h"], float(p["speed"]), float(p["h_bed"])
    xf = float(row["x_front"])
    body = (h > max(HS * (1 + 1e-3), hb)) & (x <= xf)
    cos = 1.0 / math.hypot(1.0, SLOPE)
    fr = flow_rule([SLOPE], np.sort(h[body]), M, relative=False, keep_profiles=False)
    js = dict(zip(np.sort(h[body]), np.asarray(fr["froude"]) * np.sqrt(np.sort(h[body]) * cos)
                  * np.sort(h[body]), strict=True))
    ratio = np.array([c * (hh - hb) / js[hh] for hh in h[body]])
    wts = (h[body] - hb) * np.gradient(x)[body]
    assert float(row["flux_fraction"]) == pytest.approx(np.average(ratio, weights=wts),
                                                        rel=1e-5)
    assert 0.0 < float(row["flux_fraction"]) < 2.0


def test_a_continuation_in_a_parameter_the_mixing_does_not_use_is_refused(tmp_path, capsys):
    from pft_fem.cli import main

    case = str(Path(__file__).resolve().parents[1] / "cases" / "travelling_wave_fig11.toml")
    assert main(["run", case, "--out", str(tmp_path / "x"), "-q", "--set",
                 'continuation.parameter="mixing_a"']) == 2
    assert "[continuation] parameter = 'mixing_a': [material] mixing = 'power' does not use " \
        "it" in capsys.readouterr().err


@pytest.mark.parametrize("values,match", [
    ("[0.0]", r"slope = 0.0 is out of range \(0, inf\)"),
    ("[0.7, -1]", "slope = -1 is out of range"),
    ("['a']", "values must be a list of numbers"),
])
def test_continuation_values_are_checked_before_the_run(values, match, tmp_path, capsys):
    """A [continuation] value out of its parameter's range is a case error naming the
    key, before any wave is solved."""
    from pft_fem.cli import main

    case = str(Path(__file__).resolve().parents[1] / "cases" / "travelling_wave_fig11.toml")
    assert main(["run", case, "--out", str(tmp_path / "x"), "-q", "--set",
                 f"continuation.values={values}"]) == 2
    assert re.search(match, capsys.readouterr().err)


def test_an_avalanche_case_starts_on_a_wave_file(wave, tmp_path, capsys):
    """[initial] rho = "wave": an avalanche case started on a travelling_wave run's wave
    (the bed and the frame's speed its own) stays on it; wave_scale scales h - h_bed;
    the keys are refused where they cannot apply."""
    from pft_fem.cli import main
    from pft_fem.io import save_npz

    twp, w = wave
    save_npz(tmp_path / "wave.npz", **w.arrays())
    base = f"""kind = "avalanche"
{WAVE_MESH}[frame]
mode = "fixed"
speed = 0.5
[time]
t_end = 10.0
newton_tol = 1e-10
[output]
interval = 5.0
vtu_every = 0
plots = false
"""
    (tmp_path / "a.toml").write_text(base + '[initial]\nrho = "wave"\nwave_file = "wave.npz"\n')
    assert main(["run", str(tmp_path / "a.toml"), "--out", str(tmp_path / "a"), "-q"]) == 0
    with np.load(tmp_path / "a" / "final_state.npz") as z:
        assert float(z["t"]) == pytest.approx(10.0)
        assert np.max(np.abs(z["h"] - w.h)) < 1e-6
        assert np.max(np.abs(z["rho"] - w.rho)) < 1e-6
    ts = np.genfromtxt(tmp_path / "a" / "timeseries.csv", delimiter=",", names=True)
    assert np.allclose(ts["frame_speed"][1:], w.speed, rtol=1e-12)  # not the case's 0.5
    assert np.allclose(ts["inflow"][1:], w.speed * w.h_bed, rtol=1e-9)  # the wave's bed

    (tmp_path / "b.toml").write_text(base + '[initial]\nrho = "wave"\nwave_file = "wave.npz"\n'
                                     'wave_scale = 1.05\n')
    assert main(["run", str(tmp_path / "b.toml"), "--out", str(tmp_path / "b"), "-q",
                 "--set", "time.t_end=1", "--set", "output.interval=1"]) == 0
    with np.load(tmp_path / "b" / "profiles.npz") as z:
        assert np.allclose(z["h"][0], w.h_bed + 1.05 * (w.h - w.h_bed), rtol=1e-12)

    bad = {"no file": ('[initial]\nrho = "wave"\n', "needs wave_file"),
           "bed": ('[initial]\nrho = "wave"\nwave_file = "wave.npz"\n[bed]\n'
                   'thickness_over_h_stop = 1.0\n', "the bed is the wave's"),
           "scale alone": ("[initial]\nwave_scale = 1.1\n", "only with rho = 'wave'"),
           "final state": ('[initial]\nrho = "wave"\nwave_file = "a/final_state.npz"\n',
                           "holds no wave speed or bed thickness")}
    for name, (extra, message) in bad.items():
        (tmp_path / "bad.toml").write_text(base + extra)
        capsys.readouterr()
        assert main(["run", str(tmp_path / "bad.toml"), "--out", str(tmp_path / name),
                     "-q"]) == 2, name
        assert message in capsys.readouterr().err, name


def test_the_eigenvalue_search_marches_right_to_an_isolated_unstable_one():
    """A pencil with known eigenvalues: a dense cluster of damped ones near zero and one
    isolated at +0.55.  The pass nearest the shift alone misses it (it is farther than
    the k-th nearest); the passes from scan_to back to the first disc find it, and
    every real eigenvalue between the first disc and scan_to is among those returned."""
    import scipy.sparse as sp_

    from pft_fem.travelling.spectrum import leading_eigenvalues

    rng = np.random.default_rng(0)
    lam = np.concatenate([-np.linspace(1e-3, 0.05, 40), -np.linspace(0.1, 5.0, 60), [0.55]])
    n = lam.size
    Q = np.linalg.qr(rng.normal(size=(n, n)))[0]  # a similarity: the pencil is not diagonal
    Mdiag = rng.uniform(0.5, 2.0, n)
    A = sp_.csc_matrix(Q @ np.diag(lam * Mdiag) @ Q.T)
    M = sp_.csc_matrix(Q @ np.diag(Mdiag) @ Q.T)
    first, _, s1 = leading_eigenvalues(A, M, k=10, shift=0.01, tol=1e-12)
    assert np.max(first.real) < 0 and len(s1) == 1
    found, V, searched = leading_eigenvalues(A, M, k=10, shift=0.01, tol=1e-12, scan_to=1.0)
    assert np.max(found.real) == pytest.approx(0.55, rel=1e-10)
    (s0, r0), (s1, _) = searched[0], searched[1]
    assert s1 == 1.0 and searched[-1][0] - searched[-1][1] <= s0 + r0  # the discs join
    covered = lam[(lam >= s0 - r0) & (lam <= 1.0)]
    for x in covered:
        assert np.min(np.abs(found - x)) < 1e-8
    i = int(np.argmax(found.real))
    r = A @ V[:, i] - found[i] * (M @ V[:, i])
    assert np.linalg.norm(r) < 1e-8 * np.linalg.norm(V[:, i])


def test_a_wave_placed_on_a_longer_domain_is_the_same_wave(wave, tmp_path):
    """A wave of the 250-grain domain put on a 320-grain one (the inflow ends aligned,
    the deposit extended: ``place_on``, what a start_file of another length does) is a
    wave there after at most two Newton iterations, with the same speed, bed and
    excess mass (the columns are the same grains, shifted)."""
    from pft_fem.travelling.wave import place_on

    twp, w = wave
    ref = twp.problem.ref
    ref2 = structured_mesh(320.0, 320, 8, "tri", 1, periodic=False)
    prob2 = AvalancheProblem(ref2, SLOPE, M, inflow_thickness=w.h_bed)
    rho2, h2 = place_on(ref2, w.rho, w.h, ref.x_col, ref.s_lev)
    tw2 = TravellingWaveProblem(prob2, fixed="excess_mass", mass=twp.mass)
    w2 = tw2.solve(tw2.start_from(rho2, h2, w.speed, w.h_bed))
    assert w2.newton.iterations <= 2
    assert w2.speed == pytest.approx(w.speed, rel=1e-9)
    # a start file of the shorter domain is placed the same way
    from pft_fem.app.builder import read_state_file
    from pft_fem.io import save_npz

    save_npz(tmp_path / "wave.npz", **w.arrays())
    rho3, h3, c3, hb3 = read_state_file(tmp_path / "wave.npz", "start_file", ref2)
    assert np.array_equal(rho3, rho2) and np.array_equal(h3, h2)
    assert (c3, hb3) == (w.speed, w.h_bed)
    assert w2.h_bed == pytest.approx(w.h_bed, rel=1e-9)
    assert float(np.max(w2.h)) == pytest.approx(float(np.max(w.h)), rel=1e-9)


@pytest.mark.slow  # a minute or more: --runslow
def test_the_arclength_fallback_reaches_the_wave_at_the_value(wave):
    """Where a natural step fails, family_at goes on by arclength until the family
    passes the value and corrects there: that wave is the one Newton finds at the value
    directly; and a value the family cannot reach within its points is reported."""
    from pft_fem.travelling.continuation import arclength_to

    twp, w = wave
    mass0 = twp.mass
    x = twp.pack(w.rho, w.h, w.speed, w.h_bed)
    target = 0.9 * mass0
    t = np.zeros_like(x)  # (the natural tangent only sizes the first step)
    got, why = arclength_to(twp, x, mass0, target, "excess_mass", t, "chord", 12, 1e-6,
                             None, 12)
    assert why is None and twp.mass == target
    direct = twp.solve(x)
    twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed
    assert got.speed == pytest.approx(direct.speed, rel=1e-8)
    assert got.h_bed == pytest.approx(direct.h_bed, rel=1e-8)
    none, why = arclength_to(twp, x, mass0, 3.0 * mass0, "excess_mass", t, "chord", 12,
                              1e-6, None, 2)
    twp.mass, twp.problem.inflow_thickness = mass0, w.h_bed
    assert none is None and "2 points, the last at excess_mass" in why


def _on_the_bed(w, ref, nx, nz):
    """The wave ``w`` moved onto an open mesh of ``nx`` columns and ``nz`` levels and
    solved there on its own bed (``h_bed`` fixed): its speed and excess mass."""
    from pft_fem.travelling.wave import transfer

    r2 = structured_mesh(ref.L, nx, nz, "tri", 1, periodic=False)
    p2 = AvalancheProblem(r2, SLOPE, M, inflow_thickness=w.h_bed)
    rho, h = transfer(w.rho, w.h, ref.x_col, ref.s_lev, r2)
    on_family = TravellingWaveProblem(p2, fixed="excess_mass",
                                      mass=float(r2.column_weights() @ (h - w.h_bed)))
    wf = on_family.solve(on_family.start_from(rho, h, w.speed, w.h_bed))
    bed = TravellingWaveProblem(wf.problem, None, fixed="h_bed")
    bed.phase_col = on_family.phase_col
    bed.set_parameter("h_bed", w.h_bed)
    wb = bed.solve(bed.pack(wf.rho, wf.h, wf.speed))
    return wb.speed, float(r2.column_weights() @ (wb.h - wb.h_bed))


@pytest.mark.slow  # a minute or more: --runslow
def test_on_a_given_bed_the_columns_move_the_mass_and_not_the_speed(wave):
    """On one bed the wave's speed is set by the bed (c = F(h_bed)), not by the
    resolution of its front: halving every column twice moves the excess mass by more
    than 5 % and 2 % and the speed by less than 3e-5 (1.1e-5 measured), while doubling
    the levels moves the speed by more than 1 % (docs/results/travelling_waves.md, "Speed
    selection"). All columns are halved here, the far ones too (their 1e-5)."""
    twp, w = wave
    ref = twp.problem.ref
    nx = len(ref.x_col) - 1
    m0 = float(ref.column_weights() @ (w.h - w.h_bed))
    speeds, masses = zip(*[_on_the_bed(w, ref, k * nx, 8) for k in (2, 4)], strict=True)
    for c, m in zip(speeds, masses, strict=True):
        assert abs(c / w.speed - 1) < 3e-5
    assert abs(masses[0] / m0 - 1) > 0.05 and abs(masses[1] / masses[0] - 1) > 0.02
    c16, _ = _on_the_bed(w, ref, nx, 16)
    assert abs(c16 / w.speed - 1) > 1e-2


@pytest.mark.slow  # a minute or more: --runslow
def test_on_its_bed_a_heavier_wave_grows_and_a_lighter_one_decays(wave):
    """The wave's stability on its bed is decided by its mass: the family's waves 2 %
    heavier and 2 % lighter, put on the bed of the wave and followed in its frame, gain
    and lose mass, at first at the rate the mass budget gives from their own deposit,
    c (h_bed - h_bed of the other wave), then exponentially at one rate for both signs
    (docs/results/travelling_waves_methods.md, "The mass mode"). On 0.25-grain columns: on the
    fixture's 1-grain ones the front is pinned to the columns and the lighter wave stops
    on a neighbouring discrete wave."""
    from pft_fem.avalanche.frame import front_position
    from pft_fem.travelling.wave import transfer

    twp, w0 = wave
    ref = structured_mesh(250.0, 1000, 8, "tri", 1, periodic=False)
    x, wts = ref.x_col, ref.column_weights()
    rho, h = transfer(w0.rho, w0.h, twp.problem.ref.x_col, twp.problem.ref.s_lev, ref)

    def on_family(mass, start):
        p = AvalancheProblem(ref, SLOPE, M, inflow_thickness=w0.h_bed)
        tw = TravellingWaveProblem(p, fixed="excess_mass", mass=mass)
        return tw.solve(tw.start_from(*start))

    def tw_of(wv):
        return TravellingWaveProblem(wv.problem, front_position(x, wv.h, wv.h_bed, 0.1),
                                     fixed="excess_mass", mass=float(wts @ (wv.h - wv.h_bed)))

    m0 = float(wts @ (h - w0.h_bed))
    w = on_family(m0, (rho, h, w0.speed, w0.h_bed))
    xf0 = front_position(x, w.h, w.h_bed, 0.1)
    win = x >= xf0 - w.measures()["width"] - 20.0  # the moving wave, its deposit static
    mw = float(wts[win] @ (w.h[win] - w.h_bed))
    rates = []
    for f in (1.02, 0.98):
        o = on_family(f * m0, (w.rho, w.h, w.speed, w.h_bed))
        p = o.problem
        p.inflow_thickness = w.h_bed
        fc = FrameController(FrameOptions(mode="fixed", speed=w.speed), x, ref.L, w.h_bed)
        ts = TimeStepper(p, AvalancheState(0.0, o.rho.copy(), o.h.copy()), "bdf2", frame=fc,
                         rtol=1e-4, atol=1e-4, dt_max=5.0)
        dm = []
        for T in (0.0, 50.0, 600.0, 1100.0, 1600.0):  # (the rates then settle by t = 600)
            for _ in ts.advance(T) if T else ():
                pass
            dm.append(float(wts[win] @ (ts.state.h[win] - w.h_bed)) - mw)
        budget = w.speed * (w.h_bed - o.h_bed) * 50.0
        assert (dm[1] - dm[0]) == pytest.approx(budget, rel=0.1)
        assert abs(dm[4]) > 1.5 * abs(dm[2]) and np.sign(dm[4]) == np.sign(f - 1)
        # exponential, not linear: the second increment is the first times e^(500 rate)
        assert (dm[4] - dm[3]) / (dm[3] - dm[2]) > 1.15
        rates.append([math.log(dm[i + 1] / dm[i]) / 500.0 for i in (2, 3)])
    rates = np.array(rates)
    assert np.max(rates) / np.min(rates) < 1.1, rates  # one rate, both signs
    # the quasi-static rate -c dh_bed/dM (1.29e-3 here) has the sign; the late rate is
    # below it (0.39 of it here; the tail's deposit adjusts part of the way)
    qs = mass_mode(tw_of(w), w).rate
    assert 0.3 * qs < np.min(rates) and np.max(rates) < qs, (rates, qs)


def test_the_mass_mode_is_the_slope_of_the_family_of_re_solved_waves(wave):
    """``mass_mode``'s dh_bed/dM and dc/dM (one linear solve) against central differences
    of the waves solved again at 0.99 M and 1.01 M; the same from a fixed-bed problem; its
    rate is -c dh_bed/dM."""
    twp, w = wave
    m0 = w.measures()["excess_mass"]
    near = []
    for f in (0.99, 1.01):
        tw = TravellingWaveProblem(w.problem, fixed="excess_mass", mass=f * m0)
        tw.phase_col = twp.phase_col
        near.append(tw.solve(tw.pack(w.rho, w.h, w.speed, w.h_bed)))
    dhb = (near[1].h_bed - near[0].h_bed) / (0.02 * m0)
    dc = (near[1].speed - near[0].speed) / (0.02 * m0)
    fresh = []
    lu_of = twp.lu_of
    twp.lu_of = lambda A: fresh.append(1) or lu_of(A)  # counts the fresh factorizations
    try:
        mm = mass_mode(twp, w, lu=twp.last_lu)  # Newton's last LU, refined: no new one
        assert not fresh
        foreign = twp.factorize(twp.pack(near[1].rho, near[1].h, near[1].speed,
                                         near[1].h_bed))
        fresh.clear()
        assert mass_mode(twp, w, lu=foreign).dh_bed_dM == pytest.approx(mm.dh_bed_dM,
                                                                        rel=1e-8)
    finally:
        del twp.lu_of
    assert mm.dh_bed_dM == pytest.approx(dhb, rel=1e-3) and abs(dhb) > 1e-5
    assert mm.dspeed_dM == pytest.approx(dc, rel=1e-3, abs=1e-3 * abs(dhb))
    assert mm.stable == (mm.dh_bed_dM > 0)  # a heavier wave's bed thinner: it grows
    # a fixed-bed problem, its phase column elsewhere (in the body): the phase goes to
    # the wave's front, the same derivative; an LU of another size is replaced
    twh = TravellingWaveProblem(w.problem, 0.6 * w.problem.ref.L, fixed="h_bed")
    assert twh.phase_col != twp.phase_col
    wrong = twh.factorize(twh.pack(w.rho, w.h, w.speed))
    for mh in (mass_mode(twh, w), mass_mode(twp, w, lu=wrong)):
        assert mh.dh_bed_dM == pytest.approx(mm.dh_bed_dM, rel=1e-8)
    assert w.problem.inflow_thickness == w.h_bed


def test_the_mass_mode_accepts_the_round_off_floor_of_its_own_lu(wave, monkeypatch):
    """Iterative refinement cannot go below the round-off floor of the system (about
    1e-11 past the mu0 = 0.5 fold on 0.25-grain fronts, where the 1e-12 test failed on
    every point): with a tolerance no correction meets (not even an exact 0), a reused
    LU is replaced and the exact Jacobian's own LU is accepted once its corrections stop
    halving, with the same derivative; without the floor the solve fails."""
    from pft_fem.travelling import spectrum as stab

    twp, w = wave
    ref = mass_mode(twp, w)
    own = twp.factorize(twp.pack(w.rho, w.h, w.speed, w.h_bed))
    fresh, lu_of = [], TravellingWaveProblem.lu_of
    monkeypatch.setattr(TravellingWaveProblem, "lu_of",
                        lambda self, A: fresh.append(1) or lu_of(self, A))
    floor = mass_mode(twp, w, lu=own, rtol=-1.0)
    assert fresh == [1]  # one fresh LU, accepted at its floor
    assert floor.dh_bed_dM == pytest.approx(ref.dh_bed_dM, rel=1e-8)
    assert floor.dspeed_dM == pytest.approx(ref.dspeed_dM, rel=1e-8, abs=1e-12)
    monkeypatch.setattr(stab, "ROUNDOFF_FLOOR", -1.0)  # the test before: no floor
    with pytest.raises(ConvergenceError, match="did not converge"):
        mass_mode(twp, w, rtol=-1.0)


def test_the_mass_mode_of_a_singular_system_raises(wave, monkeypatch):
    """At a fold the fixed-mass system is singular: with its mass row made a copy of
    another row, no solve is accepted (at a 'round-off floor' or otherwise) -- it
    raises, naming the fold.  (A copy plus eps on its own diagonal is no test: its
    solution, dh_bed/dM = 1/eps, is exact and found for eps down to 1e-14.)"""
    import scipy.sparse as sps

    twp, w = wave
    jac = TravellingWaveProblem.jacobian

    def singular(self, x):
        A = sps.lil_matrix(jac(self, x))
        A[A.shape[0] - 1, :] = A[0, :]
        return A.tocsc()

    monkeypatch.setattr(TravellingWaveProblem, "jacobian", singular)
    with pytest.raises(ConvergenceError, match="fold of the family in the mass"):
        mass_mode(twp, w)


def test_a_later_pass_recognizes_an_eigenpair_found_before_by_its_vector():
    """The eigenvalue search's passes: an eigenvalue found again with an error above 1e-8
    (a nearly defective pair's, from a pass shifted far away) is the same one if its
    vector is parallel; a second eigenvalue as near with another vector is new."""
    from pft_fem.travelling.spectrum import already_found

    rng = np.random.default_rng(1)
    V = rng.normal(size=(50, 2))
    lam = np.array([1.7184e-4, 2e-14])
    assert already_found(lam, V, 1.7182e-4, 3.0 * V[:, 0])  # 2e-8 off, the same vector
    assert already_found(lam, V, -1.77e-8, -V[:, 1] + 1e-6 * V[:, 0])
    assert not already_found(lam, V, 1.7182e-4, V[:, 1])  # as near, another vector
    assert not already_found(lam, V, 5e-3, V[:, 0])  # the same vector, another eigenvalue
    assert already_found(lam, V, 1.7184e-4 + 1e-13, V[:, 1])  # equal to 1e-8: the same


def test_the_family_plot_marks_only_known_mass_mode_verdicts(tmp_path):
    """Booleans of a family row (Python's, numpy's, or read back from the CSV) mark a
    point; NaN, "not computed" or a missing column (rows of an older release) do not."""
    from pft_fem.plots.travelling import flag_value, plot_family

    assert flag_value(np.False_) is False and flag_value(True) is True
    assert flag_value("True") is True
    assert flag_value("False") is False
    assert all(flag_value(v) is None for v in (math.nan, "not computed", None, 1.0))
    base = {"speed": 1.0, "h_bed_over_h_stop": 1.0, "h_max": 5.0, "width": 200.0,
            "width_no_tail": 100.0, "stable": "not computed"}
    rows = [{**base, "excess_mass": 1.0},
            {**base, "excess_mass": 2.0, "mass_mode_stable": math.nan},
            {**base, "excess_mass": 3.0, "mass_mode_stable": np.False_}]
    assert plot_family(rows, "excess_mass", tmp_path / "f.png").stat().st_size > 0


@pytest.mark.slow  # a minute or more: --runslow
def test_at_a_high_angle_the_speed_is_the_tangency_speed_of_the_steady_flux():
    """What selects the speed on a given bed at the higher angles
    (docs/results/travelling_waves_methods.md, "The tangency speed"): the wave of excess
    mass 130, continued in the slope to 39.7 deg (mu0 = 2, a 1300-grain open mesh with
    1-grain front columns and 12 levels), runs at the secant slope of the 1-D steady flux
    from its bed, J_s(h) / (h - h_bed), at its local minimum above h_stop -- the critical
    point of a depth-averaged wave -- to the mesh's error (its 12 levels: about 1 %), and
    its body passes through that depth h*."""
    from scipy.optimize import minimize_scalar

    from pft_fem import steady_profile
    from pft_fem.app import builder as aval
    from pft_fem.app.runner import load_case
    from pft_fem.avalanche.frame import front_position
    from pft_fem.travelling.wave import place_on

    root = Path(__file__).resolve().parents[1]
    case = load_case(root / "cases" / "travelling_wave_fig11.toml",
                     ["avalanche.Nz=12", "avalanche.dx_front=1", "avalanche.dx_far=2"])
    prob, _, _ = aval.build_problem(case)
    with np.load(root / "cases" / "waves" / "travelling_wave_32deg_M130.npz") as z:
        rho, h = place_on(prob.ref, z["rho"], z["h"], z["x_col"], z["s_lev"])
        c0, hb0 = float(z["speed"]), float(z["h_bed"])
    twp = TravellingWaveProblem(prob, None, 0.1, "excess_mass", 130.0)
    w = twp.solve(twp.start_from(rho, h, c0, hb0))
    with np.errstate(invalid="ignore"):  # (predictors with h < 0 are rejected)
        fam = family_at(twp, w, "slope", [0.70, 0.76, 0.83], corrector="newton")
    pt = fam.points[-1]
    assert pt.parameter == pytest.approx(0.83)
    s, wv = pt.parameter, pt.wave
    m = Material()
    hs = h_stop(s, m)
    best = minimize_scalar(lambda y: steady_profile(y, s, m).flux / (y - wv.h_bed),
                           bounds=(1.02 * hs, 1.5 * hs), method="bounded",
                           options={"xatol": 1e-7})
    assert 1.02 * hs + 1e-3 < best.x < 1.5 * hs - 1e-3  # an interior minimum
    assert wv.speed == pytest.approx(best.fun, rel=1e-2)
    x = prob.ref.x_col
    xf = front_position(x, wv.h, wv.h_bed, 0.1)
    behind = np.interp(xf - np.array([20.0, 600.0]), x, wv.h)
    assert behind[0] > best.x > behind[1]


@pytest.mark.parametrize("mu0,angle,bed", [(2.0, 39.75, 0.98), (0.5, 38.25, 0.9686)])
def test_the_tangency_speed_is_where_the_line_from_the_bed_touches_the_steady_flux(
        mu0, angle, bed):
    """pft_fem.travelling.tangency: at (c*, h*) the line c* (h - h_bed) touches the
    steady flux J_s (the 1-D solver): J_s(h*) = c* (h* - h_bed) and J_s'(h*) = c* (a
    central difference), and the secant lies above c* on both sides; mu0 = 0.5 at 38.25
    deg has a minimum only 2e-6 deep, found by the finer grid."""
    from pft_fem import steady_profile
    from pft_fem.travelling.tangency import tangency

    m = Material(mu0=mu0)
    s = math.tan(math.radians(angle))
    hs = h_stop(s, m)
    hb = bed * hs
    c, hx = tangency(s, hb, m)
    assert 1.01 * hs < hx < 1.5 * hs

    def flux(y):
        return steady_profile(y, s, m).flux

    assert flux(hx) == pytest.approx(c * (hx - hb), rel=1e-12)
    e = 1e-4 * hx
    assert (flux(hx + e) - flux(hx - e)) / (2 * e) == pytest.approx(c, rel=1e-5)
    for y in (hx - 2 * e, hx + 2 * e):
        assert flux(y) / (y - hb) > c


@pytest.mark.slow  # 7 s
def test_the_kind_writes_the_tangency_speed_beside_the_speed(wave, tmp_path):
    """summary.csv and each family.csv row carry tangency_speed and tangency_h, the
    tangency of the steady flux from the row's bed; a family.csv written without them
    gets them when the run resumes (the rows kept, the columns filled)."""
    import csv

    from pft_fem.cli import main
    from pft_fem.io import save_npz
    from pft_fem.travelling.tangency import tangency

    twp, w = wave
    save_npz(tmp_path / "start.npz", **w.arrays())
    mass = twp.parameter("excess_mass")
    (tmp_path / "tw.toml").write_text(_family_case(f"values = [{0.97 * mass!r}]"))
    out = tmp_path / "a"
    case = str(tmp_path / "tw.toml")
    assert main(["run", case, "--out", str(out), "-q"]) == 0

    def read(name):
        with open(out / name, newline="") as fh:
            return list(csv.DictReader(fh))

    rows = read("summary.csv") + read("family.csv")
    assert len(rows) == 2
    for r in rows:
        c, hx = tangency(float(r["slope"]), float(r["h_bed"]), M)
        assert float(r["tangency_speed"]) == pytest.approx(c, rel=1e-9)
        assert float(r["tangency_h"]) == pytest.approx(hx, abs=1e-6)  # (xatol 1e-7)
        assert float(r["tangency_h"]) > float(r["h_stop"])
    fam = read("family.csv")
    cols = [k for k in fam[0] if not k.startswith("tangency")]
    with open(out / "family.csv", "w", newline="") as fh:  # as an older release wrote it
        wr = csv.DictWriter(fh, cols, extrasaction="ignore")
        wr.writeheader()
        wr.writerows(fam)
    assert main(["run", case, "--out", str(out), "-q", "--resume"]) == 0
    again = read("family.csv")
    assert "tangency columns of the resumed rows filled" in (out / "run.log").read_text()
    assert len(again) == 1 and again[0]["speed"] == fam[0]["speed"]
    assert float(again[0]["tangency_speed"]) == pytest.approx(float(fam[0]["tangency_speed"]),
                                                              rel=1e-9)


def _coarse_front_case(tmp_path):
    root = Path(__file__).resolve().parents[1] / "cases"
    case = tmp_path / "case.toml"
    case.write_text(f"""kind = "travelling_wave"
include = ["{root / 'travelling_wave_32deg.toml'}"]
[avalanche]
L = 1000.0
Nz = 6
dx_front = 1.0
dx_far = 4.0
[travelling_wave]
start = "file"
start_file = "{root / 'waves' / 'travelling_wave_32deg_M130.npz'}"
eigenvalues = 0
""")
    return case


def _refusal(case, out, capsys):
    from pft_fem.cli import main

    assert main(["run", str(case), "--out", out, "-q"]) == 2
    err = capsys.readouterr().err
    m = re.search(r"its front lands at x = ([\d.]+) .* in cells ([\d.]+) grains wide.*"
                  r"target \* L = ([\d.]+): set \[frame\] target = ([\d.]+)", err)
    assert m, err
    return tuple(map(float, m.groups()))


def test_a_start_whose_front_lands_on_coarse_columns_is_refused(tmp_path, capsys):
    """A wave started from a file on a longer domain keeps its distance from the inflow
    end; with front-graded columns whose fine stretch is elsewhere ([frame] target) its
    front would lie on the far columns.  The run is refused before any solve, naming
    where the front lands and the target that resolves it."""
    case, out = _coarse_front_case(tmp_path), str(tmp_path / "o")
    xf, dx, at, target = _refusal(case, out, capsys)
    assert xf == pytest.approx(1000.0 - (700.0 - 595.0), abs=2.0)  # 105 grains ahead, kept
    assert dx > 2.0 and at == pytest.approx(850.0)
    assert target == pytest.approx(xf / 1000.0, rel=1e-5)
    assert not (tmp_path / "o" / "wave.npz").exists()


@pytest.mark.slow  # 20 s
def test_the_target_the_refusal_names_puts_the_front_on_the_fine_columns(tmp_path, capsys):
    """With the target the refusal names, the same start gives a wave whose front is on
    the fine columns."""
    from pft_fem.cli import main

    case, out = _coarse_front_case(tmp_path), str(tmp_path / "o")
    xf, _, _, target = _refusal(case, out, capsys)
    assert main(["run", str(case), "--out", out, "-q", "--set",
                 f"frame.target={target}"]) == 0
    w = np.load(tmp_path / "o" / "wave.npz")
    x = w["x_col"]
    i = int(np.searchsorted(x, xf))
    assert x[i] - x[i - 1] <= 1.0 + 1e-9  # the front on the fine columns
