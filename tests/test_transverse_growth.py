"""sigma(k) of the transverse operator against a nonlinear 3-D time-dependent run seeded
with the mode (benchmarks/studies/transverse_growth.py): the pseudo-spectral-in-y 3-D
residual of tests/test_transverse_fd.py with its time derivatives, BDF2 in the frame
fixed at the wave's speed, Newton with the Fourier-block Jacobian J(m k) + rate M.

On the small wave (tests/test_transverse.py's fixture; stable at every k, no unstable
case exists on it) at k = 0.1 (the leading mode, the front's bending mode, sigma =
-0.005782), dt = 10 and 5 (BDF2, t = 0..200, fit window [50, 200]).  Measured: the
rate of the cos/sin(k y) amplitude of h and of rho -0.0057885 (dt = 10) and -0.0057834
(dt = 5), i.e. 1.2e-3 and 2.8e-4 off sigma, the time error of BDF2 itself: against the
rate BDF2 gives an exact eigenmode of sigma they agree to 1e-6.  That tighter check
(tolerance 1e-4) fails when the residual's time terms are wrong: without h_t in the
mesh velocity W the rate moves by 1.5e-2, without h_t in the streamline-upwind
residual by 1.6e-3 (h) and 9e-4 (rho); without the transverse diffusion of rho by 74 %.
"""

import numpy as np
import pytest

from benchmarks.studies.transverse_growth import (
    check_uniform,
    discrete_rate,
    rates,
    run3d,
    small_wave,
)
from pft_fem.travelling.transverse import transverse_operator, transverse_spectrum

K = 0.1
DT = 10.0
T_END = 200.0
WINDOW = (50.0, 200.0)
NY = 8
#: the claim: the 3-D run grows at sigma within 5 %
TOL = 0.05
#: the run against the rate the scheme gives an exact eigenmode: measured 1e-6 to 2e-6
TOL_SCHEME = 1e-4


@pytest.fixture(scope="module")
def setup():
    twp, w = small_wave()
    op = transverse_operator(twp, w)
    ts = transverse_spectrum(twp, w, [0.05, K, 0.2], n=10)
    return twp, w, op, ts


@pytest.mark.slow  # 9-16 s; J2 against the same independent 3-D residual: test_transverse_fd
def test_a_seeded_3d_run_grows_at_sigma(setup):
    twp, w, op, ts = setup
    i = int(np.argmin(np.abs(ts.k - K)))
    sigma = ts.leading(i)[0]
    assert abs(sigma.imag) < 1e-12 and sigma.real < 0  # stable, real
    # the unperturbed wave is steady: its y-uniform 3-D residual is the 2-D one (at the
    # tolerance of its Newton solve), and with rates the 3-D residual of a y-uniform
    # state is the 2-D co-moving residual to round-off
    r3, r2, diff, scale = check_uniform(twp, w, NY, K)
    assert r3 < 1e-10 and abs(r3 - r2) < 1e-13 and diff < 1e-13 * scale
    got = {}
    for dt in (DT, DT / 2):
        run = run3d(twp, w, K, dt, T_END, NY, "bdf2", 1e-4, "leading", op, ts)
        assert max(run.iterations[1:]) <= 4  # linear convergence at a rate ~ amplitude
        r = rates(run, WINDOW)
        scheme = discrete_rate(sigma, dt, "bdf2").real
        for what in ("h", "rho"):
            assert abs(r[what] / sigma.real - 1.0) < TOL, (dt, what, r[what], sigma)
            assert abs(r[what] / scheme - 1.0) < TOL_SCHEME, (dt, what, r[what], scheme)
        assert abs(r["phase"]) < 1e-8  # a real eigenvalue: the mode does not turn
        got[dt] = r["h"]
    # the time error: halving dt moves the rate by far less than the 5 % claim
    assert abs(got[DT] - got[DT / 2]) < 0.1 * TOL * abs(sigma.real)
    # the test can fail: the rate is far from the 2-D (k = 0) leading eigenvalue, from
    # sigma at k = 0.05 and 0.2 and from the second eigenvalue at k = 0.1
    others = [ts.leading(0)[0].real, ts.leading(i - 1)[0].real, ts.leading(i + 1)[0].real,
              ts.eigenvalues[i][1].real]
    for other in others:
        assert abs(got[DT / 2] / other - 1.0) > 6 * TOL, (got, others)


@pytest.fixture(scope="module")
def quad_wave():
    """The small wave on quadrilaterals: the columns and levels the 3-D solver extrudes
    (its spectrum differs from the triangles' one: unstable at k < 0.06)."""
    twp, w = small_wave("quad")
    return twp, w, transverse_spectrum(twp, w, [0.03, 0.1], n=10)


@pytest.mark.slow  # 45 s and 115 s
@pytest.mark.parametrize("k,ny", [(0.03, 8), (0.1, 16)])
def test_the_3d_solver_seeded_with_the_mode_grows_at_sigma(quad_wave, k, ny):
    """The 3-D finite-element solver (avalanche.problem3d on the wave's columns and
    levels over one period across the slope), seeded with the leading mode at k, grows at
    sigma(k) within 5 %: at the unstable k = 0.03 (sigma = +0.00200, measured +0.00197)
    and the stable k = 0.1 (-0.00428, measured -0.00436; Q1 across the slope with 8 and
    16 cells per wavelength)."""
    from benchmarks.studies.transverse_growth import fit, run3d_fem

    twp, w, ts = quad_wave
    t, a, sigma = run3d_fem(twp, w, k, 10.0, 400.0, ny, ts=ts)
    rate = fit(t, a, (100.0, 400.0))[0]
    assert (sigma.real > 0) == (k < 0.05) and abs(sigma.imag) < 1e-12
    assert abs(rate / sigma.real - 1.0) < TOL, (k, rate, sigma)
    # the test can fail: the rate is far from the 2-D (k = 0) leading eigenvalue's
    assert abs(rate / ts.leading(0)[0].real - 1.0) > 0.2
