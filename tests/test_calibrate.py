"""Calibration: recovery of known parameters, identifiability, bad input."""

import numpy as np
import pytest

from pft_fem import Material, h_start, slope_from_angle
from pft_fem.calibration import DataError, Dataset, calibrate, load_dataset
from pft_fem.cli import main
from pft_fem.params import ParameterError
from pft_fem.steady.chute import flow_rule, h_stop


def _stability_data(m, angles, noise=0.0, rng=None):
    s = slope_from_angle(np.asarray(angles, float))
    hs = h_stop(s, m) * (1 + noise * (rng.standard_normal(len(s)) if noise else 0))
    hst = np.atleast_1d(h_start(s, m))
    hst = hst * (1 + noise * (rng.standard_normal(len(s)) if noise else 0))
    cols = {"h_stop": hs, "h_start": np.where(np.isfinite(hst), hst, np.nan)}
    if noise:
        cols["sigma_h_stop"] = noise * h_stop(s, m)
        cols["sigma_h_start"] = noise * np.where(np.isfinite(hst), hst, 1.0)
    return Dataset("stability", np.atleast_1d(s), cols, "synthetic")


SETS = [
    Material(rho_star=0.6, A=5.5, delta0=0.6),  # the paper's sand on velvet
    Material(rho_star=0.5, A=8.0, delta0=0.5),
    Material(rho_star=0.7, A=3.0, delta0=0.65),
]


@pytest.mark.parametrize("true", SETS, ids=["paper", "set2", "set3"])
def test_noise_free_recovery(true):
    from pft_fem.steady.thresholds import delta_start, delta_stop

    a0 = np.degrees(np.arctan(delta_stop(true))) + 0.3
    a1 = np.degrees(np.arctan(delta_start(true))) + 6.0
    d = _stability_data(true, np.linspace(a0, a1, 15))
    start = true.replace(rho_star=true.rho_star * 0.9, A=true.A * 1.3, delta0=true.delta0 * 0.95)
    r = calibrate(d, free=("rho_star", "A", "delta0"), material=start)
    assert r.success
    for p in ("rho_star", "A", "delta0"):
        assert r.values[p] == pytest.approx(getattr(true, p), rel=1e-6), p
    assert not r.undetermined


def test_noisy_recovery_within_reported_uncertainty():
    rng = np.random.default_rng(11)
    true = SETS[0]
    d = _stability_data(true, np.linspace(31.8, 40.0, 15), noise=0.03, rng=rng)
    r = calibrate(d, free=("rho_star", "A", "delta0"),
                  material=true.replace(rho_star=0.5, A=4.0, delta0=0.55))
    for p in ("rho_star", "A", "delta0"):
        z = abs(r.values[p] - getattr(true, p)) / r.stderr[p]
        assert z < 3.0, (p, r.values[p], r.stderr[p])
    # the reported covariance against one computed here from a central-difference
    # Jacobian of the residuals at the fitted values: s^2 (J^T J)^-1
    from pft_fem.calibration import dataset_residuals

    free = ("rho_star", "A", "delta0")
    x = np.array([r.values[p] for p in free])
    J = np.empty((len(dataset_residuals(d, r.material)), 3))
    for k in range(3):
        e = 1e-6 * x[k]
        up = r.material.replace(**{free[k]: x[k] + e})
        dn = r.material.replace(**{free[k]: x[k] - e})
        J[:, k] = (dataset_residuals(d, up) - dataset_residuals(d, dn)) / (2 * e)
    res = dataset_residuals(d, r.material)
    cov = np.linalg.inv(J.T @ J) * float(res @ res) / (len(res) - 3)
    err = np.sqrt(np.diag(cov))
    for i, p in enumerate(free):
        assert r.stderr[p] == pytest.approx(err[i], rel=1e-3), p
    corr = cov / np.outer(err, err)
    assert np.allclose(r.correlation, corr, atol=1e-3)
    assert abs(corr[0, 1]) > 0.5  # rho_star and A are strongly correlated here


def test_flow_rule_fixes_mu0_and_the_ratio_fixes_u():
    true = SETS[0]
    ratios = np.array([1.2, 1.6, 2.2])
    rows = []
    for a in (33.0, 36.0):
        fr = flow_rule([slope_from_angle(a)], ratios, true, keep_profiles=False)
        rows.append((a, fr))
    s = np.concatenate([np.full(3, slope_from_angle(a)) for a, _ in rows])
    fr_data = Dataset("flow_rule", s, {"h_over_h_stop": np.tile(ratios, 2),
                                       "froude": np.concatenate([f["froude"] for _, f in rows])})
    r_data = Dataset("velocity_ratio", s, {"h_over_h_stop": np.tile(ratios, 2),
                                           "velocity_ratio": np.concatenate(
                                               [f["velocity_ratio"] for _, f in rows])})
    res = calibrate([fr_data, r_data], free=("mu0", "u"), material=true.replace(mu0=1.0, u=1.5))
    assert res.values["mu0"] == pytest.approx(2.0, rel=1e-6)
    assert res.values["u"] == pytest.approx(2.7, rel=1e-6)


@pytest.mark.parametrize("true,free,start", [
    (Material(mixing="logistic", mixing_width=0.12, mixing_center=0.35),
     ("mu0", "mixing_width", "mixing_center"),
     dict(mu0=1.0, mixing_width=0.25, mixing_center=0.5)),
    (Material(mixing="two_exponent", u=2.0, mixing_a=1.8), ("mu0", "u", "mixing_a"),
     dict(mu0=1.3, u=2.6, mixing_a=1.2))], ids=["logistic", "two_exponent"])
def test_the_mixing_function_s_parameters_are_recovered(true, free, start):
    """The flow rule and the velocity ratio of a material with another mixing function
    (noise-free, three depths at two angles) give its parameters back from a wrong start."""
    ratios = np.array([1.3, 2.0, 3.5])
    rows = [(a, flow_rule([slope_from_angle(a)], ratios, true, keep_profiles=False))
            for a in (33.0, 36.0)]
    s = np.concatenate([np.full(len(ratios), slope_from_angle(a)) for a, _ in rows])
    hh = np.tile(ratios, 2)
    fr = Dataset("flow_rule", s, {"h_over_h_stop": hh, "froude": np.concatenate(
        [f["froude"] for _, f in rows])})
    vr = Dataset("velocity_ratio", s, {"h_over_h_stop": hh, "velocity_ratio": np.concatenate(
        [f["velocity_ratio"] for _, f in rows])})
    res = calibrate([fr, vr], free=free, material=true.replace(**start))
    for p in free:
        assert res.values[p] == pytest.approx(getattr(true, p), rel=1e-5), p
    assert res.material.mixing == true.mixing


@pytest.mark.parametrize("material,free", [(Material(), ("A", "mixing_width")),
                                           (Material(mixing="logistic"), ("A", "u"))])
def test_a_parameter_the_mixing_family_does_not_use_is_not_free(material, free):
    with pytest.raises(ParameterError, match=rf"{free[1]}: not a parameter of the material's "
                                             rf"mixing function \(mixing = '{material.mixing}'"):
        calibrate(_stability_data(SETS[0], np.linspace(32, 40, 5)), free=free,
                  material=material)


def test_a_choice_is_not_a_free_parameter():
    with pytest.raises(ParameterError,
                       match=r"distinct names among .*mixing_a.*got \['A', 'mixing'\]"):
        calibrate(_stability_data(SETS[0], np.linspace(32, 40, 5)), free=("A", "mixing"))


def test_unconstrained_parameter_is_reported():
    """h_stop and h_start do not depend on u or mu0: fitting them to stability
    data alone must flag them, not print error bars."""
    d = _stability_data(SETS[0], np.linspace(32, 40, 10))
    r = calibrate(d, free=("A", "u"), material=SETS[0].replace(A=5.0))
    assert "u" in r.undetermined and "A" not in r.undetermined
    assert np.isnan(r.stderr["u"]) and np.isfinite(r.stderr["A"])
    assert any("NOT DETERMINED" in line for line in r.report())
    assert r.values["A"] == pytest.approx(5.5, rel=1e-6)


BAD = [
    ("angle_deg,h_stp\n33,5\n", "stability", "line 1", "missing column 'h_stop' or 'h_start'"),
    ("angle_deg,h_stop\n33,five\n", "stability", "line 2", "column 'h_stop': 'five' is not"),
    ("angle_deg,h_stop\n33,5\n30,8\n", "stability", "line 3", "below delta_stop"),
    ("angle_deg,h_stop\n33,-5\n", "stability", "line 2", "column 'h_stop': -5 must be positive"),
    ("slope,h_over_h_stop,froude\n0.7,1.5\n", "flow_rule", "line 2", "2 fields"),
    ("angle_deg,froude\n33,0.1\n", "flow_rule", "line 1", "missing column 'h_over_h_stop'"),
    ("angle_deg,h_over_h_stop,froude\n33,0.5,0.1\n", "flow_rule", "line 2", "below 1"),
    ("angle_deg,h_stop,colour\n33,5,red\n", "stability", "line 1", "unknown column 'colour'"),
]


@pytest.mark.parametrize("text,kind,where,what", BAD)
def test_bad_data_names_file_line_column(text, kind, where, what, tmp_path):
    p = tmp_path / "data.csv"
    p.write_text("# a comment line\n" + text)
    with pytest.raises(DataError) as e:
        load_dataset(p, kind, Material())
    msg = str(e.value)
    assert str(p) in msg
    # the comment line counts: report the file's own line numbers
    n = int(where.split()[1]) + 1
    assert f"line {n}" in msg, msg
    assert what in msg, msg


def test_calibrate_cli_bad_data_is_one_clear_error(tmp_path, capsys):
    (tmp_path / "d.csv").write_text("angle_deg,h_stop\n33,abc\n")
    (tmp_path / "c.toml").write_text(
        'kind = "calibrate"\n[calibrate]\nfree = ["A"]\n[[calibrate.data]]\nfile = "d.csv"\n'
        'kind = "stability"\n')
    assert main(["calibrate", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "line 2, column 'h_stop'" in err and "Traceback" not in err
    (tmp_path / "c.toml").write_text(
        'kind = "calibrate"\n[calibrate]\nfree = ["Alpha"]\n[[calibrate.data]]\nfile = "d.csv"\n'
        'kind = "stability"\n')
    assert main(["calibrate", str(tmp_path / "c.toml")]) == 2
    assert "unknown parameter 'Alpha'" in capsys.readouterr().err


def test_fitted_material_toml_is_includable(tmp_path):
    root = __import__("pathlib").Path(__file__).resolve().parents[1]
    out = tmp_path / "cal"
    assert main(["calibrate", str(root / "cases" / "calibration" / "fig6_fit.toml"), "--out",
                 str(out), "-q"]) == 0
    (tmp_path / "case.toml").write_text(
        f'include = ["{out / "fitted_material.toml"}"]\nkind = "steady"\n[steady]\n'
        'slope = 0.7\nh_over_h_stop = 1.5\n')
    from pft_fem.app.runner import load_case

    case = load_case(tmp_path / "case.toml")
    assert case.material().A == pytest.approx(5.39, abs=0.05)


def _soft_flow_data(law, m, angles=(33.0, 37.0), ratios=(1.5, 2.0, 3.0)):
    """Flow-rule and velocity-ratio tables made with the soft-grain law ``law``."""
    ratios = np.asarray(ratios, float)
    s, fr_rows = [], []
    for a in angles:
        fr_rows.append(flow_rule([slope_from_angle(a)], ratios, m, keep_profiles=False,
                                 fluid_law=law))
        s.append(np.full(len(ratios), slope_from_angle(a)))
    s = np.concatenate(s)
    h = np.tile(ratios, len(angles))
    return [Dataset("flow_rule", s, {"h_over_h_stop": h, "froude": np.concatenate(
                [f["froude"] for f in fr_rows])}, "synthetic"),
            Dataset("velocity_ratio", s, {"h_over_h_stop": h, "velocity_ratio": np.concatenate(
                [f["velocity_ratio"] for f in fr_rows])}, "synthetic")]


def test_soft_grain_law_parameter_recovered():
    """A parameter of Eq. 19 is free with the soft-grain law: beta recovered from
    flow-rule and velocity-ratio rows made with beta = 2 (the start, 2.25, gives Froude
    numbers 5-10 % off these)."""
    from pft_fem.params import SoftGrainLaw

    m = SETS[0]
    data = _soft_flow_data(SoftGrainLaw(alpha=1.3, beta=2.0), m, angles=(35.0,),
                           ratios=(2.0,))
    res = calibrate(data, free=("beta",), material=m, fluid_law=SoftGrainLaw(alpha=1.3),
                    tol=1e-10)
    assert res.values["beta"] == pytest.approx(2.0, rel=1e-6)
    assert res.fluid_law.beta == res.value("beta") == res.values["beta"]
    assert res.fluid_law.alpha == 1.3 and not res.undetermined


def test_soft_grain_law_only_two_combinations_are_determined():
    """In Eq. 19, S = sqrt(xi p) enters as alpha/S and beta I/S: the law, and so every
    velocity, depends on alpha/sqrt(xi) and beta/sqrt(xi) only (checked on the flow
    rule), and a fit of all three finds a direction along which nothing changes and
    reports the parameters along it as not determined."""
    from pft_fem.params import SoftGrainLaw

    m = SETS[0]
    law = SoftGrainLaw(alpha=1.05, beta=2.25, xi=1e-4)
    same = SoftGrainLaw(alpha=1.05 * 2.0, beta=2.25 * 2.0, xi=4e-4)
    a = flow_rule([0.7], [1.5, 2.5], m, keep_profiles=False, fluid_law=law)
    b = flow_rule([0.7], [1.5, 2.5], m, keep_profiles=False, fluid_law=same)
    assert np.allclose(a["froude"], b["froude"], rtol=1e-7)
    data = _soft_flow_data(law, m, angles=(35.0,), ratios=(1.5, 3.0))
    res = calibrate(data, free=("alpha", "beta", "xi"), material=m, fluid_law=law, tol=1e-8)
    sv = res.singular_values
    assert sv[-1] < 1e-6 * sv[0], sv
    assert res.undetermined and set(res.undetermined) <= {"alpha", "beta", "xi"}
    assert any("NOT DETERMINED" in line for line in res.report())


def test_soft_grain_law_parameters_need_the_soft_law():
    from pft_fem.params import ParameterError

    data = _soft_flow_data(None, SETS[0], angles=(35.0,), ratios=(1.5, 2.0))
    with pytest.raises(ParameterError, match="soft-grain fluid law"):
        calibrate(data, free=("mu0", "alpha"), material=SETS[0])
    res = calibrate(data, free=("mu0",), material=SETS[0].replace(mu0=1.5))
    assert res.value("mu0") == pytest.approx(2.0, rel=1e-6)
    with pytest.raises(ParameterError, match="did not use"):
        res.value("alpha")


def test_the_fit_summary_and_the_tables_are_those_of_the_residuals(tmp_path):
    """``fit.csv`` (start cost, cost, misfits) and ``tables.csv`` (each table's count,
    rms, sum of squares, extremes) against ``residuals.csv`` and ``history.csv`` of the
    same run (a linear loss: the cost of least squares is half the sum of squared
    residuals, and the optimum the cheapest evaluation; with a robust loss the cost is
    that loss's)."""
    import csv
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "cal"
    assert main(["calibrate", str(root / "cases" / "calibration" / "fig6_fit.toml"), "--out",
                 str(out), "-q"]) == 0

    def rows(name):
        with open(out / name) as fh:
            return list(csv.DictReader(fh))

    res = rows("residuals.csv")
    fit, = rows("fit.csv")
    tables = rows("tables.csv")
    assert [t["file"] for t in tables] == ["synthetic_stability.csv"]
    for t in tables:
        r = np.array([float(x["residual"]) for x in res if x["file"] == t["file"]])
        assert int(t["residuals"]) == len(r)
        assert float(t["rms"]) == pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-9)
        assert float(t["misfit"]) == pytest.approx(r @ r, rel=1e-9)
        assert (float(t["min"]), float(t["max"])) == (pytest.approx(r.min()),
                                                      pytest.approx(r.max()))
    r = np.array([float(x["residual"]) for x in res])
    assert float(fit["cost"]) == pytest.approx(0.5 * r @ r, rel=1e-6)
    assert float(fit["steady_misfit"]) == pytest.approx(r @ r, rel=1e-9)
    assert float(fit["wave_misfit"]) == 0.0 and fit["converged"] == "True"
    hist = rows("history.csv")
    assert int(fit["evaluations"]) == len(hist)
    assert float(fit["start_cost"]) == float(hist[0]["cost"])
    assert float(fit["cost"]) == pytest.approx(min(float(h["cost"]) for h in hist), rel=1e-12)


def test_every_kind_of_table_has_a_format_a_model_and_a_figure():
    """The kinds of table are three registries (pft_fem.calibration.data.DATA_KINDS,
    pft_fem.calibration.models.MODELS, pft_fem.plots.calibration.FIGURES): the same kinds,
    in the same order, and each model of the interface of TableModel."""
    from pft_fem.calibration import DATA_KINDS, MODELS, TableModel
    from pft_fem.plots.calibration import FIGURES

    assert list(MODELS) == list(DATA_KINDS) == list(FIGURES)
    assert all(isinstance(m, TableModel) for m in MODELS.values())


def test_the_wave_mesh_is_checked_where_it_is_declared():
    """WaveMesh's fields carry their ranges (the [wave_model] keys are derived from
    them) and it checks the relations between them."""
    from pft_fem import ParameterError
    from pft_fem.calibration.wave_model import WaveMesh

    with pytest.raises(ParameterError, match="Nz"):
        WaveMesh(Nz=0)
    with pytest.raises(ParameterError, match="dx_front <= dx_far"):
        WaveMesh(dx_front=9.0)
    with pytest.raises(ParameterError, match="ahead"):
        WaveMesh(ahead=5.0)
