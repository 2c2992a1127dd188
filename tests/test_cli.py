"""Every case in cases/ runs through the CLI; bad input gives one clear error."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pft_fem import Material, h_stop_quadrature, laws, steady_profile
from pft_fem.app.manifest import read_short_settings, short_settings
from pft_fem.cli import main
from pft_fem.steady import default_elements

ROOT = Path(__file__).resolve().parents[1]
CASES = sorted((ROOT / "cases").rglob("*.toml"))

# Every case runs on its short settings (by case parameters, never by detecting CI):
# cases/short.toml, the one place of them (pft reproduce --quick and the docs' gallery
# run the same).
SHORT = read_short_settings()


def _kind(path):
    """The case kind of ``path``, with its includes merged (as the runner reads it)."""
    from pft_fem.app.schema import read_toml

    return read_toml(path).get("kind")


def short_args(path):
    """The ``--set`` overrides of the case file ``path`` in cases/short.toml; a shipped
    case without an entry there fails (every case needs one, ``set = []`` if its full
    run is short)."""
    got = short_settings(path, SHORT)
    assert got is not None, f"cases/short.toml has no entry for {path.relative_to(ROOT)}"
    return got


# cases whose shortened run is another's: fig11_open_point.toml is fate_point.toml with
# the bed at 1.0 h_stop (its default there too)
SAME_AS = {"fig11_open_point.toml": "sweeps/fate_point.toml"}
# in the default run one case per figure check (the first of each, as sorted); the
# others, which repeat a check on another case of the same kind, with --runslow
_FIRST: dict = {}
# the joint fits (7 and 12 s): their machinery is tests/test_joint_fit.py's, in the default run
# the cases whose short settings still take more than 5 s (the slow tier and the docs
# gallery run them): the joint fits, the neutral curve of Fig. 6 (8 s), the transverse
# spectra along the Fig. 11 family (5 s)
LONG_CASES = {"joint_fit.toml", "joint_fit_steady.toml", "fig6_neutral.toml",
              "transverse_fig11.toml", "transverse_fig11_mu05.toml",
              "fig11_heavy.toml", "fig11_heavy_mu05.toml"}  # (a 16 000-grain wave: 45 s)


class _Table(dict):
    """Columns of a CSV (numbers as float arrays) with row selection by a mask."""

    def __getitem__(self, key):
        if isinstance(key, str):
            return dict.__getitem__(self, key)
        return _Table({k: v[key] for k, v in self.items()})

    def __len__(self):
        return len(next(iter(self.values())))


def _csv(path):
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = _Table()
    for k in rows[0]:
        vals = [r[k] for r in rows]
        try:
            out[k] = np.array([float(v) for v in vals])
        except ValueError:
            out[k] = np.array(vals)
    return out


def _steady_figure(out):
    """h_stop from Eq. 24 and the Froude number of a 4x finer independent profile."""
    s = {k: v[0] for k, v in _csv(out / "summary.csv").items()}
    assert s["h_stop"] == pytest.approx(h_stop_quadrature(s["slope"]), rel=1e-10)
    fine = steady_profile(s["h"], s["slope"], n_elements=4 * default_elements(s["h"]))
    assert s["froude"] == pytest.approx(fine.froude, rel=1e-7)


def _stability_figure(out):
    """h_start against Eq. 22 evaluated here from f(1, delta); FEM fold = quadrature."""
    t = _csv(out / "stability.csv")
    f1 = laws.transition_f(1.0, t["slope"], Material())
    expect = np.where(f1 < 0, np.pi / (2 * np.sqrt(np.abs(f1))), np.inf)
    assert np.allclose(t["h_start"], expect, rtol=1e-12)
    assert np.max(_csv(out / "h_stop_check.csv")["rel_diff"]) < 1e-8


def _pairs(t, a, b, key):
    """Values of ``key`` of the variants ``a`` and ``b`` at the same (slope, depth)."""
    va, vb = t[t["variant"] == a], t[t["variant"] == b]
    assert len(va) == len(vb) > 0
    assert np.allclose(va["slope"], vb["slope"]) and np.allclose(va["h"], vb["h"])
    return va[key], vb[key]


def _mu0_figure(out):
    """Fr is proportional to 1/mu0 exactly (Eq. 27); z_stat does not depend on mu0."""
    t = _csv(out / "flow_rule.csv")
    fa, fb = _pairs(t, "mu0 = 2", "mu0 = 0.5", "froude")
    assert np.allclose(fb / fa, 4.0, rtol=1e-9)
    za, zb = _pairs(t, "mu0 = 2", "mu0 = 0.5", "static_layer")
    assert np.allclose(za, zb, rtol=1e-9) and np.all((za > 0) & (za < t["h"][: len(za)]))


def _ratio_figure(out):
    """Fig. 9: u = 0.1 gives a larger velocity ratio than u = 2.7 at every depth."""
    ra, rb = _pairs(_csv(out / "flow_rule.csv"), "u = 2.7", "u = 0.1", "velocity_ratio")
    assert np.all(rb > ra + 0.05) and np.all((ra > 0.25) & (rb < 0.62)), np.min(rb - ra)


def _calibration_figure(out):
    """The fit recovers the parameters the synthetic data were made from (3 sigma)."""
    t = _csv(out / "calibration.csv")
    truth = {"rho_star": 0.6, "A": 5.5, "delta0": 0.6, "mu0": 2.0, "u": 2.7}
    for p, v, e in zip(t["parameter"], t["value"], t["stderr"], strict=True):
        assert abs(v - truth[p]) < 3 * e, (p, v, e)


def _steady_fit_figure(out):
    """The h_stop residuals of a fit to the paper's stability targets, recomputed from the
    fitted material by the Eq. 24 quadrature, row by row: in the inverse depth,
    (1/h_stop - 1/target) target^2 / sigma (finite where the model's h_stop is not)."""
    import tomllib

    from pft_fem import h_stop as quadrature

    m = Material(**tomllib.loads((out / "fitted_material.toml").read_text())["material"])
    lines = (ROOT / "cases" / "paper" / "targets" / "stability.csv").read_text().splitlines()
    head = next(i for i, x in enumerate(lines) if not x.startswith("#"))
    cols = lines[head].split(",")
    res = _csv(out / "residuals.csv")
    seen = 0
    for f, line, r in zip(res["file"], res["line"], res["residual"], strict=True):
        if f != "stability.csv":
            continue
        row = dict(zip(cols, lines[int(line) - 1].split(","), strict=True))
        if row["h_start"] != "":  # lines with h_stop alone
            continue
        slope = np.tan(np.radians(float(row["angle_deg"])))
        obs = float(row["h_stop"])
        want = (1 / quadrature(slope, m) - 1 / obs) * obs**2 / float(row["sigma_h_stop"])
        assert r == pytest.approx(want, rel=1e-6, abs=1e-9), row
        seen += 1
    assert seen >= 3


def _wave_targets_figure(out):
    """Each wave target of the fit, recomputed from the fitted wave written out and the
    fitted material: h_bed / h_stop with h_stop from the first integral (Eqs. 20-25,
    not the wave solver), the whole mass over [wave_model] mass_window grains behind
    the front (trapezoids of the written h between its front and mass_window behind),
    the residual (model - measured) / sigma, and the same residual in residuals.csv.
    Returns the fitted wave's speed."""
    import tomllib

    from pft_fem import Scales
    from pft_fem.avalanche.frame import front_position
    from pft_fem.steady.thresholds import first_integral

    fitted = tomllib.loads((out / "fitted_material.toml").read_text())
    m, sc = Material(**fitted["material"]), Scales(**fitted["scales"])
    wm = tomllib.loads((out / "case.toml").read_text())["wave_model"]
    waves = _csv(out / "waves.csv")
    assert len(waves["target"]) >= 1
    with np.load(out / "fitted_wave_0.npz") as z:
        h_bed, speed, h, x = float(z["h_bed"]), float(z["speed"]), z["h"], z["x_col"]
    xf = front_position(x, h, h_bed, wm["threshold"])
    xs = np.linspace(xf - wm["mass_window"], xf, 200001)
    window = float(np.trapezoid(np.interp(xs, x, h), xs))
    for i, t in enumerate(waves["target"]):
        model = {"speed": speed,
                 "h_bed_over_h_stop": h_bed / first_integral(waves["slope"][i], m, sc).fold()[0],
                 "window_mass": window}.get(t)
        if model is not None:
            assert waves["model"][i] == pytest.approx(model, rel=1e-6), t
        assert waves["residual"][i] == pytest.approx(
            (waves["model"][i] - waves["measured"][i]) / waves["sigma"][i], rel=1e-9)
    res = _csv(out / "residuals.csv")
    res = res[res["kind"] == "wave"]
    assert np.allclose(np.sort(res["residual"]), np.sort(waves["residual"]), rtol=1e-9)
    return speed


def _joint_fit_figure(out):
    """The wave targets (:func:`_wave_targets_figure`), and the fitted wave's family in
    the slope."""
    speed = _wave_targets_figure(out)
    # the fitted wave in the slope keeps the excess mass of the fitted wave (its
    # trapezoidal integral from the npz), with the fitted wave itself among its points
    with np.load(out / "fitted_wave_0.npz") as z:
        e, x = z["h"] - z["h_bed"], z["x_col"]
        mass = float(np.sum(0.5 * (e[1:] + e[:-1]) * np.diff(x)))
    fam = _csv(out / "fitted_family_0.csv")
    assert len(fam["slope"]) >= 3 and np.all(np.diff(fam["slope"]) > 0)
    assert np.allclose(fam["excess_mass"], mass, rtol=1e-9)
    assert np.min(np.abs(fam["speed"] - speed)) < 1e-9


def _avalanche_figure(out):
    """Mass is conserved to round-off and the run reached its end time."""
    ts = _csv(out / "timeseries.csv")
    assert np.max(np.abs(ts["mass_drift"])) < 1e-12
    assert _csv(out / "summary.csv")["t"][0] == pytest.approx(ts["t"][-1])


def _avalanche3d_figure(out):
    """The mass balances its budget to round-off and the run reached its end time; a bump
    uniform across the slope (no half_width) stays uniform to round-off."""
    import tomllib

    s = {k: v[0] for k, v in _csv(out / "summary.csv").items()}
    assert s["max_relative_mass_error"] < 1e-12
    assert s["t"] == pytest.approx(_csv(out / "timeseries.csv")["t"][-1])
    resolved = tomllib.loads((out / "case.toml").read_text())
    with np.load(out / "maps.npz") as z:
        spread = float(np.max(np.ptp(z["h"], axis=2)))
    if resolved["width"].get("half_width") is None:
        assert spread < 1e-10
    else:
        assert spread > 0.1 and np.isfinite(s["half_width"])


def _sweep_mu0_figure(out):
    """Each point's flow-rule slope scales as 1/mu0 (Eq. 27)."""
    t = _csv(out / "sweep.csv")
    assert np.all(t["status"] == "ok")
    assert np.allclose(t["mu0 = 0.5.froude_slope"] / t["mu0 = 2.froude_slope"], 4.0, rtol=1e-9)


def _sweep_grid_figure(out):
    """Fr * mu0 is the same for every mu0 at fixed u (Eq. 27), r independent of mu0."""
    t = _csv(out / "sweep.csv")
    for u in np.unique(t["material.u"]):
        sel = t[t["material.u"] == u]
        assert np.allclose(sel["froude"] * sel["material.mu0"], sel["froude"][0]
                           * sel["material.mu0"][0], rtol=1e-9)
        assert np.allclose(sel["velocity_ratio"], sel["velocity_ratio"][0], rtol=1e-9)


def _sweep_avalanche_figure(out):
    """Every point ran to its end time (its time.t_end axis, else 2) and its wave
    stands above the bed; the front speed is measured when the run covers its window."""
    t = _csv(out / "sweep.csv")
    assert np.all(t["status"] == "ok")
    end = t["time.t_end"] if "time.t_end" in t else 2.0
    bed = np.array([h_stop_quadrature(s) for s in t["avalanche.slope"]])  # the bed: h_stop
    assert np.allclose(t["t"], end) and np.all(t["h_max"] > bed)
    if "wave.window" in t and "front_speed" in t:
        assert np.all(np.isfinite(t["front_speed"]))


def _speed_vs_mass_figure(out):
    """As every avalanche sweep; each point's mass at the start and its most moving
    bodies are those of its own time series (first row, largest count), and the mass at
    the start is what moves of the Gaussian bump: at most its integral, height x half
    width x sqrt(pi) (the slow flanks behind the tail are not counted), and more than
    half of it."""
    import csv
    import math

    _sweep_avalanche_figure(out)
    t = _csv(out / "sweep.csv")
    with open(out / "sweep.csv", newline="") as fh:
        hashes = [r["hash"] for r in csv.DictReader(fh)]
    for i, h in enumerate(hashes):
        ts = _csv(out / "points" / h / "timeseries.csv")
        assert t["excess_mass_initial"][i] == pytest.approx(ts["excess_mass"][0], rel=1e-9)
        assert t["pieces_max"][i] == np.max(ts["pieces"]) >= 1
        whole = t["bump.height"][i] * t["bump.width"][i] * math.sqrt(math.pi)
        assert 0.5 * whole < t["excess_mass_initial"][i] <= whole


def _fate_map_figure(out):
    """Each point's fate is what the trend of its own excess mass says (recomputed here
    from the point's time series over the last window), and the map is drawn."""
    import csv

    t = _csv(out / "sweep.csv")
    assert np.all(t["status"] == "ok") and (out / "map.png").exists()
    with open(out / "sweep.csv", newline="") as fh:
        hashes = [r["hash"] for r in csv.DictReader(fh)]  # as text (a hash may be digits)
    for i, h in enumerate(hashes):
        ts = _csv(out / "points" / h / "timeseries.csv")
        sel = ts["t"] >= ts["t"][-1] - t["wave.window"][i]
        m = ts["excess_mass"][sel]
        fate = t["fate"][i]
        steps = np.abs(np.diff(m))
        jumped = steps.max() > 0.05 * np.mean(m) and steps.max() > 4 * np.median(steps)
        assert (fate == "undecided") == (fate != "whole layer flows" and jumped), fate
        if fate in ("decays", "steady", "grows"):
            rate = np.polyfit(ts["t"][sel], m, 1)[0] / np.mean(m) * t["wave.window"][i]
            tol = 0.02  # [wave] tolerance of the base case (solitary_32deg_open.toml)
            want = "decays" if rate < -tol else "grows" if rate > tol else "steady"
            assert fate == want, (i, rate)
        elif fate != "undecided":
            assert fate == "whole layer flows", fate  # nothing arrests at these settings


def _travelling_wave_figure(out):
    """The discrete mass balance of a travelling wave: what enters ahead (c h_bed)
    leaves behind (J - c h is the same at both ends)."""
    s = {k: v[0] for k, v in _csv(out / "summary.csv").items()}
    assert s["inflow"] == pytest.approx(s["speed"] * s["h_bed"], rel=1e-9)
    assert s["outflow"] == pytest.approx(s["inflow"], rel=1e-9)
    fam = _csv(out / "family.csv")  # and at every point of the family
    assert len(fam["speed"]) >= 2
    assert np.allclose(fam["inflow"], fam["speed"] * fam["h_bed"], rtol=1e-9)
    assert np.allclose(fam["outflow"], fam["inflow"], rtol=1e-9)
    # the mass mode: its rate is -c dh_bed/dM, and it is stable where that is negative
    for t in (s, fam):
        assert np.allclose(t["mass_mode_rate"], -t["speed"] * t["dh_bed_dM"], rtol=1e-12)
        assert np.array_equal(np.atleast_1d(t["mass_mode_stable"]) == "True",
                              np.atleast_1d(t["mass_mode_rate"]) < 0)
    if "transverse_growth_rate_2d" in fam:  # [continuation] transverse_every = 1
        assert np.all(np.isfinite(fam["transverse_growth_rate_2d"]))
        assert np.all(np.isfinite(fam["bending_perturbation_theory"]))
        assert (out / "transverse_family.png").stat().st_size > 0


def _transverse_figure(out):
    """The bending branch starts at the translation mode (0 at k = 0) and follows the
    law -D_b k^2 of first-order perturbation theory (the null vectors) at small k."""
    s = _csv(out / "summary.csv")
    assert s["k"][0] == 0 and abs(s["bending_rate"][0]) < 1e-7
    assert s["bending_rate"][1] == pytest.approx(s["bending_law"][1], rel=0.1)
    assert np.all(s["bending_law"][1:] < 0)  # and the front straightens (D_b > 0)


def _dispersion_figure(out):
    """Long waves travel at the kinematic speed dJ/dh of the steady flow rule."""
    s = {k: v[0] for k, v in _csv(out / "summary.csv").items()}
    assert s["long_wave_speed_k_min"] == pytest.approx(s["kinematic_speed_dJdh"], rel=1e-3)


def _dispersion_depths_figure(out):
    """Close above h_stop (the long-wave limit needs k far below the case's k_min there):
    at the neutral depth the case reports, the growth rate maximized over k (the other
    criterion than the long-wave one used to find it) changes sign; the case's own
    depth, below it, is unstable, and every depth of the scan above it is stable."""
    from pft_fem.dispersion import max_growth

    s = {k: v[0] for k, v in _csv(out / "summary.csv").items()}
    hc, hs = s["h_neutral"], s["h_stop"]
    assert hs < s["h"] < hc < 1.01 * hs and s["unstable"] == "True"
    m = Material(mu0=s["mu0"], u=s["u"])
    assert max_growth(hc - 0.05 * (hc - hs), s["slope"], m)[0] > 0
    assert max_growth(hc + 0.05 * (hc - hs), s["slope"], m)[0] < 0
    scan = _csv(out / "depth_scan.csv")
    above = scan["h"] > hc
    assert np.any(above) and np.all(scan["stable"][above] == "True")
    assert np.all(scan["max_growth_rate"][above] < 0)


def _neutral_figure(out):
    """Fig. 6 and, at each neutral depth, the growth rate maximized over k (the other
    criterion than the long-wave one used to find it) vanishes."""
    from pft_fem.dispersion import max_growth

    _stability_figure(out)
    t = _csv(out / "neutral.csv")
    assert len(t["slope"]) >= 2
    for s, mu0, u, hc, hs in zip(t["slope"], t["mu0"], t["u"], t["h_neutral"], t["h_stop"],
                                 strict=True):
        assert hs < hc < 1.2 * hs
        m = Material(mu0=mu0, u=u)
        assert max_growth(hc - 0.05 * (hc - hs), s, m)[0] > 0
        assert max_growth(hc + 0.05 * (hc - hs), s, m)[0] < 0


def _surface_wave_figure(out):
    """A seeded surface wave on uniform flow in the unstable band grows at the rate of
    the dispersion relation (t = 10..30, after the start's transient), and the layer
    is not reported arrested."""
    from pft_fem import dispersion, h_stop

    _avalanche_figure(out)
    s = _csv(out / "summary.csv")
    assert s["fate"][0] == "whole layer flows" and s["t"][0] == pytest.approx(30.0)
    ts = _csv(out / "timeseries.csv")
    sel = (ts["t"] >= 10) & (ts["t"] <= 30)
    amp = (ts["h_max"] - ts["h_min"]) / 2
    rate = np.polyfit(ts["t"][sel], np.log(amp[sel]), 1)[0]
    m = Material(mu0=0.5)
    d = dispersion(1.01 * h_stop(0.8, m), 0.8, m, k=np.array([2 * np.pi / 46.54]))
    assert rate == pytest.approx(d.growth_rate[0], rel=0.1)


FIGURES = {
    "fig6_neutral.toml": _neutral_figure, "surface_waves.toml": _surface_wave_figure,
    "dispersion_32deg_depths.toml": _dispersion_depths_figure,
    "fate_map.toml": _fate_map_figure, "joint_fit.toml": _joint_fit_figure,
    "joint_fit_total_mass.toml": _wave_targets_figure,
    "joint_fit_scales.toml": _wave_targets_figure,
    "joint_fit_two_exponent.toml": _wave_targets_figure,
    "joint_fit_steady.toml": _steady_fit_figure,
    "travelling_wave": _travelling_wave_figure, "dispersion": _dispersion_figure,
    "transverse": _transverse_figure,
    "steady": _steady_figure, "stability": _stability_figure, "avalanche": _avalanche_figure,
    "avalanche3d": _avalanche3d_figure,
    "calibrate": _calibration_figure, "fig7_flow_rule.toml": _mu0_figure,
    "fig8_profiles.toml": _mu0_figure, "fig9_velocity_ratio.toml": _ratio_figure,
    "fig7_slopes.toml": _sweep_mu0_figure, "material_grid.toml": _sweep_grid_figure,
    "solitary_neighbours.toml": _sweep_avalanche_figure,
    "fig11_width_vs_angle.toml": _sweep_avalanche_figure,
    "fig11_open.toml": _sweep_avalanche_figure,
    "speed_vs_mass.toml": _speed_vs_mass_figure,
}


def _case_params():
    out = []
    for case in CASES:
        kind = _kind(case)
        check = FIGURES.get(case.name) or (FIGURES.get(kind) if kind else None)
        long = case.name in LONG_CASES  # (not the first of its check: another one is)
        repeat = not long and check is not None and _FIRST.setdefault(check, case) != case
        slow = repeat or long
        out.append(pytest.param(case, marks=pytest.mark.slow) if slow else case)
    return out


@pytest.mark.parametrize("case", _case_params(),
                         ids=lambda p: str(p.relative_to(ROOT / "cases")))
def test_every_case_runs(case, tmp_path, capsys):
    if _kind(case) is None:
        pytest.skip("not a case file (no kind): the figure manifest, the short settings")
    if case.name in SAME_AS:
        pytest.skip(f"the same run as {SAME_AS[case.name]} (it includes it and sets one key)")
    args = ["run", str(case), "--out", str(tmp_path), "-q"]
    for s in short_args(case):
        args += ["--set", s]
    if _kind(case) == "sweep":
        args += ["--workers", "1"]  # (as the gallery runs them: how, not what, is computed)
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "outputs in" in out
    pngs = list(tmp_path.glob("*.png"))
    csvs = list(tmp_path.glob("*.csv"))
    assert pngs and csvs
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    check = FIGURES.get(case.name) or FIGURES[_kind(case)]
    check(tmp_path)  # a computed figure of the case, against an independent value


def _write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ('kind = "steady"\n[steady]\nslope = 0.633\nh_over_hstop = 2\n',
     ["unknown key 'h_over_hstop'", "did you mean 'h_over_h_stop'", "valid keys"]),
    ('kind = "steady"\n[steady]\nslope = "steep"\nh = 10\n',
     ["[steady] slope must be a real number in (0, inf), got 'steep'"]),
    ('kind = "steady"\n[steady]\nslope = 0.633\nh = 10\ndegree = 3\n',
     ["degree = 3 is out of range", "[1, 2]"]),
    ('kind = "steady"\n[material]\nrho_star = 1.5\n[steady]\nslope = 0.633\nh = 10\n',
     ["rho_star = 1.5 is out of range", "(0, 1)"]),
    ('kind = "stedy"\n', ["kind = 'stedy' is not valid", "did you mean 'steady'"]),
    ('kind = "steady"\n[steady]\nslope = 0.633\nh = 3.0\n',
     ["below h_stop = 5.78171", "h = 3"]),
    ('kind = "steady"\n[steady]\nslope = 0.633\nangle_deg = 30\nh = 10\n', ["only one of"]),
    ('kind = "steady"\n[steady]\nh = 10\n', ["needs one of slope, angle_deg"]),
    ('kind = "stability"\n[stability]\nangles_deg = {start = 31, stop = 40, nun = 4}\n',
     ["unknown key 'nun'", "did you mean 'num'"]),
    ('kind = "stability"\n[stability]\nangles_deg = [31, 35]\ndata = "missing.csv"\n',
     ["file not found", "missing.csv"]),
    ('kind = "steady"\ninclude = "nothere.toml"\n', ["included file not found"]),
    ('kind = "steady"\n[steady\n', ["not valid TOML"]),
    ('kind = "flow_rule"\n[flow_rule]\nslopes = [0.7]\nh_over_h_stop = [0.5, 2]\n',
     ["h_over_h_stop values must be above 1 (got 0.5)"]),
    ('kind = "flow_rule"\n[flow_rule]\nslopes = [0.7]\nh_over_h_stop = [2]\n'
     'variants = [{ mu = 0.5 }]\n', ["unknown key 'mu'", "did you mean 'mu0'"]),
]


@pytest.mark.parametrize("text,fragments", BAD)
def test_bad_input_clear_error(text, fragments, tmp_path, capsys):
    p = _write(tmp_path, text)
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count("\n") == 1  # one message
    for f in fragments:
        assert f in err, err


def test_missing_case_file(capsys, tmp_path):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "case file not found" in capsys.readouterr().err


def test_override_is_validated(capsys):
    case = ROOT / "cases" / "steady_32deg.toml"
    assert main(["run", str(case), "--set", "steady.brnch=weak", "-q"]) == 2
    assert "did you mean 'branch'" in capsys.readouterr().err


def test_module_entry_point_and_script(tmp_path):
    case = ROOT / "cases" / "steady_32deg.toml"
    r = subprocess.run([sys.executable, "-m", "pft_fem", "run", str(case), "--out",
                        str(tmp_path), "-q", "--set", "steady.h_over_h_stop=1.5"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "h/h_stop = 1.5" in r.stdout
    r = subprocess.run([sys.executable, "-m", "pft_fem", "run", str(case), "--set",
                        "steady.h_over_h_stop=0.5"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2
    assert "h_over_h_stop = 0.5 is out of range" in r.stderr


def test_keys_lists_every_kind(capsys):
    assert main(["keys"]) == 0
    out = capsys.readouterr().out
    for kind in ("steady", "stability", "flow_rule", "avalanche", "calibrate", "sweep"):
        assert f'kind = "{kind}"' in out
    assert "newton_tol" in out and "stop_when_stationary" in out
