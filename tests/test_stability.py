"""Stability diagram: delta_stop, delta_start, h_start and the h_stop quadrature."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from pft_fem import FirstIntegral, Material, Scales, delta_start, delta_stop, h_start, laws
from pft_fem.steady import ChuteProblem
from pft_fem.steady.chute import h_stop
from pft_fem.steady.thresholds import NoFlowError

M = Material()


@pytest.mark.parametrize("m", [Material(), Material(rho_star=0.3, A=2.0, delta0=0.4),
                               Material(rho_star=0.2, A=8.0, delta0=0.3)])
def test_delta_stop_is_the_maxwell_point(m):
    """At delta_stop the fixed points are equidistant and F(rho1) = F(1) = 0."""
    d = delta_stop(m)
    r1, r2 = laws.roots(d, m)
    assert (1 - r2) == pytest.approx(r2 - r1, abs=1e-12)
    assert laws.free_energy(r1, d, m) == pytest.approx(0.0, abs=1e-14)
    assert not FirstIntegral(d * (1 - 1e-9), m).flows
    assert FirstIntegral(d * (1 + 1e-9), m).flows


def test_eq25_closed_form():
    assert M.A * (delta_stop(M) ** 2 - M.delta0**2) == pytest.approx((1 / 0.6 - 1) ** 2 / 9)
    assert M.A * (delta_start(M) ** 2 - M.delta0**2) == pytest.approx((1 / 0.6 - 1) ** 2)
    assert laws.transition_f(1.0, delta_start(M), M) == pytest.approx(0.0, abs=1e-14)


def test_h_start_formula_and_units():
    s = 0.8
    f1 = laws.transition_f(1.0, s, M)
    assert h_start(s, M) == pytest.approx(math.pi / (2 * math.sqrt(-f1)))
    assert h_start(s, M, Scales(l_over_d=2.0)) == pytest.approx(2 * h_start(s, M))
    assert h_start(0.65, M) == math.inf  # below delta_start
    assert np.all(np.isinf(h_start(np.array([0.62, 0.65]), M)))


@pytest.mark.parametrize("degree", [1, 2])
def test_trivial_state_eigenvalue_crosses_zero_at_h_start(degree):
    """The FEM operator linearized about rho = 1 loses stability at Eq. (22)."""
    s = 0.8
    hst = h_start(s, M)
    prob = ChuteProblem(s, M, degree=degree, n_elements=200)
    one = np.ones(prob.N)
    lam = lambda h: prob.eigenvalues(one, h)[0]
    assert lam(0.98 * hst) < 0 < lam(1.02 * hst)
    from scipy.optimize import brentq

    h0 = brentq(lam, 0.9 * hst, 1.1 * hst, xtol=1e-12)
    assert h0 == pytest.approx(hst, rel=1e-5 if degree == 1 else 1e-9)
    # and the eigenvalue itself is -f(1) - pi^2/(4 h^2)
    f1 = float(laws.transition_f(1.0, s, M))
    assert lam(3.0) == pytest.approx(-f1 - math.pi**2 / 36.0, rel=1e-4 if degree == 1 else 1e-8)


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("slope", [0.61, 0.633, 0.7, 0.8, 0.93])
def test_height_quadrature_converged_and_matches_naive(slope):
    fi = FirstIntegral(slope, M)
    fine = FirstIntegral(slope, M, panel_width=0.25, nodes=32)
    lo, hi = fi.rho1, fi.rho_bar_max
    for sig in (1e-6, 0.2, 0.5, 0.8, 1 - 1e-6):
        rb = lo + sig * (hi - lo)
        assert fi.height(rb) == pytest.approx(fine.height(rb), rel=1e-13)
    # away from the near-singular ends the naive integral (24) is accurate
    for sig in (0.3, 0.6):
        rb = lo + sig * (hi - lo)
        Fb = laws.free_energy(rb, slope, M)
        naive = quad(lambda r: 1 / math.sqrt(2 * (laws.free_energy(r, slope, M) - Fb)), rb, 1,
                     limit=400, epsabs=1e-11, epsrel=1e-11)[0]
        assert fi.height(rb) == pytest.approx(naive, rel=1e-9)


def test_h_stop_two_ways_agree():
    """Eq. (24) quadrature vs the fold of the P2 branch (pseudo-arclength)."""
    slopes = np.array([0.61, 0.633, 0.7, 0.8, 0.93])
    hq = h_stop(slopes, M)
    hc = h_stop(slopes, M, method="continuation", n_elements=300)
    assert np.all(np.abs(hc - hq) / hq < 1e-6)
    assert h_stop(0.633, M) == pytest.approx(5.8, abs=0.05)  # the paper's value (Fig. 10b)


def test_h_stop_below_delta_stop_is_inf():
    assert h_stop(0.99 * delta_stop(M), M) == math.inf
    assert h_stop(0.99 * delta_stop(M), M, method="continuation") == math.inf


def test_h_stop_log_divergence_at_delta_stop():
    r"""h_stop ~ -c ln(delta - delta_stop) with c = 1/(sqrt(2) d) at the Maxwell
    point, d the spacing of the equidistant fixed points (saddle eigenvalues
    sqrt(F'') = sqrt(2) d at both rho_1 and 1, each passage costing ln/(2 lambda))."""
    ds = delta_stop(M)
    r1, r2 = laws.roots(ds, M)
    c = 1 / (math.sqrt(2) * (1 - r2))
    eps = np.array([1e-12, 1e-11, 1e-10, 1e-9])  # the quadrature stays accurate this close
    hs = np.array([FirstIntegral(ds + e, M).fold()[0] for e in eps])
    slope = np.polyfit(np.log(eps), hs, 1)[0]
    assert -slope == pytest.approx(c, rel=2e-4)
    # every decade adds c ln 10
    assert np.diff(hs) == pytest.approx(-c * math.log(10) * np.ones(3), rel=2e-4)
    assert hs[-1] > 50


def test_rho_bar_for_height_branches_and_errors():
    fi = FirstIntegral(0.633, M)
    hs, rb_s = fi.fold()
    a = fi.rho_bar_for_height(2 * hs, "fluidized")
    b = fi.rho_bar_for_height(2 * hs, "weak")
    assert a < rb_s < b
    assert fi.height(a) == pytest.approx(2 * hs, rel=1e-12)
    assert fi.height(b) == pytest.approx(2 * hs, rel=1e-12)
    with pytest.raises(NoFlowError, match=r"below h_stop = 5\.78") as e:
        fi.rho_bar_for_height(0.9 * hs, "fluidized")
    assert e.value.h_stop == pytest.approx(hs)


def test_stability_kind_writes_delta_stop_and_the_log_divergence(tmp_path):
    """summary.csv of the stability kind: delta_stop (Eq. 25), delta_start (f(1, delta) =
    0), their angles, and the log divergence of h_stop, fitted against the coefficient
    derived at the Maxwell point and against the decade differences computed here."""
    import csv

    from pft_fem.cli import main

    case = tmp_path / "case.toml"
    case.write_text('kind = "stability"\n[stability]\nangles_deg = [33.0, 36.0]\n')
    assert main(["run", str(case), "--out", str(tmp_path / "out"), "-q"]) == 0
    with open(tmp_path / "out" / "summary.csv", newline="") as fh:
        (row,) = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    ds = delta_stop(M)
    assert row["delta_stop"] == pytest.approx(ds, rel=1e-12)
    assert M.A * (row["delta_stop"] ** 2 - M.delta0**2) == pytest.approx((1 / 0.6 - 1) ** 2 / 9)
    assert row["angle_stop_deg"] == pytest.approx(math.degrees(math.atan(ds)), rel=1e-12)
    assert laws.transition_f(1.0, row["delta_start"], M) == pytest.approx(0.0, abs=1e-10)
    assert row["angle_start_deg"] == pytest.approx(math.degrees(math.atan(delta_start(M))))
    _, r2 = laws.roots(ds, M)
    assert row["log_divergence_derived"] == pytest.approx(1 / (math.sqrt(2) * (1 - r2)),
                                                          rel=1e-12)
    h12, h9 = (FirstIntegral(ds + e, M).fold()[0] for e in (1e-12, 1e-9))
    assert row["log_divergence_fitted"] == pytest.approx((h12 - h9) / (3 * math.log(10)),
                                                         rel=1e-4)
    assert row["log_divergence_rel_diff"] < 2e-4
