"""Settings accepted and ignored, round two: a key that cannot act on the run it is in
is an error naming it and why (inherited from an include, or made inert only by the
overrides, a warning) in every kind; the keys that act are not refused; a table given
to a section by --set merges into it; two flow-rule variants of one label, a resume to
an end time before the one reached and a --no-run check of outputs of another case are
refused."""

import csv
import json
import shutil
from pathlib import Path

import pytest

from pft_fem.app.runner import load_case
from pft_fem.app.schema import CaseError
from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
SMALL = CASES / "solitary_small.toml"
OPEN = CASES / "solitary_32deg_open.toml"
GRADED = CASES / "solitary_graded_mesh.toml"
FIG6 = CASES / "fig6_stability.toml"
FIG9 = CASES / "fig9_velocity_ratio.toml"
FIG11 = CASES / "travelling_wave_fig11.toml"
TW = CASES / "travelling_wave_32deg.toml"
FIT6 = CASES / "calibration" / "fig6_fit.toml"
FIT7 = CASES / "calibration" / "fig7_fit.toml"
DISP = CASES / "dispersion_32deg.toml"
DEPTHS = CASES / "paper" / "dispersion_32deg_depths.toml"
FIG6N = CASES / "fig6_neutral.toml"
FIG8 = CASES / "fig8_profiles.toml"
WAVE = CASES / "waves" / "travelling_wave_32deg_M130.npz"
S = ["time.t_end=0.5", "output.plots=false"]

# (what, case file, overrides, the message's fragments)
INERT = [
    ("front grading with uniform columns", SMALL, [*S, "avalanche.dx_front=0.1"],
     ["[avalanche] dx_front has no effect on an avalanche case", "x_grading = 'uniform'"]),
    ("front grading's growth with uniform columns", SMALL, ["avalanche.growth=1.2"],
     ["[avalanche] growth has no effect"]),
    ("frame gain in the lab", SMALL, [*S, "frame.gain=3"],
     ["[frame] gain has no effect", "mode = 'lab'"]),
    ("frame speed in the lab", SMALL, ["frame.speed=1.0"],
     ["[frame] speed has no effect", "the lab frame does not move"]),
    ("frame window of a fixed frame", SMALL, ['frame.mode="fixed"', "frame.speed=0.5",
                                              "frame.window=3"],
     ["[frame] window has no effect", "fixed (mode = 'fixed')"]),
    ("frame target of a fixed frame, uniform columns", SMALL,
     ['frame.mode="fixed"', "frame.target=0.5"], ["[frame] target has no effect"]),
    ("rtol with fixed steps", SMALL, [*S, "time.adaptive=false", "time.rtol=1e-6"],
     ["[time] rtol has no effect", "adaptive = false"]),
    ("dt_max with fixed steps", SMALL, ["time.adaptive=false", "time.dt_max=1.0"],
     ["[time] dt_max has no effect"]),
    ("error_norm with fixed steps", SMALL, ["time.adaptive=false", 'time.error_norm="max"'],
     ["[time] error_norm has no effect"]),
    ("max_undershoot on a periodic domain", SMALL, [*S, "time.max_undershoot=0.001"],
     ["[time] max_undershoot has no effect", "periodic"]),
    ("front_cfl on an open domain", OPEN, ["time.front_cfl=1.0"],
     ["[time] front_cfl has no effect", "'open'"]),
    ("newton_start on an open domain", OPEN, ['time.newton_start="travelling"'],
     ["[time] newton_start has no effect"]),
    ("grading with a mesh file", GRADED, [*S, "avalanche.grading=2"],
     ["[avalanche] grading has no effect", "graded_tri_200x30.vtu"]),
    ("Nz with a mesh file", GRADED, ["avalanche.Nz=8"], ["[avalanche] Nz has no effect"]),
    ("cells with a mesh file", GRADED, ['avalanche.cells="quad"'],
     ["[avalanche] cells has no effect"]),
    ("x_grading with a mesh file", GRADED, ['avalanche.x_grading="front"'],
     ["[avalanche] x_grading has no effect"]),
    ("bump width without a bump", SMALL, ["bump.height=0", "bump.width=3"],
     ["[bump] width has no effect", "height = 0"]),
    ("scan_num_k without a depth scan", DISP, ["dispersion.scan_num_k=5"],
     ["[dispersion] scan_num_k has no effect", "scan_h_over_h_stop"]),
    ("n_elements without a FEM fold", FIG6, ["stability.angles_deg=[33,35]",
                                             "stability.check_continuation=0",
                                             "stability.n_elements=50"],
     ["[stability] n_elements has no effect", "method = 'quadrature'"]),
    ("neutral_points without the neutral curve", FIG6, ["stability.neutral_points=7"],
     ["[stability] neutral_points has no effect", "neutral_curve = false"]),
    ("neutral_mu0 without the neutral curve", FIG6, ["stability.neutral_mu0=[0.5]"],
     ["[stability] neutral_mu0 has no effect"]),
    ("neutral_criterion without the neutral curve", FIG6, ['stability.neutral_criterion="all_k"'],
     ["[stability] neutral_criterion has no effect"]),
    ("the fold checked against itself", FIG6, ['stability.method="continuation"',
                                               "stability.check_continuation=2"],
     ["[stability] check_continuation has no effect", "compared with itself"]),
    ("profile depths without a profile slope", FIG9, ["flow_rule.profiles_h_over_h_stop=[1.5]"],
     ["[flow_rule] profiles_h_over_h_stop has no effect", "profiles_slope"]),
    ("continuation steps with values", FIG11, ["continuation.steps=5"],
     ["[continuation] steps has no effect", "values"]),
    ("continuation ds with values", FIG11, ["continuation.ds=0.1"], ["[continuation] ds has"]),
    ("continuation max with values", FIG11, ["continuation.max=1.0"], ["[continuation] max has"]),
    ("travelling wave frame gain of a fixed frame", TW, ['frame.mode="fixed"', "frame.gain=1"],
     ["[frame] gain has no effect on a travelling_wave case"]),
    ("travelling wave front_cfl", TW, ["time.front_cfl=1.0"], ["[time] front_cfl has no effect"]),
    ("f_scale with the linear loss", FIT6, ["calibrate.f_scale=2.0"],
     ["[calibrate] f_scale has no effect", "loss = 'linear'"]),
    ("pareto_max_nfev without pareto_weights", FIT6, ["calibrate.pareto_max_nfev=3"],
     ["[calibrate] pareto_max_nfev has no effect", "pareto_weights"]),
    ("wave_model without a wave table", FIT6, ["wave_model.Nz=3"],
     ["[wave_model] Nz has no effect", "holds none"]),
    ("wave_model start file without a wave table", FIT6,
     [f'wave_model.start_file="{WAVE}"'], ["[wave_model] start_file has no effect"]),
    ("bounds of a parameter that is not free", FIT6, ["calibrate.bounds.u=[0.1, 5.0]"],
     ["[calibrate.bounds] u has no effect", "u is not a free parameter"]),
    ("bounds given whole, one not free", FIT6,
     ['calibrate.bounds={A = [0.5, 50.0], mu0 = [0.1, 5.0]}'],
     ["[calibrate.bounds] mu0 has no effect"]),
]


@pytest.mark.parametrize("what, path, sets, fragments", INERT, ids=[c[0] for c in INERT])
def test_a_key_that_cannot_act_is_refused_naming_it(tmp_path, capsys, what, path, sets,
                                                    fragments):
    with pytest.raises(CaseError) as e:
        load_case(path, sets)
    for f in fragments:
        assert f in str(e.value), str(e.value)
    args = [x for s in sets for x in ("--set", s)]
    rc = main(["run", str(path), "--out", str(tmp_path / "o"), "-q", *args])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and fragments[0] in err, err
    assert not (tmp_path / "o").exists()


# (what, case file, overrides): keys that act, on the same cases
ACTS = [
    ("front grading with x_grading = front", SMALL, ['avalanche.x_grading="front"',
                                                     "avalanche.dx_front=0.25"]),
    ("target places the front grading of a lab frame", SMALL,
     ['avalanche.x_grading="front"', "frame.target=0.5"]),
    ("every frame key of a frame that follows the front", SMALL,
     ['frame.mode="front"', "frame.speed=0.5", "frame.target=0.6", "frame.gain=0.1",
      "frame.window=5", "frame.threshold=0.2"]),
    ("speed of a fixed frame", SMALL, ['frame.mode="fixed"', "frame.speed=0.5"]),
    ("the error control of adaptive steps", SMALL, ["time.rtol=1e-3", "time.atol=1e-3",
                                                    "time.dt_max=1.0", 'time.error_norm="max"']),
    ("dt_min with fixed steps (the cut of a failed step)", SMALL,
     ["time.adaptive=false", "time.dt_min=1e-3"]),
    ("a fixed step above the default dt_max", SMALL, ["time.adaptive=false", "time.dt=8.0"]),
    ("the translation keys on a periodic domain", SMALL,
     ["time.front_cfl=1.0", "time.translate_lu=false", 'time.newton_start="extrapolation"']),
    ("max_undershoot on an open domain", OPEN, ["time.max_undershoot=0.2"]),
    ("L and degree with a mesh file", GRADED, ["avalanche.L=50", "avalanche.degree=2"]),
    ("scan_num_k with the depth scan", DEPTHS, ["dispersion.scan_num_k=5"]),
    ("n_elements with the FEM fold check", FIG6, ["stability.n_elements=50"]),
    ("n_elements of method = continuation", FIG6, ['stability.method="continuation"',
                                                   "stability.check_continuation=0",
                                                   "stability.n_elements=50"]),
    ("the neutral curve's keys with it", FIG6N, ["stability.neutral_points=3",
                                                 'stability.neutral_criterion="all_k"']),
    ("profile depths with a profile slope", FIG8, ["flow_rule.profiles_h_over_h_stop=[1.5]"]),
    ("arclength keys without values", FIG11, ["continuation.values=[]", "continuation.steps=3",
                                              "continuation.ds=0.1", "continuation.max=1.0"]),
    ("f_scale with a robust loss", FIT7, ["calibrate.f_scale=2.0"]),
    ("bounds of a free parameter", FIT6, ["calibrate.bounds.A=[1.0, 40.0]"]),
]


@pytest.mark.parametrize("what, path, sets", ACTS, ids=[c[0] for c in ACTS])
def test_a_key_that_acts_is_not_refused(what, path, sets):
    case = load_case(path, sets)
    assert not [w for w in case.warnings if "set by the case file" in w], case.warnings


def test_a_fixed_step_is_its_own_largest_step():
    from pft_fem.app.builder import stepper_options

    opts = stepper_options(load_case(SMALL, ["time.adaptive=false", "time.dt=8.0"]))
    assert (opts.dt, opts.dt_max) == (8.0, 8.0)  # the stepper never caps it (dt_max 5)
    assert stepper_options(load_case(SMALL)).dt_max == 5.0


def test_an_include_or_an_override_makes_a_warning_not_an_error(tmp_path):
    (tmp_path / "base.toml").write_text(
        'kind = "avalanche"\n[avalanche]\nslope = 0.633\nL = 60.0\nNx = 120\nNz = 12\n'
        'dx_front = 0.25\n[frame]\ngain = 0.2\n')
    (tmp_path / "c.toml").write_text('kind = "avalanche"\ninclude = ["base.toml"]\n')
    case = load_case(tmp_path / "c.toml")
    text = " | ".join(case.warnings)
    assert "[avalanche] dx_front, set by an included file, has no effect" in text, text
    assert "[frame] gain, set by an included file, has no effect" in text, text
    # the case file's own keys, made inert only by an override: a warning naming them
    case = load_case(SMALL, ["bump.height=0"])
    assert case.warnings == ["[bump] center, [bump] width, set by the case file, have no "
                             "effect on this avalanche case with --set bump.height=0: "
                             "[bump] height = 0: there is no bump"]
    (tmp_path / "d.toml").write_text(SMALL.read_text() + "[frame]\ngain = 0.2\nmode = 'front'\n")
    case = load_case(tmp_path / "d.toml", ['frame.mode="lab"'])
    assert ["[frame] gain, set by the case file, has no effect on this avalanche case with "
            "--set frame.mode=\"lab\"" in w for w in case.warnings] == [True]
    with pytest.raises(CaseError, match=r"\[frame\] gain has no effect"):  # the file's own
        load_case(tmp_path / "d.toml", ['frame.mode="lab"', "frame.gain=0.3"])


def test_the_bounds_an_include_gives_a_parameter_not_free_are_dropped(tmp_path):
    shutil.copy(CASES / "calibration" / "synthetic_stability.csv", tmp_path)
    (tmp_path / "bounds.toml").write_text("[calibrate.bounds]\nA = [0.5, 50.0]\n"
                                          "u = [0.1, 10.0]\n")
    (tmp_path / "c.toml").write_text(
        'kind = "calibrate"\ninclude = ["bounds.toml"]\n[calibrate]\nfree = ["A"]\n'
        '[[calibrate.data]]\nfile = "synthetic_stability.csv"\nkind = "stability"\n')
    case = load_case(tmp_path / "c.toml")
    assert any("[calibrate.bounds] u, set by an included file" in w for w in case.warnings)
    assert case.section("calibrate")["bounds"] == {"A": [0.5, 50.0]}
    (tmp_path / "d.toml").write_text((tmp_path / "c.toml").read_text().replace(
        "[calibrate]\n", "[calibrate]\nbounds = { tau = [0.1, 5.0] }\n"))
    with pytest.raises(CaseError, match=r"\[calibrate.bounds\] tau has no effect"):
        load_case(tmp_path / "d.toml")  # its own entry; the include's u is a warning


def test_case_toml_of_a_run_with_inherited_inert_keys_runs_again(tmp_path):
    (tmp_path / "base.toml").write_text(SMALL.read_text().replace(
        "[bump]", "[frame]\ngain = 0.2\n\n[bump]").replace('kind = "avalanche"\n', ""))
    (tmp_path / "c.toml").write_text('kind = "avalanche"\ninclude = ["base.toml"]\n')
    out = tmp_path / "o"
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "-q",
                 *[x for s in S for x in ("--set", s)]]) == 0
    assert "# gain: not used (given 0.2): only a frame that follows" in (
        out / "case.toml").read_text()
    again = load_case(out / "case.toml")
    assert not again.warnings and again.section("frame")["gain"] == 0.05


# -- F12: two flow-rule variants of one label --------------------------------------------

@pytest.mark.parametrize("variants, message", [
    ('[{label="a", u=2.7}, {label="a", u=0.1}]', "variants[0] and variants[1] have the "
                                                  "same label 'a'"),
    ("[{u=2.7}, {mu0=0.5}, {u=2.7}]", "variants[0] and variants[2] have the same label "
                                      "'u=2.7'"),
    ('[{}, {label="base"}]', "same label 'base'"),
    ("[{label=3, u=2.7}]", "label must be a string"),
])
def test_flow_rule_variants_need_labels_of_their_own(tmp_path, capsys, variants, message):
    with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_case(FIG9, [f"flow_rule.variants={variants}"])
    rc = main(["run", str(FIG9), "--out", str(tmp_path / "o"), "-q", "--set",
               f"flow_rule.variants={variants}"])
    assert rc == 2 and message in capsys.readouterr().err


# -- F15: a table given to a section merges into it ---------------------------------------

def test_a_table_given_to_a_section_merges_into_it(tmp_path):
    (tmp_path / "inc.toml").write_text("[fluid_law]\nkind = 'soft'\nalpha = 2.0\n")
    (tmp_path / "c.toml").write_text(
        'kind = "steady"\ninclude = ["inc.toml"]\n[material]\nA = 6.0\nmu0 = 0.5\n'
        "[steady]\nslope = 0.633\nh = 12.0\n")
    case = load_case(tmp_path / "c.toml", ["material={u=3.0}"])
    m = case.section("material")
    assert (m["A"], m["mu0"], m["u"]) == (6.0, 0.5, 3.0)  # as --set material.u=3.0
    assert case.resolved() == load_case(tmp_path / "c.toml", ["material.u=3.0"]).resolved()
    # the keys a section's table sets are the override's (not the include's)
    case = load_case(tmp_path / "c.toml", ["fluid_law={alpha=2.5}"])
    assert "fluid_law.alpha" not in case.inherited and "fluid_law.kind" in case.inherited
    assert case.section("fluid_law")["alpha"] == 2.5
    with pytest.raises(CaseError, match=r"an empty table sets no key of \[material\]"):
        load_case(tmp_path / "c.toml", ["material={}"])
    # a table given to a key is its value
    case = load_case(FIT6, ["calibrate.bounds={A = [1.0, 30.0]}"])
    assert case.section("calibrate")["bounds"] == {"A": [1.0, 30.0]}


# -- F8: a resume to an end time before the one reached -----------------------------------

def test_a_resume_to_an_earlier_end_time_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    quick = ["--set", "output.plots=false", "--set", "output.interval=1", "--set",
             "avalanche.L=30", "--set", "avalanche.Nx=60", "--set", "avalanche.Nz=6",
             "--set", "bump.center=8", "--set", "bump.width=4"]
    assert main(["run", str(SMALL), "--out", str(out), "-q", *quick,
                 "--set", "time.t_end=3"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    rc = main(["run", str(SMALL), "--out", str(out), "-q", "--resume", *quick,
               "--set", "time.t_end=2"])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "has reached t = 3" in err and "[time] t_end = 2 is earlier" in err, err
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert after == before  # the folder untouched: record, case.toml, outputs
    assert main(["run", str(SMALL), "--out", str(out), "-q", "--resume", *quick,
                 "--set", "time.t_end=3"]) == 0  # the same end: nothing to do, accepted


def test_a_resumed_family_cannot_be_shorter_than_its_points(tmp_path):
    from pft_fem.app.kinds import travelling_wave

    case = load_case(TW)  # arclength continuation in the excess mass, 24 steps, min 1
    out = tmp_path / "o"
    out.mkdir()
    with open(out / "family.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["excess_mass", "speed"])
        w.writerows([[100.0 - 5 * i, 1.0] for i in range(6)])
    travelling_wave.check_resume(case, out)  # 6 points, 24 steps: goes on
    with pytest.raises(CaseError, match="has 6 points; .continuation. steps = 4 is fewer"):
        travelling_wave.check_resume(load_case(TW, ["continuation.steps=4"]), out)
    with pytest.raises(CaseError, match="excess_mass = 80, outside"):
        travelling_wave.check_resume(load_case(TW, ["continuation.min=85"]), out)
    # the last point may lie past min: it is the one that left the bounds
    travelling_wave.check_resume(load_case(TW, ["continuation.min=77"]), out)


# -- F9: --no-run judges only outputs of the case file as it is ----------------------------

def _figure(tmp_path):
    """A manifest of one quick stability figure, a registry of one value read from it."""
    (tmp_path / "st.toml").write_text('kind = "stability"\n[stability]\nslopes = [0.633]\n')
    (tmp_path / "manifest.toml").write_text('[[figure]]\nid = "st"\ntitle = "h_stop"\n'
                                            'case = "st.toml"\n')
    (tmp_path / "findings.toml").write_text(
        '[[result]]\nid = "hs"\ntopic = "steady"\ntitle = "h_stop"\nvalue = 1.0\n'
        'tolerance = 1e-9\nfigure = "st"\n'
        'read = { file = "stability.csv", column = "h_stop", index = 0 }\n')
    return ["reproduce", "--check", "--manifest", str(tmp_path / "manifest.toml"),
            "--registry", str(tmp_path / "findings.toml"), "--out", str(tmp_path / "out"), "-q"]


def test_a_no_run_check_refuses_outputs_of_another_case(tmp_path, capsys):
    argv = _figure(tmp_path)
    assert main(argv[:2] + ["--record"] + argv[2:]) == 0  # runs, records the value
    assert main(argv + ["--no-run"]) == 0
    assert "all 1 finding(s) within their tolerance" in capsys.readouterr().out
    case = tmp_path / "st.toml"
    case.write_text(case.read_text() + "[material]\nA = 6.0\n")  # the case file changed
    assert main(argv + ["--no-run"]) == 1
    err = capsys.readouterr().err
    assert "are of another case: material.A is 6.0" in err and "5.5 in the run" in err, err
    with open(tmp_path / "out" / "findings_check.csv") as fh:
        row = next(csv.DictReader(fh))
    assert row["status"] == "FAILED" and row["measured"] == ""
    assert main(argv) == 1  # run again: the new case's value, off the registry's
    assert "measured" in capsys.readouterr().err


def test_a_no_run_check_refuses_an_unfinished_run_and_notes_an_unrecorded_folder(tmp_path,
                                                                                capsys):
    argv = _figure(tmp_path)
    assert main(argv[:2] + ["--record"] + argv[2:]) == 0
    rec = tmp_path / "out" / "st" / ".pft_run.json"
    data = json.loads(rec.read_text())
    rec.write_text(json.dumps({**data, "status": "unfinished"}))
    assert main(argv + ["--no-run"]) == 1
    assert "did not finish" in capsys.readouterr().err
    rec.unlink()  # outputs pft did not record: read, said to be unverified
    assert main(argv + ["--no-run"]) == 0
    assert "not verified" in capsys.readouterr().out


@pytest.mark.slow  # 6 s
def test_a_sweep_point_tells_its_keys_apart_as_an_override_would(tmp_path, capsys):
    """An axis value that makes a key of the base file inert: a warning in the point's
    run.log (as --set would); an axis of a key that cannot act: the sweep refused."""
    (tmp_path / "s.toml").write_text(
        f'kind = "sweep"\n[sweep]\nbase = "{SMALL}"\nmode = "list"\n[sweep.axes]\n'
        '"bump.height" = [0.0, 5.0]\n"time.t_end" = [0.5, 0.5]\n'
        '"output.plots" = [false, false]\n')
    out = tmp_path / "o"
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "-q", "--workers",
                 "1"]) == 0
    logs = [p.read_text() for p in sorted((out / "points").glob("*/run.log"))]
    assert sum("[bump] center, [bump] width, set by the case file, have no effect on this "
               "avalanche case with the sweep point's axis values" in t for t in logs) == 1
    (tmp_path / "g.toml").write_text(
        f'kind = "sweep"\n[sweep]\nbase = "{SMALL}"\nmode = "list"\n[sweep.axes]\n'
        '"frame.gain" = [0.1, 0.2]\n')
    rc = main(["run", str(tmp_path / "g.toml"), "--out", str(tmp_path / "g"), "-q"])
    assert rc == 2 and "[frame] gain has no effect" in capsys.readouterr().err
