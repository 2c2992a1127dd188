"""The measured contraction of a kept factorization (ContractionRate): its bookkeeping,
and the time stepper accepting a step's first update by it, which saves solves and
residuals without moving the solution farther from the converged one than the update
test does."""

import numpy as np
import pytest

from pft_fem import Material
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.nonlinear import ContractionRate
from pft_fem.steady import h_stop

SLOPE = 0.633
HS = h_stop(SLOPE, Material())
T_END = 100.0


def test_contraction_rate_bookkeeping():
    r = ContractionRate(max_age=2)
    assert not r.accepts(0.0, 1e-4)  # unknown: never early
    r.observe(0.1)  # from unknown (1) it relaxes by 0.3 at most: max(0.3, 0.1)
    assert r.value == pytest.approx(0.3)
    r.observe(0.1)  # max(0.09, 0.1): theta / (1 - theta) = 1/9
    assert r.accepts(8.9e-4, 1e-4) and not r.accepts(9.1e-4, 1e-4)
    assert r.accepts(1e-6, 1e-4)
    assert not r.accepts(1e-6, 1e-4)  # the measurement has served max_age = 2
    r.observe(0.01)  # relaxes by 0.3 at most per ratio: max(0.03, 0.01)
    assert r.value == pytest.approx(0.03) and r.age == 0
    r.observe(float("nan"))
    assert r.value == pytest.approx(0.03)
    r.observe(2.0)
    assert r.value == 1.0 and not r.accepts(0.0, 1e-4)
    r.reset()
    assert r.value == 1.0


def _run(tol, max_age, t_end=T_END):
    """A small bump on a uniform flowing layer (1.3 h_stop) on a periodic domain,
    adaptive BDF2: the predictor is close, the first updates are small."""
    ref = structured_mesh(40.0, 40, 8, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, surface_condition="dz")
    st = initial_state(prob, 1.3 * HS, 0.2, 8.0, 20.0)
    ts = TimeStepper(prob, st, "bdf2", rtol=3e-3, atol=3e-3, newton_tol=tol)
    ts.rate.max_age = max_age
    for _ in ts.advance(t_end):
        pass
    return ts


def test_the_first_update_accepted_by_the_rate_is_as_close_as_the_update_test():
    """With early acceptance (the default) and without (max_age = 0), against the same
    run converged to 1e-11: the early one is as close to it as the plain update test
    (within a factor 3) and takes fewer Newton iterations."""
    early, plain = _run(1e-4, 4), _run(1e-4, 0)
    assert early.stats["newton_iterations"] < 0.9 * plain.stats["newton_iterations"], (
        early.stats, plain.stats)
    exact = _run(1e-11, 0)
    err = {k: float(np.max(np.abs(ts.state.h - exact.state.h)))
           for k, ts in (("early", early), ("plain", plain))}
    assert err["early"] <= 3.0 * err["plain"] + 1e-7, err
    assert err["early"] < 1e-4, err  # (measured 2.6e-6 against 1.7e-6, 214 against 287
    # iterations)


def test_the_update_test_with_the_measured_contraction_is_never_looser():
    """With the contraction measured on this iteration, an update below the tolerance
    converges only if the error it leaves, theta / (1 - theta) |d|, is too: a slow
    contraction (theta > 1/2) asks for more; a fast one changes nothing."""
    from pft_fem.nonlinear import UpdateTest

    t = UpdateTest(1e-4, lambda d, x: float(np.max(np.abs(d))))
    d, x = np.array([5e-5]), np.zeros(1)
    assert t.converged(d, x) and t.converged(d, x, ratio=0.2)
    assert not t.converged(d, x, ratio=0.8)  # leaves 4 x 5e-5 = 2e-4
    assert not t.converged(d, x, ratio=1.2)  # not contracting
    assert t.converged(np.array([5e-7]), x, ratio=1.2)  # the round-off floor
    assert not t.converged(np.array([2e-4]), x, ratio=0.01)  # the update itself too big


def test_a_restored_stepper_accepts_early_where_the_uninterrupted_one_did():
    """The measured contraction and its age are in the checkpoint: the steps after a
    restore are the uninterrupted run's to the last bit (with early acceptances in
    them: fewer Newton iterations than two per step)."""
    ts = _run(1e-4, 4, t_end=45.0)
    assert 0 < ts.rate.value < 1 and ts.rate.age > 0  # (measured 0.3 and 2)
    data = {k: np.asarray(v) for k, v in ts.checkpoint_data().items()}
    n0, its0 = ts.nstep, ts.stats["newton_iterations"]
    for _ in ts.advance(100.0):
        pass
    assert ts.stats["newton_iterations"] - its0 < 2 * (ts.nstep - n0)
    ref = structured_mesh(40.0, 40, 8, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, surface_condition="dz")
    again = TimeStepper(prob, initial_state(prob, 1.3 * HS, 0.2, 8.0, 20.0), "bdf2",
                        rtol=3e-3, atol=3e-3, newton_tol=1e-4)
    again.restore(data)
    for _ in again.advance(100.0):
        pass
    assert again.nstep == ts.nstep and again.stats == ts.stats
    assert np.array_equal(again.state.h, ts.state.h)
    assert np.array_equal(again.state.rho, ts.state.rho)


def _slow_linear(theta, n=4):
    """A linear problem A x = b with a kept 'factorization' that contracts the Newton
    iteration by ``theta`` exactly (M = A / (1 - theta)), never refreshed by its test."""
    import scipy.sparse as sp

    from pft_fem.nonlinear import KeptFactorization, splu

    A = sp.diags(np.ones(n)).tocsc()
    M = sp.diags(np.full(n, 1.0 / (1.0 - theta))).tocsc()
    b = np.ones(n)
    return (lambda y: A @ y - b), (lambda: KeptFactorization(lambda x, aux: M, 1.1, splu)), b


def test_a_slow_contraction_iterates_until_the_error_left_is_below_tolerance():
    """theta = 0.8: an update below the tolerance leaves four times its size as error; with
    the measured contraction Newton goes on until that is below the tolerance (the plain
    update test stops at 3.25 tol)."""
    from pft_fem.nonlinear import Anderson, LineSearch, UpdateTest, newton

    residual, linear, b = _slow_linear(0.8)
    size = lambda d, x: float(np.max(np.abs(d)))  # noqa: E731
    err = {}
    for name, rate in (("plain", None), ("rate", ContractionRate())):
        res = newton(residual, linear(), np.zeros(4), criterion=UpdateTest(1e-4, size, rate),
                     search=LineSearch(tries=6, give_up="accept", accept_below=1e-13),
                     maxiter=200, anderson=Anderson(0), norm=np.linalg.norm)
        err[name] = float(np.max(np.abs(res.x - b)))
    assert err["plain"] > 2e-4 and err["rate"] <= 1e-4, err


def test_an_accelerated_step_does_not_teach_the_rate_a_faster_contraction():
    """Anderson steps converge faster than the plain iteration that an early acceptance
    uses: over 60 solves of a problem contracting by 0.6 the learnt rate stays the plain
    one's and no accepted solve leaves more than the tolerance."""
    from pft_fem.nonlinear import Anderson, LineSearch, UpdateTest, newton

    residual0, linear, b = _slow_linear(0.6)
    size = lambda d, x: float(np.max(np.abs(d)))  # noqa: E731
    rate, lin, worst, x = ContractionRate(), linear(), 0.0, np.zeros(4)
    for k in range(60):
        shift = 1e-3 * np.sin(0.3 * k)  # a slowly moving solution, as a time stepper's
        res = newton(lambda y, s=shift: residual0(y) - s, lin, x,
                     criterion=UpdateTest(1e-4, size, rate),
                     search=LineSearch(tries=6, give_up="accept", accept_below=1e-13),
                     maxiter=200, anderson=Anderson(5), norm=np.linalg.norm)
        x = res.x
        worst = max(worst, float(np.max(np.abs(x - (b + shift)))))
    assert rate.value >= 0.55 and worst <= 1.05e-4, (rate.value, worst)
