"""Dispersion relation of uniform flow: long-wave limits against the flow rule, mesh
convergence in depth, the 2-D time-dependent solver on a periodic wavelength (a
stable and an unstable case), and the neutral depth two ways."""

import math

import numpy as np
import pytest

from pft_fem import Material, Scales, dispersion, h_stop, neutral_depth
from pft_fem.app.kinds.dispersion import flow_rule_checks
from pft_fem.avalanche.stepper import TimeStepper

M = Material()


MIXED = [M, Material(mixing="logistic", mixing_width=0.1, mixing_center=0.4),
         Material(mixing="two_exponent", mixing_a=2.0)]


@pytest.mark.parametrize("m", MIXED, ids=["power", "logistic", "two_exponent"])
@pytest.mark.parametrize("tau", [1.0, 0.01])
def test_long_waves_follow_the_flow_rule(tau, m):
    """k -> 0: the phase speed is the kinematic speed dJ/dh, and Re sigma / k^2 tends to
    -dJ/d(delta) (the flux's dependence on the local slope) as the relaxation time
    tau of rho vanishes; with tau = 1 the relaxation adds a small term of its own.  For
    every mixing function (the flow rule's derivatives from the steady solver)."""
    S = 0.7
    sc = Scales(tau=tau)
    h = 2.0 * h_stop(S, m, sc)
    d = dispersion(h, S, m, k=[1e-3, 2e-3], scales=sc)
    Jh, Jd = flow_rule_checks(h, S, m, sc)
    assert d.long_wave_speed[0] == pytest.approx(Jh, rel=2e-4)
    k = d.k
    A = np.array([[-k[0] ** 2, k[0] ** 4], [-k[1] ** 2, k[1] ** 4]])
    a2, _ = np.linalg.solve(A, d.long_wave_growth)
    if tau < 0.1:
        assert a2 == pytest.approx(Jd, rel=1e-3)
    else:
        assert a2 == pytest.approx(Jd, rel=5e-3) and a2 < Jd  # relaxation destabilizes


def test_eigenvalues_converge_in_depth_at_the_elements_rate():
    S, k = 0.8, 0.15
    hs = h_stop(S, M)
    sig = {n: dispersion(1.5 * hs, S, M, k=[k], degree=1, n_elements=n).eigenvalues[0][0]
           for n in (8, 16, 32, 256)}
    errs = [abs(sig[n] - sig[256]) for n in (8, 16, 32)]
    rate = -np.polyfit(np.log([8, 16, 32]), np.log(errs), 1)[0]
    assert rate == pytest.approx(2.0, abs=0.3), (rate, errs)


def _two_d(mu0, S, ratio, k, t_end, nx=60, nz=24):
    """Growth rate and phase speed of the 2-D solver on one periodic wavelength seeded
    with the leading eigenmode (P1, the same depth levels)."""
    m = Material(mu0=mu0)
    h0 = ratio * h_stop(S, m)
    d = dispersion(h0, S, m, k=[k], degree=1, n_elements=nz, vectors=True)
    sig = d.eigenvalues[0][0]
    prob, state = d.seeded_state(nx)
    ref = prob.ref
    ts = TimeStepper(prob, state, "bdf2", dt=0.01, rtol=1e-6, atol=1e-6, dt_max=0.5)
    t, a = [], []
    for T in np.linspace(t_end / 2, t_end, 6):
        for _ in ts.advance(T):
            pass
        t.append(ts.t)
        a.append(2.0 / len(ref.x_col) * np.sum((ts.state.h - h0) * np.exp(-1j * k * ref.x_col)))
    a = np.array(a)
    growth = np.polyfit(t, np.log(np.abs(a)), 1)[0]
    speed = -np.polyfit(t, np.unwrap(np.angle(a)), 1)[0] / k
    return sig, growth, speed


def test_two_dimensional_solver_decays_at_the_computed_rate():
    sig, growth, speed = _two_d(2.0, 0.7, 2.0, 2 * math.pi / 100, 10.0)
    assert sig.real < 0
    assert growth == pytest.approx(sig.real, rel=0.02)
    assert speed == pytest.approx(-sig.imag / (2 * math.pi / 100), rel=0.01)


def test_two_dimensional_solver_grows_at_the_computed_rate():
    """A thin flow near h_stop (mu0 = 0.5, 38.7 deg, 1.01 h_stop) is unstable; the 2-D
    solver's mode grows at the computed rate and travels at the phase speed."""
    sig, growth, speed = _two_d(0.5, 0.8, 1.01, 0.15, 60.0)
    assert sig.real > 0.01
    assert growth == pytest.approx(sig.real, rel=0.05)
    assert speed == pytest.approx(-sig.imag / 0.15, rel=0.02)


def test_neutral_depth_two_ways():
    m = Material(mu0=0.5)
    a = neutral_depth(0.8, m)
    b = neutral_depth(0.8, m, criterion="all_k")
    assert a.h_stop < a.h_neutral < 1.2 * a.h_stop
    assert a.h_neutral == pytest.approx(b.h_neutral, rel=1e-5)
    assert 0.0 < a.froude < 2.0 / 3.0  # thin, slow flows: not the roll-wave threshold
    assert 0.01 < a.k_unstable < 1.0


@pytest.mark.slow  # 5 s
def test_neutral_curve_continued_equals_full_scans():
    """The continued neutral curve (bracket from the previous slope) finds the same
    thresholds as independent full scans, and between them uniform flow is unstable
    just below and stable just above (sign of the long-wave growth)."""
    from pft_fem.dispersion import long_wave_growth, neutral_curve

    m = Material(mu0=0.5)
    slopes = [0.64, 0.7, 0.76]
    pts = neutral_curve(slopes, m)
    for s, p in zip(slopes, pts, strict=True):
        q = neutral_depth(s, m)
        assert p.h_neutral == pytest.approx(q.h_neutral, rel=1e-5)  # Brent xtol 1e-5
        hs, hc = p.h_stop, p.h_neutral
        e = hc - hs
        assert long_wave_growth(hs + 0.5 * e, s, m, k=1e-3 / hs) > 0
        assert long_wave_growth(hs + 1.5 * e, s, m, k=1e-3 / hs) < 0


def test_dispersion_kind_band_neutral_depth_and_depth_scan(tmp_path):
    """The dispersion kind's unstable band (the leading growth rate, recomputed here,
    changes sign at its upper edge; the band reaches the longest waves scanned), its
    neutral depth (the long-wave growth changes sign there) and its depth scan (the
    largest growth over the scan's wavenumbers, recomputed here)."""
    import csv

    from pft_fem.cli import main
    from pft_fem.dispersion import long_wave_growth

    case = tmp_path / "case.toml"
    case.write_text('kind = "dispersion"\n[material]\nmu0 = 0.5\n[dispersion]\nslope = 0.8\n'
                    "h_over_h_stop = 1.01\nk_min = 1e-3\nk_max = 2.0\nnum = 12\n"
                    "scan_h_over_h_stop = [1.01, 1.2]\nscan_num_k = 6\n")
    out = tmp_path / "out"
    assert main(["run", str(case), "--out", str(out), "-q"]) == 0

    def rows(name):
        with open(out / name, newline="") as fh:
            return list(csv.DictReader(fh))

    (s,) = rows("summary.csv")
    m = Material(mu0=0.5)
    hs = h_stop(0.8, m)
    h = 1.01 * hs
    assert s["unstable"] == "True"
    assert float(s["k_unstable_lo"]) == pytest.approx(1e-3)
    k_hi = float(s["k_unstable_hi"])
    assert 0.135 < k_hi < 2.0
    g = dispersion(h, 0.8, m, k=[k_hi * (1 - 1e-4), k_hi * (1 + 1e-4)]).growth_rate
    assert g[0] > 0 > g[1]
    assert float(s["wavelength_unstable_min"]) == pytest.approx(2 * math.pi / k_hi, rel=1e-9)
    hc = float(s["h_neutral"])
    assert float(s["h_neutral_over_h_stop"]) == pytest.approx(hc / hs, rel=1e-9)
    e = hc - hs
    assert long_wave_growth(hs + 0.9 * e, 0.8, m, k=1e-3 / hs) > 0
    assert long_wave_growth(hs + 1.1 * e, 0.8, m, k=1e-3 / hs) < 0
    scan = rows("depth_scan.csv")
    assert [r["stable"] for r in scan] == ["False", "True"]
    ks = np.geomspace(1e-3, 2.0, 6)
    for r in scan:
        d = dispersion(float(r["h"]), 0.8, m, k=ks)
        assert float(r["max_growth_rate"]) == pytest.approx(d.growth_rate.max(), rel=1e-6)
        assert float(r["h"]) == pytest.approx(float(r["h_over_h_stop"]) * hs, rel=1e-9)


@pytest.mark.parametrize("mu0, S, ratio", [(0.5, 0.8, 1.01), (2.0, 0.633, 1.001)])
def test_the_thin_flow_instability_vanishes_with_the_relaxation_time(mu0, S, ratio):
    """The band above h_stop comes from the relaxation of rho in time tau, not from
    inertia (Eq. 27 has none): the same base states, unstable with tau = 1, are stable
    at every wavenumber scanned with tau = 0.1 and 0.01 (h_stop does not depend on tau)."""
    m = Material(mu0=mu0)
    h = ratio * h_stop(S, m)
    ks = np.geomspace(1e-3, 2.0, 16)
    assert dispersion(h, S, m, k=ks).growth_rate.max() > 1e-3
    for tau in (0.1, 0.01):
        assert dispersion(h, S, m, k=ks, scales=Scales(tau=tau)).growth_rate.max() < 0
