"""Transverse stability of a travelling wave: the 3-D forms reduce to the 2-D ones, the
operator at k = 0 is the 2-D one, the eigenvalues at small k follow first-order
perturbation theory of the translation mode, and the kind's outputs and errors."""

import csv
import math

import numpy as np
import pytest

from benchmarks.studies.transverse_growth import small_wave
from pft_fem import Material, ParameterError
from pft_fem.fem.forms import avalanche as f2
from pft_fem.fem.forms import avalanche3d as f3
from pft_fem.nonlinear import ConvergenceError
from pft_fem.steady import h_stop
from pft_fem.travelling.spectrum import spectrum
from pft_fem.travelling.transverse import (
    band,
    bending_coefficient,
    transverse_operator,
    transverse_spectrum,
)
from pft_fem.travelling.wavefile import save_wave
from tests.clihelp import cli, one_clear_line

M = Material()
SLOPE = 0.633
HB = 1.045 * h_stop(SLOPE, M)


@pytest.fixture(scope="module")
def wave():
    """The small wave of tests/test_travelling_wave.py (250-grain open mesh, 1-grain
    columns, 8 levels): a co-moving run of a bump to t = 200, then Newton."""
    return small_wave()


def _fields(n=40, seed=3):
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    return dict(r=u(0.3, 1.1), rx=u(-1, 1), rs=u(-1, 1), h=u(2, 8), hx=u(-0.3, 0.3),
                hdot=u(-0.1, 0.1), s=u(0, 1), vx=u(0, 2), W=u(-0.2, 0.2), rest=u(-1, 1))


def test_3d_forms_with_no_transverse_slope_are_the_2d_forms():
    d = _fields()
    delta = SLOPE - d["hx"]
    F2 = f2.Fields(d["h"], d["hx"], d["hdot"], delta, d["vx"], d["W"], d["s"], 2.0, d["rest"],
                   0.7)
    z = np.zeros_like(d["h"])
    sx, sy, dl = f3.local_slope(d["hx"], z, SLOPE)
    assert np.array_equal(dl, delta) and np.array_equal(sx, delta) and not np.any(sy)
    F3 = f3.Fields3D(d["h"], d["hx"], z, d["hdot"], dl, d["vx"], z, d["W"], d["s"], 2.0,
                     d["rest"], 0.7)
    v2, (g2x, g2s) = f2.rho_residual(d["r"], d["rx"], d["rs"], F2, M, 3.0, 0.8)
    v3, (g3x, g3y, g3s) = f3.rho_residual3d(d["r"], d["rx"], z, d["rs"], F3, M, 3.0, 0.8)
    np.testing.assert_allclose(v3, v2, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(g3x, g2x, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(g3s, g2s, rtol=1e-14, atol=1e-14)
    assert not np.any(g3y)
    Ih = np.linspace(0.01, 0.3, len(z))
    J, *_ = f2.flux(d["h"], d["hx"], Ih, 1.3, SLOPE)
    Jx, Jy, K = f3.flux3d(d["h"], d["hx"], z, Ih, 1.3, SLOPE)
    np.testing.assert_allclose(Jx, J, rtol=1e-14)
    assert not np.any(Jy)
    hv2, hg2 = f2.h_residual(d["hdot"], J, d["h"], 0.7)
    hv3, (hg3x, hg3y) = f3.h_residual3d(d["hdot"], Jx, Jy, d["h"], 0.7)
    np.testing.assert_allclose(hg3x, hg2, rtol=1e-14)
    assert np.array_equal(hv3, hv2) and not np.any(hg3y)
    W2 = f2.contravariant_velocity(d["rx"], d["s"], d["hdot"], d["hx"], d["h"], 0.7)
    W3 = f3.contravariant_velocity3d(d["rx"], 0.0, d["s"], d["hdot"], d["hx"], d["h"], 0.7)
    np.testing.assert_allclose(W3, W2, rtol=1e-14)


def test_transverse_coefficients_are_derivatives_of_the_3d_forms():
    """rho_y_derivatives / h_y_derivatives against central differences of the 3-D
    residual coefficients in rho_y, h_y and d(psi_y)/dy at a y-uniform state."""
    d = _fields(seed=5)
    z = np.zeros_like(d["h"])
    T, lam2, e = 3.0, 0.8, 1e-6

    def coeffs(ry=0.0, hy=0.0, psiyy=0.0):
        _, _, dl = f3.local_slope(d["hx"], z + hy, SLOPE)
        W = f3.contravariant_velocity3d(d["rx"], psiyy, d["s"], d["hdot"], d["hx"], d["h"])
        F = f3.Fields3D(d["h"], d["hx"], z + hy, d["hdot"], dl, d["vx"], z, W, d["s"], 0.0,
                        d["rest"])
        return f3.rho_residual3d(d["r"], d["rx"], z + ry, d["rs"], F, M, T, lam2)

    F0 = f3.Fields3D(d["h"], d["hx"], z, d["hdot"], SLOPE - d["hx"], d["vx"], z, d["W"],
                     d["s"], 0.0, d["rest"])
    dgy_dry, dgy_dhy, dval_dpsi = f3.rho_y_derivatives(d["rs"], F0, T, lam2)
    def fd(**kw):
        """Central differences of (value, grad_y) in the argument of ``kw``."""
        plus, minus = coeffs(**kw), coeffs(**{k: -v for k, v in kw.items()})
        return ((plus[0] - minus[0]) / (2 * e), (plus[1][1] - minus[1][1]) / (2 * e))

    (dv, dg) = fd(ry=e)
    np.testing.assert_allclose(dg, dgy_dry, rtol=1e-7)
    (dv, dg) = fd(hy=e)
    np.testing.assert_allclose(dg, dgy_dhy, rtol=1e-7, atol=1e-9)
    assert np.max(np.abs(dv)) < 1e-6  # delta = |s| is even in h_y: no first-order change
    (dv, dg) = fd(psiyy=e)
    np.testing.assert_allclose(dv, dval_dpsi, rtol=1e-7, atol=1e-9)
    Ih = np.linspace(0.01, 0.3, len(z))
    K = f3.flux3d(d["h"], d["hx"], z, Ih, 1.3, SLOPE)[2]
    g = lambda hy: f3.h_residual3d(d["hdot"], *f3.flux3d(d["h"], d["hx"], z + hy, Ih, 1.3,  # noqa: E731
                                                           SLOPE)[:2], d["h"])[1][1]
    np.testing.assert_allclose((g(e) - g(-e)) / (2 * e), f3.h_y_derivatives(K), rtol=1e-7)


def test_at_k_zero_the_spectrum_is_the_2d_one(wave):
    twp, w = wave
    sp = spectrum(twp, w, k=10, shift=0.01)
    ts = transverse_spectrum(twp, w, [0.0], n=10, shift=0.01)
    lam2d = np.sort_complex(sp.eigenvalues)
    lam = np.sort_complex(ts.eigenvalues[0])
    np.testing.assert_allclose(lam, lam2d, rtol=0, atol=1e-6)
    assert abs(ts.translation) < 1e-7  # the translation mode, identified at k = 0
    i = sp.others[int(np.argmax(sp.eigenvalues[sp.others].real))]
    assert abs(ts.growth_rate[0] - sp.eigenvalues[i].real) < 1e-6


def test_the_bending_branch_follows_perturbation_theory_at_small_k(wave):
    """sigma_b(k) = -D_b k^2 + O(k^4): at k = 0.01 and 0.02 within 1e-3 relative of the
    law from the null vectors (an independent computation), and the deviation grows as
    k^4 (sigma_b / (-D_b k^2) - 1 = O(k^2): four times larger at twice k)."""
    twp, w = wave
    op = transverse_operator(twp, w)
    Db = bending_coefficient(op)
    ts = transverse_spectrum(twp, w, [0.01, 0.02, 0.04], n=6, shift=0.01)
    rel = ts.bending_rate[1:] / (-Db * ts.k[1:] ** 2) - 1.0
    assert Db > 0 and np.all(np.abs(rel[:2]) < 1e-3), (Db, rel)
    assert 2.5 < rel[2] / rel[1] < 6.0, rel  # O(k^2): ~4 per doubling
    # without the transverse terms there is no k-dependence at all: the test can fail
    lam0 = ts.eigenvalues[0][ts.bending[0]]
    assert abs(ts.bending_rate[2] - lam0.real) > 100 * abs(Db) * 1e-3 * 0.04**2


def test_band_of_a_growth_curve():
    k = np.linspace(0, 1, 11)
    assert band(k, 0.01 - 0.1 * k**2)[::2] == (0.0, pytest.approx(math.sqrt(0.1), abs=3e-3))
    ks, g, kc = band(k, 0.05 * k - 0.1 * k**2)  # the most unstable at 0.2 or 0.3, cut at 0.5
    assert ks in (0.2, 0.3) and g > 0 and kc == pytest.approx(0.5)
    assert all(math.isnan(x) for x in band(k, -0.1 - k)[::2])


CASE = """kind = "transverse"
[avalanche]
slope = 0.633
L = 250.0
Nx = 250
Nz = 8
domain = "open"
[bed]
thickness = {hb}
[bump]
height = 4.0
width = 10.0
center = 190.0
[frame]
mode = "front"
speed = 1.0
target = 0.85
[time]
rtol = 3e-3
atol = 3e-3
[travelling_wave]
start = "run"
start_time = 200.0
fixed = "excess_mass"
[transverse]
{transverse}
"""
TRANSVERSE = {"k_max": "0.3", "num": "4", "eigenvalues": "6"}


def _case(tmp_path, **transverse):
    keys = {**TRANSVERSE, **transverse}
    text = CASE.format(hb=HB, transverse="\n".join(f"{k} = {v}" for k, v in keys.items()))
    (tmp_path / "c.toml").write_text(text)
    return tmp_path / "c.toml"


def test_the_kind_writes_the_spectrum_the_figure_and_the_modes(tmp_path, wave, capsys):
    rc, _, err = cli(["run", str(_case(tmp_path)), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 0, err
    o = tmp_path / "o"
    rows = list(csv.DictReader(open(o / "summary.csv")))
    assert [float(x["k"]) for x in rows] == pytest.approx([0, 0.1, 0.2, 0.3])
    assert {"k", "growth_rate", "phase_speed", "most_unstable_k", "cutoff_k"} <= set(rows[0])
    for f in ("transverse.png", "eigenvalues.csv", "wave.pvd", "wave.npz"):
        assert (o / f).stat().st_size > 0
    assert list(o.glob("mode_k*.pvd")) and list(o.glob("mode_k*.npz"))
    # the bending branch of the run's wave against the law of its own null vectors
    law = [float(x["bending_law"]) for x in rows]
    got = [float(x["bending_rate"]) for x in rows]
    assert got[1] == pytest.approx(law[1], rel=0.05) and law[1] < 0


@pytest.mark.parametrize("keys, words", [
    ({"k_min": "0.5"}, ["k_min", "k_max"]),
    ({"k_max": "4.0"}, ["k_max", "range"]),
    ({"num": "1"}, ["num", "range"]),
    ({"k_mx": "1.0"}, ["k_mx", "k_max"]),
])
def test_bad_transverse_settings_are_one_clear_line(tmp_path, keys, words, capsys):
    rc, _, err = cli(["run", str(_case(tmp_path, **keys)), "--out", str(tmp_path / "o"), "-q"],
                     capsys)
    assert rc == 2
    one_clear_line(err, words)
    assert not (tmp_path / "o" / "summary.csv").exists()


def test_a_start_file_that_is_not_a_wave_is_one_clear_line(tmp_path, capsys):
    (tmp_path / "w.npz").write_bytes(b"not a wave")
    c = _case(tmp_path)
    c.write_text(c.read_text().replace('start = "run"', 'start = "file"\nstart_file = "w.npz"')
                 .replace("start_time = 200.0\n", ""))
    rc, _, err = cli(["run", str(c), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2
    one_clear_line(err, ["w.npz"])
    assert not (tmp_path / "o" / "summary.csv").exists()


def test_wavenumbers_out_of_range_are_refused(wave):
    twp, w = wave
    with pytest.raises(ParameterError, match="range"):
        transverse_spectrum(twp, w, [0.1, 5.0])


def _family_case(tmp_path, start=None):
    """``f.toml``: a family of two points (slope 0.634, 0.636) with transverse_every = 1,
    from a co-moving run or (``start``, a wave) from that wave's file."""
    text = CASE.format(hb=HB, transverse="k_max = 0.2\nnum = 3\neigenvalues = 6").replace(
        'kind = "transverse"', 'kind = "travelling_wave"')
    if start is not None:
        path = save_wave(tmp_path / "start.npz", start)
        text = text.replace('start = "run"', f'start = "file"\nstart_file = "{path}"').replace(
            "start_time = 200.0\n", "")
    text += ('[continuation]\nparameter = "slope"\nvalues = [0.634, 0.636]\n'
             'transverse_every = 1\nstability_every = 0\ncorrector = "newton"\n')
    (tmp_path / "f.toml").write_text(text)


@pytest.mark.slow  # 8 s; the family with transverse_every runs in the default run through
# tests/test_cli.py (cases/transverse_fig11.toml, its columns and figure checked)
def test_a_family_gets_the_transverse_columns_and_figure(tmp_path, capsys):
    """[continuation] transverse_every = 1: every point of the family has its band, the
    bending coefficient of each point equals the transverse kind's on that point's wave."""
    _family_case(tmp_path)
    rc, _, err = cli(["run", str(tmp_path / "f.toml"), "--out", str(tmp_path / "o"), "-q"],
                     capsys)
    assert rc == 0, err
    o = tmp_path / "o"
    rows = list(csv.DictReader(open(o / "family.csv")))
    assert len(rows) == 2 and (o / "transverse_family.png").stat().st_size > 0
    Db = [float(r["bending_coefficient"]) for r in rows]
    assert all(d > 0 for d in Db), Db
    # the second point's wave through the transverse kind: the same D_b
    (tmp_path / "t.toml").write_text(
        _case(tmp_path, k_max="0.2", num="3").read_text()
        .replace('start = "run"', f'start = "file"\nstart_file = "{o / "points" / "0002.npz"}"')
        .replace("start_time = 200.0\n", "").replace("slope = 0.633", "slope = 0.636"))
    rc, _, err = cli(["run", str(tmp_path / "t.toml"), "--out", str(tmp_path / "t"), "-q"],
                     capsys)
    assert rc == 0, err
    last = list(csv.DictReader(open(tmp_path / "t" / "summary.csv")))[-1]
    assert float(last["bending_law"]) == pytest.approx(-Db[1] * 0.2**2, rel=1e-6)


def test_transverse_keys_without_transverse_every_are_inert(tmp_path, capsys):
    text = CASE.format(hb=HB, transverse="num = 5").replace('kind = "transverse"',
                                                            'kind = "travelling_wave"')
    (tmp_path / "f.toml").write_text(text)
    rc, _, err = cli(["run", str(tmp_path / "f.toml"), "--out", str(tmp_path / "o"), "-q"],
                     capsys)
    assert rc == 2
    one_clear_line(err, ["[transverse] num", "transverse_every"])


def test_an_arnoldi_pass_that_does_not_converge_is_retried_then_named(monkeypatch):
    """ARPACK's restarts are bounded: a pass that does not converge is tried again with
    twice the Arnoldi vectors, and one that never converges raises EigenvalueError
    naming the shift (the unbounded pass restarted for over 20 minutes)."""
    import scipy.sparse as sp

    from pft_fem.travelling import spectrum as spec

    rng = np.random.default_rng(5)
    n = 400
    A = sp.diags(-np.linspace(0.0, 1.0, n)) + sp.random(n, n, 0.01, random_state=rng) * 1e-3
    Mm = sp.identity(n, format="csr")
    calls = []
    eigs = spec.spla.eigs

    def counted(*a, **kw):
        calls.append(kw["ncv"])
        return eigs(*a, **kw)

    monkeypatch.setattr(spec.spla, "eigs", counted)
    lam, V, _ = spec.leading_eigenvalues(A, Mm, 4, 0.01, 1e-10)
    want = np.sort(np.linalg.eigvals(A.toarray()))
    want = want[np.argsort(np.abs(want - 0.01))][:4]
    assert np.allclose(np.sort_complex(lam), np.sort_complex(want), atol=1e-8)
    assert calls == [20]  # converged at once: nothing changes where ARPACK converges
    calls.clear()
    monkeypatch.setattr(spec, "ARPACK_RESTARTS", 1)  # a cluster: 400 eigenvalues in 0.01
    cluster = sp.diags(-0.01 * np.linspace(0.0, 1.0, n)).tocsr()
    with pytest.raises(spec.EigenvalueError, match=r"^the 4 eigenvalues nearest 0\.01 not "
                                                   r"found to 1e-14 within 1 restarts") as e:
        spec.leading_eigenvalues(cluster, Mm, 4, 0.01, 1e-14, ncv=9)
    assert calls == [9, 18, 36]  # doubled twice
    assert "residual history" not in str(e.value) and isinstance(e.value, ConvergenceError)


def test_a_family_point_whose_eigenvalues_are_not_found_keeps_its_row(tmp_path, capsys,
                                                                      monkeypatch, wave):
    """The first point's check at k = 0.01 fails: its D_b is not reported (the law is
    unchecked), the rest of its row is; the second point's whole transverse spectrum
    fails: its row stays with the transverse columns empty and run.log says why."""
    from pft_fem.travelling import transverse as tr
    from pft_fem.travelling.spectrum import EigenvalueError

    real, calls = tr.transverse_spectrum, []

    def failing(*a, **kw):
        calls.append(1)
        if len(calls) > 1:
            raise EigenvalueError("the 6 eigenvalues nearest 0.01 not found (a test)")
        return real(*a, **kw)

    monkeypatch.setattr(tr, "transverse_spectrum", failing)
    _family_case(tmp_path, start=wave[1])
    rc, _, err = cli(["run", str(tmp_path / "f.toml"), "--out", str(tmp_path / "o"), "-q"],
                     capsys)
    assert rc == 0, err
    rows = list(csv.DictReader(open(tmp_path / "o" / "family.csv")))
    assert len(rows) == 2
    first, second = rows
    assert math.isnan(float(first["bending_coefficient"]))
    assert math.isnan(float(first["bending_check_rate"]))
    assert float(first["bending_perturbation_theory"]) > 0
    assert math.isfinite(float(first["transverse_growth_rate_2d"]))
    assert second["transverse_unstable"] == "not computed"
    assert math.isnan(float(second["bending_perturbation_theory"]))
    log = (tmp_path / "o" / "run.log").read_text()
    assert "family point 2: transverse stability not computed: the 6 eigenvalues" in log
