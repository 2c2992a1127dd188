"""The joint fit of the paper's open test: wave targets in the calibration (their
derivatives, their table format, the penalty where there is no wave), the scales
as free parameters, and the resumable evaluation log."""

from __future__ import annotations

from pathlib import Path

import pytest

from pft_fem import Material, Scales
from pft_fem.calibration import (
    WAVE_PENALTY,
    DataError,
    EvaluationLog,
    calibrate,
    dataset_residuals,
    load_dataset,
)
from pft_fem.calibration.wave_model import WaveMesh, WaveModel
from pft_fem.params import slope_from_angle
from pft_fem.steady.thresholds import first_integral

ROOT = Path(__file__).resolve().parents[1]

START = ROOT / "cases" / "paper" / "targets" / "wave_start_mu05.npz"
MU05 = Material(rho_star=0.6, A=5.5, delta0=0.6, u=2.7, mu0=0.5)
SMALL = WaveMesh(L=700.0, Nz=6, dx_front=1.5, dx_far=6.0, ahead=105.0)


@pytest.fixture(scope="module")
def small_model():
    return WaveModel.from_file(START, 0.633, MU05, mesh=SMALL)


def test_wave_derivatives_are_those_of_resolved_waves(small_model):
    """The implicit-function derivatives of the wave's measures equal central
    differences of waves solved again at perturbed parameters (an independent
    computation: two Newton solves per parameter instead of one factorization)."""
    wm, cond, mass = small_model, "given_excess_mass", 200.0
    assert wm.solve(0.633, cond, mass, MU05) is not None
    free = ["mu0", "delta0", "tau"]
    targets = ("speed", "h_bed_over_h_stop", "h_max", "width_no_tail", "static_layer_peak")
    d = wm.sensitivities(0.633, cond, mass, free, targets)
    for j, p in enumerate(free):
        e = 1e-4
        vals = []
        for sgn in (1.0, -1.0):
            if p == "tau":
                w = wm.solve(0.633, cond, mass, MU05, Scales(tau=1.0 + sgn * e))
            else:
                w = wm.solve(0.633, cond, mass, MU05.replace(**{p: getattr(MU05, p) + sgn * e}))
            vals.append(w.measures())
        for t in targets:
            fd = (vals[0][t] - vals[1][t]) / (2 * e)
            assert d[t][j] == pytest.approx(fd, rel=2e-3, abs=1e-6 * max(1.0, abs(fd))), (p, t)
    assert wm.solve(0.633, cond, mass, MU05) is not None  # back at the start


def test_a_fit_continues_from_the_previous_wave(small_model):
    """A nearby material costs one short Newton solve from the stored wave (with the
    derivatives' predictor), and the speed moves by the derivative's amount."""
    wm, cond = small_model, "given_excess_mass"
    w0 = wm.solve(0.633, cond, 200.0, MU05)
    d = wm.sensitivities(0.633, cond, 200.0, ["mu0"], ("speed",))["speed"][0]
    n = wm.solves
    w1 = wm.solve(0.633, cond, 200.0, MU05.replace(mu0=0.51))
    assert wm.solves - n == 1
    assert w1.newton.iterations <= 3
    assert w1.speed - w0.speed == pytest.approx(0.01 * d, rel=0.05)
    wm.solve(0.633, cond, 200.0, MU05)


def _wave_csv(tmp_path, header, row):
    p = tmp_path / "w.csv"
    p.write_text(f"# a wave table\n{header}\n{row}\n")
    return p


@pytest.mark.parametrize("header,row,match", [
    ("slope,speed", "0.633,1.9", "exactly one of the columns"),
    ("slope,given_excess_mass,given_h_bed_over_h_stop,speed", "0.633,100,1,1.9",
     "exactly one of the columns"),
    ("slope,given_excess_mass,excess_mass", "0.633,100,120", "both given"),
    ("slope,given_excess_mass,sigma_speed", "0.633,100,0.1", "no target column"),
    ("slope,given_excess_mass,speed", "0.633,100,", "every target value is empty"),
    ("slope,given_excess_mass,speed,sigma_speed", "0.633,100,1.9,-1", "must be positive"),
    ("slope,given_excess_mass,speed,colour", "0.633,100,1.9,red", "unknown column 'colour'"),
])
def test_wave_table_errors_name_the_problem(tmp_path, header, row, match):
    with pytest.raises(DataError, match=match):
        load_dataset(_wave_csv(tmp_path, header, row), "wave")


def test_a_wave_table_needs_a_model(tmp_path):
    ds = load_dataset(_wave_csv(tmp_path, "slope,given_excess_mass,speed", "0.633,100,1.9"),
                      "wave")
    with pytest.raises(DataError, match="needs a wave model"):
        dataset_residuals(ds, MU05)


class _NoWave:
    """A wave model that never finds a wave (the calibration's side of the penalty)."""

    mesh = SMALL
    states: dict = {}

    def solve(self, *a, **k):
        return None

    def has_wave(self, key):
        return False


def test_no_wave_is_the_finite_penalty(tmp_path):
    ds = load_dataset(_wave_csv(tmp_path, "slope,given_excess_mass,speed,width",
                                "0.633,100,1.9,"), "wave")
    ds.model = _NoWave()
    r = dataset_residuals(ds, MU05)
    assert r.tolist() == [WAVE_PENALTY]  # one target given, one residual, finite


class _WaveThenNone:
    """A wave model whose first solve gives a wave of speed 2 and the next none."""

    mesh = SMALL
    states: dict = {}

    def __init__(self):
        self.calls = 0

    def solve(self, *a, **k):
        self.calls += 1
        if self.calls > 1:
            return None

        class W:
            def measures(self, threshold, window=None):
                return {"speed": 2.0}
        return W()


def test_losing_the_wave_costs_more_than_the_last_wave(tmp_path):
    """A step into parameters without a wave costs the last residual moved a penalty
    further from zero: never less than where the optimizer came from."""
    ds = load_dataset(_wave_csv(tmp_path, "slope,given_excess_mass,speed,sigma_speed",
                                "0.633,100,1.9,0.1"), "wave")
    ds.model = _WaveThenNone()
    assert dataset_residuals(ds, MU05)[0] == pytest.approx(1.0)
    assert dataset_residuals(ds, MU05)[0] == pytest.approx(1.0 + WAVE_PENALTY)


def _stability_rows(m, sc, angles):
    return [(a, first_integral(slope_from_angle(a), m, sc).fold()[0]) for a in angles]


def test_the_scales_are_fitted_parameters(tmp_path):
    """Every length of the steady problem scales with l/d (Scales docstring): data made
    as 1.3 x h_stop(l/d = 1) give l/d = 1.3; tau does not enter the steady problem
    and is reported undetermined."""
    m = Material()
    rows = _stability_rows(m, Scales(), (32.0, 33.0, 35.0, 38.0))
    p = tmp_path / "s.csv"
    p.write_text("angle_deg,h_stop\n" + "".join(f"{a},{1.3 * h!r}\n" for a, h in rows))
    ds = load_dataset(p, "stability", m)
    res = calibrate(ds, free=["l_over_d"], material=m)
    assert res.values["l_over_d"] == pytest.approx(1.3, rel=1e-6)
    assert res.scales.l_over_d == pytest.approx(1.3, rel=1e-6)
    res = calibrate(ds, free=["l_over_d", "tau"], material=m)
    assert "tau" in res.undetermined and "l_over_d" not in res.undetermined


def test_a_killed_fit_resumes_without_repeating_evaluations(tmp_path):
    """A fit stopped after 3 evaluations and run again with its log takes those from
    the log and ends exactly where an uninterrupted fit ends; a line cut short by the
    kill is ignored."""
    data = ROOT / "cases" / "calibration" / "synthetic_stability.csv"
    m0 = Material(A=5.0, delta0=0.58)
    ds = load_dataset(data, "stability", m0)
    full = calibrate(ds, free=["A", "delta0"], material=m0)
    log = tmp_path / "evaluations.jsonl"
    calibrate(ds, free=["A", "delta0"], material=m0, evaluations=EvaluationLog(log),
              max_nfev=3)
    with open(log, "a") as fh:
        fh.write('{"kind": "f", "y": "0x1.0p+0,0x1')  # the kill's half-written line
    ev = EvaluationLog(log)
    seen = []
    again = calibrate(ds, free=["A", "delta0"], material=m0, evaluations=ev,
                      progress=lambda n, c: seen.append(c))
    assert ev.reused >= 3
    assert again.values == full.values
    assert seen == [c for _, c in again.history]  # the progress report, every evaluation


def test_the_arclength_path_of_the_homotopy_lands_on_the_same_wave(small_model):
    """The fallback of the homotopy (its path followed by pseudo-arclength, for paths
    with a fold) ends on the wave that the natural steps reach directly."""
    wm, cond = small_model, "given_excess_mass"
    w0 = wm.solve(0.633, cond, 200.0, MU05)
    P0, x0, twp = wm.states[(0.633, cond, 200.0)]
    P1 = {**P0, "mu0": 0.52, "tau": 1.05}
    x = wm._arclength(twp, x0.copy(), dict(P0), P1, cond, 0.0)
    assert x is not None
    speed_path = float(x[-2])
    w1 = wm.solve(0.633, cond, 200.0, MU05.replace(mu0=0.52), Scales(tau=1.05))
    assert speed_path == pytest.approx(w1.speed, rel=1e-8)
    assert w1.speed != pytest.approx(w0.speed, rel=1e-3)  # the path did go somewhere
    wm.solve(0.633, cond, 200.0, MU05)


def test_saved_waves_are_where_a_resumed_fit_continues(small_model, tmp_path):
    """The waves a fit saves load into a fresh model on the same mesh: the first
    evaluation after a resume is the wave it stopped at (one Newton solve that starts
    converged)."""
    wm, cond = small_model, "given_excess_mass"
    w0 = wm.solve(0.633, cond, 200.0, MU05.replace(mu0=0.51))
    wm.save(tmp_path)
    fresh = WaveModel.from_file(START, 0.633, MU05, mesh=SMALL)
    assert fresh.load(tmp_path) == len(wm.states)
    w1 = fresh.solve(0.633, cond, 200.0, MU05.replace(mu0=0.51))
    assert fresh.solves == 1 and w1.newton.iterations == 0
    assert w1.speed == pytest.approx(w0.speed, rel=1e-10)
    wm.solve(0.633, cond, 200.0, MU05)


@pytest.mark.slow  # (9 s; the CLI run of the joint fit's quick variant covers the family)
def test_the_slope_family_of_a_wave_is_the_wave_of_each_slope(small_model):
    """The fitted wave continued in the slope at its excess mass (the fitted material's
    Fig. 11): every point keeps the mass, lies in the range, and is the wave the model
    finds at that slope and mass by its own route (the start wave moved there by the
    natural homotopy, not the arclength family)."""
    wm, cond, mass = small_model, "given_excess_mass", 200.0
    w = wm.solve(0.633, cond, mass, MU05)
    points, stopped = wm.slope_family(w, 0.628, 0.64, ds=0.1)
    slopes = [s for s, _ in points]
    assert slopes == sorted(slopes) and 0.633 in slopes and len(slopes) >= 4
    assert 0.628 <= slopes[0] < 0.631 and 0.637 < slopes[-1] <= 0.64, (slopes, stopped)
    for s, p in points:
        assert p.problem.slope == s
        assert p.measures()["excess_mass"] == pytest.approx(mass, rel=1e-9)
    for s in (slopes[1], slopes[-2]):
        direct = WaveModel.from_file(START, 0.633, MU05, mesh=SMALL).solve(s, cond, mass, MU05)
        fam = dict(points)[s]
        assert fam.speed == pytest.approx(direct.speed, rel=1e-7)
        assert fam.h_bed == pytest.approx(direct.h_bed, rel=1e-7)
    with pytest.raises(Exception, match="outside"):
        wm.slope_family(w, 0.64, 0.65)
    wm.solve(0.633, cond, mass, MU05)


def test_a_slowly_converging_newton_goes_on_from_its_last_iterate(small_model):
    """Close to a fold Newton converges linearly: a solve that runs out of iterations
    at a small, still falling residual continues from its last iterate (and one that
    stalls at a large residual fails)."""
    from pft_fem.nonlinear import ConvergenceError

    calls = []

    class Problem:
        def __init__(self, history, iterations=None):
            self.history, self.iterations = history, iterations

        def solve(self, x, maxiter):
            calls.append((x, maxiter))
            if len(calls) == 1:
                raise ConvergenceError("slow", self.history, [], x="last iterate",
                                       iterations=self.iterations or maxiter)
            return type("W", (), {"newton": "converged"})()

    wm = small_model
    n, last = wm.solves, wm.last_newton
    assert wm._newton(Problem([1.0, 1e-5, 1e-7]), "guess").newton == "converged"
    assert calls == [("guess", wm.maxiter), ("last iterate", 2 * wm.maxiter)]
    assert wm.solves == n + 2
    calls.clear()
    with pytest.raises(ConvergenceError):
        wm._newton(Problem([1.0, 1e-2, 2e-2]), "guess")
    assert len(calls) == 1
    calls.clear()
    with pytest.raises(ConvergenceError):  # stopped before its iterations ran out
        wm._newton(Problem([1.0, 1e-5, 1e-7], iterations=2), "guess")
    assert len(calls) == 1
    wm.last_newton = last


def test_a_wave_moved_onto_its_own_mesh_is_unchanged():
    """place_on / transfer onto the mesh the state came from is the identity, also where
    the order parameter overshoots 1 (the upper wave's front: clipping it to 1 made the
    wave restart far from converged)."""
    import numpy as np

    from pft_fem.travelling.wave import place_on

    ref = SMALL.build()
    rng = np.random.default_rng(1)
    rho = 0.2 + 1.1 * rng.random(ref.N)  # up to 1.3
    h = 5.0 + rng.random(ref.ncol)
    rho2, h2 = place_on(ref, rho.reshape(ref.ncol, -1).ravel(), h, ref.x_col, ref.s_lev)
    assert np.max(rho) > 1.2
    assert np.allclose(h2, h, rtol=0, atol=1e-12)
    assert np.allclose(rho2, rho, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name,kind", [("stability", "stability"), ("flow_rule", "flow_rule"),
                                       ("velocity_ratio", "velocity_ratio"),
                                       ("static_layer", "static_layer")])
def test_the_residual_count_of_a_table_is_that_of_its_residuals(name, kind):
    """A fit counts its residuals from the tables without solving the model: the count
    is the length of the residual vector (and of the residual lines)."""
    d = load_dataset(ROOT / "cases" / "paper" / "targets" / f"{name}.csv", kind)
    r = dataset_residuals(d, MU05)
    assert d.n_residuals() == len(r) == len(d.residual_lines())


@pytest.mark.slow  # 15 s: the wave_check_mu05_upper figure checks the same branch
def test_the_upper_start_is_a_second_wave_on_the_same_bed(tmp_path):
    """cases/paper/targets/make_upper_start.py (on an 8-level mesh): the lower and the
    upper wave of the start material both ride a bed at h_stop (from the first
    integral, not the wave solver), the upper one heavier than the lower one; both run
    at one speed, the bed's (on a given bed the speed is set by the bed,
    docs/results/travelling_waves.md); the file starts the wave model on the upper wave."""
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location(
        "make_upper_start", ROOT / "cases" / "paper" / "targets" / "make_upper_start.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    lower, upper = mod.main(WaveMesh(Nz=8), out=tmp_path / "upper.npz")
    hs = first_integral(0.633, MU05).fold()[0]
    assert lower.h_bed == pytest.approx(hs, rel=1e-9)
    assert upper.h_bed == pytest.approx(hs, rel=1e-9)
    ml, mu = (w.measures()["excess_mass"] for w in (lower, upper))
    assert 1.3 * ml < mu
    assert upper.speed == pytest.approx(lower.speed, rel=1e-6)
    assert float(np.max(upper.h)) > float(np.max(lower.h))
    with np.load(tmp_path / "upper.npz") as z:
        assert {"rho", "h", "speed", "h_bed", "x_col", "s_lev"} <= set(z.files)
        assert float(z["speed"]) == upper.speed
    wm = WaveModel.from_file(tmp_path / "upper.npz", 0.633, MU05, mesh=WaveMesh(Nz=8))
    again = wm.solve(0.633, "given_h_bed_over_h_stop", 1.0, MU05)
    assert again.measures()["excess_mass"] == pytest.approx(mu, rel=1e-6)


def test_the_flux_balance_is_that_of_the_steady_solver_column_by_column():
    """``wave_balance.csv``'s flux fraction, c (h - h_bed) / J_s(h) weighted by each
    column's excess mass, on the shipped start wave (every third column: more columns
    than the spline's nodes), against J_s from the finite-element steady profile of
    each column's depth (an independent computation: no quadrature, no spline)."""
    import numpy as np

    from pft_fem.avalanche.frame import front_position
    from pft_fem.steady.chute import h_stop
    from pft_fem.steady.profile import steady_profile
    from pft_fem.travelling.balance import flux_balance

    with np.load(START) as z:
        h, x, c, hb = z["h"][::3], z["x_col"][::3], float(z["speed"]), float(z["h_bed"])
    b = flux_balance(h, x, c, hb, 0.633, MU05)
    hs = float(h_stop(0.633, MU05))
    body = np.flatnonzero((h > max(hs * (1 + 1e-3), hb)) & (x <= front_position(x, h, hb, 0.1)))
    assert b["columns"] == len(body) > 40 and b["h_stop"] == pytest.approx(hs, rel=1e-12)
    ratio = np.array([c * (h[i] - hb) / steady_profile(h[i], 0.633, MU05).flux for i in body])
    wts = (h[body] - hb) * np.gradient(x)[body]
    assert b["flux_fraction"] == pytest.approx(np.average(ratio, weights=wts), rel=1e-6)
    assert b["flux_fraction_peak"] == pytest.approx(ratio[np.argmax(h[body])], rel=1e-6)
    assert b["flux_fraction_max"] == pytest.approx(ratio.max(), rel=1e-6)
    assert 0.0 < b["flux_fraction_min"] < b["flux_fraction"] < b["flux_fraction_max"] < 1.0


def test_the_flux_fraction_a_wave_target_asks_for():
    """The target row of ``wave_balance.csv``: the experiment's speed times its mean
    excess (trapped mass over front and body) over the steady flux at the bed (h_stop,
    as the table gives it) plus that excess, the flux from the steady profile."""
    from pft_fem.app.kinds.calibrate import BALANCE_COLUMNS, target_balance
    from pft_fem.steady.chute import h_stop
    from pft_fem.steady.profile import steady_profile

    ds = load_dataset(ROOT / "cases" / "paper" / "targets" / "wave.csv", "wave", MU05)
    row = dict(zip(BALANCE_COLUMNS, target_balance(ds, 0, MU05, Scales()), strict=True))
    hs = float(h_stop(0.633, MU05))
    ebar = 8900.0 / 700.0
    assert row["mean_excess"] == pytest.approx(ebar, rel=1e-12)
    assert row["h_bed"] == pytest.approx(hs, rel=1e-12)
    assert row["flux_fraction"] == pytest.approx(
        1.9 * ebar / steady_profile(hs + ebar, 0.633, MU05).flux, rel=1e-7)
    assert row["wave"] == "target" and row["line"] == int(ds.lines[0])
