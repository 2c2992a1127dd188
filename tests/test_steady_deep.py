"""Deep steady profiles: beyond the depth the first integral resolves in floating point
(its surface value within 1e-15 of rho_1) the profile is the deepest resolved one with
a uniform layer on top; the finite-element solution must agree with that semi-analytic
profile, join the resolved family smoothly, and its stability eigenvalue (sparse
shift-invert above DENSE_EIGEN_MAX unknowns) must equal the dense one."""

import numpy as np
import pytest

from pft_fem.params import Material, Scales
from pft_fem.steady import problem as steady_problem
from pft_fem.steady.profile import steady_profile
from pft_fem.steady.thresholds import first_integral

SLOPE = 0.633


@pytest.fixture(scope="module")
def fi():
    return first_integral(SLOPE, Material(), Scales())


def test_deep_profile_matches_the_padded_first_integral(fi):
    h_deep, rb_deep = fi.deepest()
    assert 30 < h_deep < 200  # resolved to about 60 grains at this slope
    h = 2.0 * h_deep
    prof = steady_profile(h, SLOPE)
    rb, seed = fi.seed(h, "fluidized")
    assert rb == rb_deep
    z = np.linspace(0.0, h, 4001)
    deep = np.max(np.abs(prof.rho_at(z) - seed(z)))
    # a resolved depth differs from its first integral as much (7e-6: the interpolant
    # of the quadrature near the bed, the same on 4x finer elements)
    shallow = steady_profile(20.0, SLOPE)
    _, seed20 = fi.seed(20.0, "fluidized")
    z20 = np.linspace(0.0, 20.0, 4001)
    resolved = np.max(np.abs(shallow.rho_at(z20) - seed20(z20)))
    assert resolved < 2e-5 and deep < 1.2 * resolved, (deep, resolved)
    assert abs(prof.surface_value - fi.rho1) < 1e-9
    assert prof.stable


def test_deep_family_joins_the_resolved_one(fi):
    """The flux J(h) across the deepest resolved depth: a cubic through four resolved
    depths below it predicts the padded ones above it."""
    h_deep, _ = fi.deepest()
    below = h_deep - np.array([4.0, 3.0, 2.0, 1.0])
    above = h_deep + np.array([1.0, 2.0])
    flux = {h: steady_profile(float(h), SLOPE, n_elements=1024).flux
            for h in np.concatenate([below, above])}
    fit = np.polyfit(below, [flux[h] for h in below], 3)
    for h in above:
        assert abs(np.polyval(fit, h) / flux[h] - 1) < 1e-5, h


@pytest.mark.parametrize("h,branch", [(10.0, "fluidized"), (8.0, "weak")])
def test_sparse_eigenvalues_equal_dense(h, branch, monkeypatch):
    prof = steady_profile(h, SLOPE, n_elements=700, branch=branch)  # 1400 unknowns
    prob = prof._problem
    monkeypatch.setattr(steady_problem, "DENSE_EIGEN_MAX", 10**9)
    dense = prob.eigenvalues(prof._dofs, h, 2)
    monkeypatch.setattr(steady_problem, "DENSE_EIGEN_MAX", 10)
    sparse = prob.eigenvalues(prof._dofs, h, 2)
    assert np.allclose(sparse, dense, rtol=0, atol=1e-9), (sparse, dense)
    assert (dense[0] > 0) == (branch == "weak")  # the weak branch is the unstable one
