"""Constitutive laws against independent computations."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from pft_fem import Material, SoftGrainLaw, laws, slope_from_angle
from pft_fem.params import ParameterError

M = Material()


def delta_at_zeta(z, m=M):
    return math.sqrt(m.delta0**2 + z / m.A)


@pytest.mark.parametrize("z", [0.0, 0.05, 0.3, 0.99, 1.0, 1.7, 4.0])
def test_roots_are_zeros_of_f(z):
    d = delta_at_zeta(z)
    r1, r2 = laws.roots(d, M)
    assert abs(laws.transition_f(r1, d, M)) < 1e-14
    assert abs(laws.transition_f(r2, d, M)) < 1e-14
    assert r1 <= r2
    if z >= 1:
        assert abs(r1) < 1e-15
    # the paper's closed forms
    assert r2 == pytest.approx(M.rho_star * (1 + math.sqrt(z)), abs=1e-14)


def test_no_real_roots_below_delta0():
    r1, r2 = laws.roots(0.5 * M.delta0, M)
    assert math.isnan(r1) and math.isnan(r2)
    rho = np.linspace(-1, 2, 50)
    assert np.all(laws.transition_f(rho, 0.5 * M.delta0, M) > 0)


def test_f_and_df_continuous_at_zeta_one():
    eps = 1e-9
    lo, hi = delta_at_zeta(1 - eps), delta_at_zeta(1 + eps)
    rho = np.linspace(-0.5, 1.5, 21)
    assert np.max(np.abs(laws.transition_f(rho, lo, M) - laws.transition_f(rho, hi, M))) < 1e-8
    assert np.max(np.abs(laws.transition_df(rho, lo, M) - laws.transition_df(rho, hi, M))) < 1e-8
    # but df/ddelta jumps: one-sided difference quotients in delta differ
    h = 1e-6
    d1 = delta_at_zeta(1.0)
    left = (laws.transition_f(0.3, d1, M) - laws.transition_f(0.3, d1 - h, M)) / h
    right = (laws.transition_f(0.3, d1 + h, M) - laws.transition_f(0.3, d1, M)) / h
    assert abs(left - right) > 1e-2


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("slope", [0.62, 0.633, 0.7, 0.93])
def test_free_energy_is_integral_of_reaction(slope):
    for rho in (0.0, 0.2, 0.55, 0.9, 1.3):
        ref = quad(lambda s: (s - 1) * laws.transition_f(s, slope, M), 1.0, rho,
                   epsabs=1e-15, epsrel=1e-14)[0]
        assert laws.free_energy(rho, slope, M) == pytest.approx(ref, rel=1e-12, abs=1e-15)
    # F' = (rho - 1) f by central differences, and the derivative of the reaction
    rho = np.linspace(0.05, 1.2, 13)
    h = 1e-6
    dF = (laws.free_energy(rho + h, slope, M) - laws.free_energy(rho - h, slope, M)) / (2 * h)
    assert np.allclose(dF, laws.reaction(rho, slope, M), atol=1e-9)
    dg = (laws.reaction(rho + h, slope, M) - laws.reaction(rho - h, slope, M)) / (2 * h)
    assert np.allclose(dg, laws.reaction_derivative(rho, slope, M), atol=1e-8)
    df = (laws.transition_f(rho + h, slope, M) - laws.transition_f(rho - h, slope, M)) / (2 * h)
    assert np.allclose(df, laws.transition_df(rho, slope, M), atol=1e-8)


def test_stress_partition():
    assert laws.stress_partition(1.0, 2.7) == 0.0
    assert laws.stress_partition(0.0, 2.7) == 1.0
    assert laws.stress_partition(1.0 + 1e-12, 0.1) == 0.0  # clipped, no NaN
    rho = np.array([0.2, 0.5, 0.8])
    h = 1e-7
    num = (laws.stress_partition(rho + h, 2.7) - laws.stress_partition(rho - h, 2.7)) / (2 * h)
    assert np.allclose(num, laws.stress_partition_derivative(rho, 2.7), rtol=1e-6)


MIXINGS = [dict(mixing="power", u=2.7), dict(mixing="power", u=0.4),
           dict(mixing="logistic", mixing_width=0.1, mixing_center=0.5),
           dict(mixing="logistic", mixing_width=0.01, mixing_center=0.3),
           dict(mixing="logistic", mixing_width=4.0, mixing_center=0.7),
           dict(mixing="two_exponent", u=2.7, mixing_a=3.0),
           dict(mixing="two_exponent", u=1.5, mixing_a=0.5)]


@pytest.mark.fast
@pytest.mark.parametrize("kw", MIXINGS, ids=lambda kw: "-".join(map(str, kw.values())))
def test_every_mixing_function_and_its_derivative(kw):
    """q(0) = 1, q(1) = 0, q decreasing, q' against central differences, q / (1 - rho)^p
    against the smooth factor and its limit at rho = 1, and each family's own formula
    written out here."""
    m = Material(**kw)
    mix = laws.MixingFunction.of(m)
    rho = np.linspace(0.003, 0.997, 331)
    assert laws.stress_partition(0.0, m) == pytest.approx(1.0, abs=1e-12)
    assert laws.stress_partition(1.0, m) == 0.0 and laws.stress_partition(1.0 + 1e-12, m) == 0
    assert np.all(np.diff(laws.stress_partition(rho, m)) < 0)
    e = 1e-7
    num = (laws.stress_partition(rho + e, m) - laws.stress_partition(rho - e, m)) / (2 * e)
    ana = laws.stress_partition_derivative(rho, m)
    assert np.allclose(num, ana, rtol=1e-5, atol=1e-7 * np.max(np.abs(ana)))
    p = mix.bottom_power
    q = laws.stress_partition(rho, m)
    assert np.allclose(mix.smooth_factor(rho) * (1 - rho) ** p, q, rtol=1e-12, atol=1e-300)
    near = 1.0 - 1e-6
    assert mix.smooth_factor(1.0) == pytest.approx(mix.smooth_factor(near), rel=1e-4)
    w, c, a, u = m.mixing_width, m.mixing_center, m.mixing_a, m.u
    if m.mixing == "power":
        direct = (1 - rho) ** u
    elif m.mixing == "logistic":
        g = lambda r: 1.0 / (1.0 + np.exp((r - c) / w))  # noqa: E731
        direct = (g(rho) - g(1.0)) / (g(0.0) - g(1.0))
    else:
        direct = (1 - rho**a) ** u
    assert np.allclose(q, direct, rtol=1e-10, atol=1e-14)


def test_the_paper_s_mixing_is_the_default_and_a_number_means_it():
    m = Material()
    assert m.mixing == "power"
    rho = np.linspace(0, 1, 11)
    assert np.array_equal(laws.stress_partition(rho, m), laws.stress_partition(rho, m.u))
    # a=1 two-exponent and the power law are one function
    two = Material(mixing="two_exponent", mixing_a=1.0)
    assert np.allclose(laws.stress_partition(rho, two), laws.stress_partition(rho, m),
                       rtol=1e-13, atol=1e-15)
    with pytest.raises(ParameterError, match="mixing.*valid values: 'power', 'logistic', "
                                             "'two_exponent'"):
        Material(mixing="sigmoid")


def test_mu_local_limits():
    assert laws.mu_local(0.0, 0.22, 0.4, 0.06) == pytest.approx(0.22)
    assert laws.mu_local(1e12, 0.22, 0.4, 0.06) == pytest.approx(0.4)
    assert laws.mu_local(0.06, 0.22, 0.4, 0.06) == pytest.approx(0.31)


def test_soft_grain_inverse_roundtrip_and_rigid_limit():
    law = SoftGrainLaw(alpha=1.05, beta=2.25, xi=1e-3)
    # monotone regime (alpha/S < mu0 (1 + e^2)): the inverse is unique
    I = np.array([1e-4, 1e-2, 0.1, 0.5, 2.0])
    p = np.array([5.0, 6.0, 10.0, 20.0, 30.0])
    mu_f = laws.soft_grain_friction(I, p, 1.95, law)
    back = laws.soft_grain_inertial_number(mu_f, p, 1.95, law)
    assert np.allclose(back, I, rtol=1e-10)
    # non-monotone regime: the largest root (the Eq. 16 branch), against a dense scan
    p = 0.1
    S = np.sqrt(law.xi * p)
    grid = np.linspace(1e-9, 100 * S, 400001)
    mu = laws.soft_grain_friction(grid, p, 1.95, law)
    local_max = mu[grid < 2 * S / law.beta].max()
    assert mu.max() > local_max and np.any(np.diff(mu) < 0)  # really non-monotone
    local_min = mu[(grid > 2 * S / law.beta) & (grid < 50 * S)].min()
    for target in (0.5 * local_min, 1.01 * local_min, 0.99 * local_max, 1.01 * local_max):
        last = grid[len(mu) - 1 - np.argmax(mu[::-1] < target)]  # last upward crossing
        got = laws.soft_grain_inertial_number(target, p, 1.95, law)
        assert got == pytest.approx(last, abs=2 * (grid[1] - grid[0]))
        assert laws.soft_grain_friction(got, p, 1.95, law) == pytest.approx(target, rel=1e-12)
    # stiff grains (xi -> 0): Eq. (19) -> Eq. (16), mu_f = mu0 I
    stiff = SoftGrainLaw(xi=1e-14)
    mu_f = np.array([0.05, 0.3, 1.0])
    I = laws.soft_grain_inertial_number(mu_f, 2.0, 1.95, stiff)
    assert np.allclose(I, mu_f / 1.95, rtol=1e-10)


@pytest.mark.parametrize("field,value,fragment", [
    ("rho_star", 1.2, "valid range is (0, 1)"),
    ("rho_star", 0.0, "valid range is (0, 1)"),
    ("A", -1.0, "Material.A"),
    ("u", float("nan"), "Material.u"),
    ("mu0", "2", "must be a real number"),
    ("delta0", -0.1, "valid range is [0, inf)"),
])
def test_material_validation(field, value, fragment):
    with pytest.raises(ValueError, match=None) as e:
        Material(**{field: value})
    assert fragment in str(e.value)
    assert field in str(e.value)


def test_angles():
    assert slope_from_angle(45.0) == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"\(0, 90\)"):
        slope_from_angle(95.0)
