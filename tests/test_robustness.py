"""Nothing lost, nothing silently wrong, round two: an ``--overwrite`` that removes only
the files of the run that made the folder, a resume that removes only the run's own
files, temporaries cleaned only in the run's own folder, no run into a file-system root
or the home folder."""

import os
from pathlib import Path

import pytest
from clihelp import QUICK

from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
SMALL = str(CASES / "solitary_small.toml")
STEADY = str(CASES / "steady_32deg.toml")


def _run(args, capsys):
    rc = main(args)
    _, err = capsys.readouterr()
    return rc, err


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".pft.lock"}


def test_overwrite_of_a_folder_that_holds_only_other_runs_is_refused(tmp_path, capsys):
    top = tmp_path / "R"
    for name in ("run1", "run2"):
        assert main(["run", STEADY, "--out", str(top / name), "-q"]) == 0
    before = _tree(top)
    assert len(before) > 10
    rc, err = _run(["run", STEADY, "--out", str(top), "--overwrite", "-q"], capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert "is not a run's folder" in err and "run1" in err, err
    assert _tree(top) == before  # nothing of either run removed
    assert not (top / ".pft_run.json").exists()


def test_overwrite_of_a_run_keeps_a_run_made_inside_it(tmp_path, capsys):
    top = tmp_path / "R"
    assert main(["run", STEADY, "--out", str(top), "-q"]) == 0
    assert main(["run", STEADY, "--out", str(top / "inner"), "-q"]) == 0
    inner = _tree(top / "inner")
    rc, err = _run(["run", STEADY, "--out", str(top), "--overwrite", "-q"], capsys)
    assert rc == 2 and "did not write" in err and "inner" in err, err
    assert _tree(top / "inner") == inner


def test_overwrite_of_a_run_replaces_it(tmp_path, capsys):
    top = tmp_path / "R"
    assert main(["run", STEADY, "--out", str(top), "-q"]) == 0
    (top / "profile.csv").write_text("stale")  # a file of the run, changed
    assert main(["run", STEADY, "--out", str(top), "--overwrite", "-q"]) == 0
    assert (top / "profile.csv").read_text() != "stale"


def test_resume_keeps_a_user_file_named_like_the_outputs(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["run", SMALL, "--out", str(out), *QUICK, "-q"]) == 0
    mine = out / "avalanche_my_edit.vtu"
    mine.write_text("a ParaView export")
    also = out / "avalanche_surface_copy.vtu"
    also.write_text("another")
    assert main(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=3", "--resume",
                 "-q"]) == 0
    assert mine.read_text() == "a ParaView export" and also.read_text() == "another"
    assert "avalanche_my_edit.vtu" not in (out / "avalanche.pvd").read_text()


def test_temporaries_of_a_run_inside_are_left_alone(tmp_path, capsys):
    top = tmp_path / "R"
    inner = top / "live"
    inner.mkdir(parents=True)
    in_flight = inner / ".pft-tmp.profile.csv.abc"
    in_flight.write_text("being written by another run")
    (top / "notes.txt").write_text("mine")
    # a refused run removes nothing
    rc, err = _run(["run", STEADY, "--out", str(top), "-q"], capsys)
    assert rc == 2 and in_flight.exists()
    # a run of its own folder removes its own leftover temporaries, not those below it
    run = tmp_path / "S"
    run.mkdir()
    (run / "live").mkdir()
    left = run / ".pft-tmp.summary.csv.xyz"
    left.write_text("left by a killed run")
    other = run / "live" / ".pft-tmp.x"
    other.write_text("in flight")
    assert main(["run", STEADY, "--out", str(run), "-q", "--overwrite"]) == 2  # live/ is not its
    assert other.exists()
    (run / "live").rename(tmp_path / "moved")
    assert main(["run", STEADY, "--out", str(run), "-q"]) == 0
    assert not left.exists() and (tmp_path / "moved" / ".pft-tmp.x").exists()


@pytest.mark.parametrize("where", ["root", "home"])
def test_a_root_or_home_output_folder_is_refused(tmp_path, capsys, monkeypatch, where):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    out = Path(os.path.abspath(os.sep)) if where == "root" else home
    rc, err = _run(["run", STEADY, "--out", str(out), "-q"], capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert ("root of the file system" if where == "root" else "home folder") in err
    assert not (out / ".pft.lock").exists() or where == "root" and not os.access(out, os.W_OK)
    assert list(home.iterdir()) == []


def test_overwrite_of_a_sweep_replaces_its_points(tmp_path, capsys):
    (tmp_path / "s.toml").write_text(
        f'kind = "sweep"\n[sweep]\nbase = "{STEADY}"\nmode = "list"\nworkers = 1\n'
        'axes = { "steady.h_over_h_stop" = [1.5, 2.5] }\noutputs = ["surface_velocity"]\n')
    out = tmp_path / "o"
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "-q"]) == 0
    capsys.readouterr()
    points = sorted(p.parent for p in (out / "points").rglob(".pft_run.json"))
    assert len(points) == 2
    rc = main(["run", str(tmp_path / "s.toml"), "--out", str(out), "--overwrite"])
    text = capsys.readouterr().out
    assert rc == 0 and "(0 cached, 2 run, 0 failed)" in text, text
    # a user's file inside a point still makes --overwrite refuse, and survives
    (points[0] / "mine.txt").write_text("mine")
    rc, err = _run(["run", str(tmp_path / "s.toml"), "--out", str(out), "--overwrite", "-q"],
                   capsys)
    assert rc == 2 and "mine.txt" in err and (points[0] / "mine.txt").exists()


# -- resume and checkpoints compare the contents of the files a case reads ---------------

def test_resume_refuses_a_data_file_changed_since_the_run(tmp_path, capsys):
    data = tmp_path / "measured.csv"
    data.write_text("angle_deg,h_stop,h_start\n32,6.0,\n34,3.0,\n")
    case = tmp_path / "c.toml"
    case.write_text('kind = "stability"\n[stability]\nangles_deg = [32.0, 34.0]\n'
                    'check_continuation = 0\ndata = "measured.csv"\n')
    out = tmp_path / "o"
    assert main(["run", str(case), "--out", str(out), "-q"]) == 0
    assert main(["run", str(case), "--out", str(out), "--resume", "-q"]) == 0  # unchanged
    data.write_text("angle_deg,h_stop,h_start\n32,6.5,\n34,3.0,\n")  # corrected, same size
    rc, err = _run(["run", str(case), "--out", str(out), "--resume", "-q"], capsys)
    assert rc == 2 and err.count("\n") == 1, err
    assert "measured.csv changed since the run began" in err and "--overwrite" in err


def test_a_checkpoint_belongs_to_the_contents_of_its_mesh_file(tmp_path):
    import shutil

    from pft_fem.app.builder import case_hash
    from pft_fem.app.runner import load_case

    mesh = tmp_path / "m.vtu"
    shutil.copy(ROOT / "meshes" / "graded_tri_200x30.vtu", mesh)
    (tmp_path / "c.toml").write_text(
        'kind = "avalanche"\n[avalanche]\nslope = 0.633\nL = 100.0\nmesh = "m.vtu"\n')
    h0 = case_hash(load_case(tmp_path / "c.toml"))
    assert case_hash(load_case(tmp_path / "c.toml")) == h0
    raw = bytearray(mesh.read_bytes())
    raw[-40] ^= 1  # another mesh file of the same size and name
    mesh.write_bytes(bytes(raw))
    assert case_hash(load_case(tmp_path / "c.toml")) != h0


# -- a key that cannot act is an error (or, inherited from an include, a warning) --------

TRAVELLING = f'kind = "travelling_wave"\ninclude = ["{CASES / "solitary_32deg_open.toml"}"]\n'
INERT = [
    ("dispersion with the soft law", 'kind = "dispersion"\n[dispersion]\nslope = 0.8\n'
     'h_over_h_stop = 1.5\n[fluid_law]\nkind = "soft"\n', "cannot be applied by a dispersion"),
    ("dispersion k_min above k_max", 'kind = "dispersion"\n[dispersion]\nslope = 0.8\n'
     'h_over_h_stop = 1.5\nk_min = 2.0\nk_max = 1.0\n', "k_min = 2 must be below k_max = 1"),
    ("rigid law with alpha", 'kind = "steady"\n[steady]\nslope = 0.633\nh = 12.0\n'
     '[fluid_law]\nalpha = 2.0\n', "[fluid_law] alpha has no effect on a steady case"),
    ("sweep with its own material", f'kind = "sweep"\n[sweep]\nbase = "{STEADY}"\n'
     'axes = {{ "steady.h_over_h_stop" = [1.5] }}\n[material]\nmu0 = 0.5\n',
     "[material] mu0 has no effect on a sweep case"),
    ("travelling wave with t_end", TRAVELLING + "[time]\nt_end = 5.0\n",
     "[time] t_end has no effect on a travelling_wave case"),
    ("travelling wave run start with a start file", TRAVELLING
     + f'[travelling_wave]\nstart_file = "{CASES}/waves/travelling_wave_32deg_M130.npz"\n',
     "[travelling_wave] start_file has no effect"),
    ("travelling wave with checkpoints", TRAVELLING + "[checkpoint]\nevery = 2\n",
     "[checkpoint] every has no effect"),
    ("avalanche wave start with a bump", 'kind = "avalanche"\n[avalanche]\nslope = 0.633\n'
     f'domain = "open"\n[initial]\nrho = "wave"\nwave_file = "{CASES}/waves/'
     'travelling_wave_32deg_M130.npz"\n[bump]\nheight = 3.0\n', "[bump] height has no effect"),
]


@pytest.mark.parametrize("what, text, message", INERT, ids=[c[0] for c in INERT])
def test_a_key_that_cannot_act_is_an_error(tmp_path, capsys, what, text, message):
    from pft_fem.app.runner import load_case
    from pft_fem.app.schema import CaseError

    (tmp_path / "c.toml").write_text(text.replace("{{", "{").replace("}}", "}"))
    with pytest.raises(CaseError) as e:
        load_case(tmp_path / "c.toml")
    assert message in str(e.value), str(e.value)
    rc, err = _run(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 2 and err.count("\n") == 1 and message in err, err


def test_an_inert_key_from_an_include_is_a_warning_in_the_output_and_run_log(tmp_path, capsys):
    (tmp_path / "law.toml").write_text("[fluid_law]\nalpha = 2.0\nbeta = 1.5\n")
    (tmp_path / "c.toml").write_text('kind = "steady"\ninclude = ["law.toml"]\n[steady]\n'
                                     'slope = 0.633\nh = 12.0\n')
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    line = ("[fluid_law] alpha, [fluid_law] beta, set by an included file, have no effect on "
            "this steady case")
    assert line in out, out
    assert line in (tmp_path / "o" / "run.log").read_text()


# -- inputs valid one by one and meaningless together: refused in the case's terms -------

JOINT = [
    ("bump narrower than the columns", [SMALL, *QUICK, "--set", "bump.width=0.1"],
     "[bump] width = 0.1 is narrower than two column spacings"),
    ("bump outside the domain", [SMALL, *QUICK, "--set", "bump.center=45"],
     "[bump] center = 45 is outside the domain [0, 30]"),
    ("front grading too fine", [SMALL, "--set", "avalanche.x_grading='front'",
                                "--set", "avalanche.dx_front=1e-4"],
     "(dx_front = 0.0001"),
    ("a fixed step too small", [SMALL, "--set", "time.adaptive=false", "--set", "time.dt=1e-9",
                                "--set", "time.dt_min=1e-10"],
     "with a fixed dt = 1e-09 needs more than"),
    ("a flow rule at h_stop", [str(CASES / "fig7_flow_rule.toml"),
                               "--set", "flow_rule.h_over_h_stop=[1.0, 2.0]"],
     "h_over_h_stop values must be above 1"),
]


@pytest.mark.parametrize("what, args, message", JOINT, ids=[c[0] for c in JOINT])
def test_jointly_meaningless_inputs_are_refused(tmp_path, capsys, what, args, message):
    rc, err = _run(["run", args[0], "--out", str(tmp_path / "o"), "-q", *args[1:]], capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert message in err, err


def test_a_resumed_run_keeps_every_segment(tmp_path, capsys):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    out = tmp_path / "o"
    assert main(["run", SMALL, "--out", str(out), *QUICK, "-q"]) == 0
    log = out / "run.log"
    # what a killed segment wrote after its last checkpoint
    log.write_text(log.read_text() + "t = 2.2: a line written after the last checkpoint\n")
    assert main(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=3", "--resume",
                 "-q"]) == 0
    text = log.read_text()
    assert "t = 2.2: a line written after the last checkpoint" in text
    assert text.index("the previous segment after its last checkpoint") < text.index(
        "resumed from checkpoint")
    prov = tomllib.loads((out / "provenance.toml").read_text())
    first, = prov["earlier_segment"]
    assert "--resume" not in first["command"] and "--resume" in prov["run"]["command"]
    assert first["status"] and first["started"] <= prov["run"]["started"]
    assert first["pft_fem"] == prov["versions"]["pft_fem"]
    # a third segment keeps both before it
    assert main(["run", SMALL, "--out", str(out), *QUICK, "--set", "time.t_end=4", "--resume",
                 "-q"]) == 0
    prov = tomllib.loads((out / "provenance.toml").read_text())
    assert len(prov["earlier_segment"]) == 2 and "t_end=3" in prov["earlier_segment"][1]["command"]


@pytest.mark.slow  # 8 s: test_fuzz_contents_changed_between_runs and test_sweep_integrity
def test_the_sweep_cache_sees_a_changed_data_file(tmp_path, capsys):
    """A sweep's points are cached by what they read: a data file changed under the base
    case makes new points (computed again), an unchanged one is taken from the cache."""
    data = tmp_path / "measured.csv"
    data.write_text("angle_deg,h_stop,h_start\n32,6.0,\n34,3.0,\n")
    (tmp_path / "base.toml").write_text(
        'kind = "stability"\n[stability]\nangles_deg = [32.0, 34.0]\ncheck_continuation = 0\n'
        'data = "measured.csv"\n')
    (tmp_path / "s.toml").write_text(
        'kind = "sweep"\n[sweep]\nbase = "base.toml"\nmode = "list"\nworkers = 1\n'
        'axes = { "material.mu0" = [2.0, 0.5] }\noutputs = ["delta_stop"]\n')
    out = tmp_path / "o"

    def sweep():
        assert main(["run", str(tmp_path / "s.toml"), "--out", str(out), "--resume"]) == 0
        return capsys.readouterr().out

    assert "(0 cached, 2 run" in sweep()
    assert "(2 cached, 0 run" in sweep()
    data.write_text("angle_deg,h_stop,h_start\n32,6.5,\n34,3.0,\n")
    assert "(0 cached, 2 run" in sweep()


# -- verdicts no more confident than their data ---------------------------------------------

def _tracker(periodic, exists, v_surface, t, mass):
    from types import SimpleNamespace

    import numpy as np

    snap = SimpleNamespace(exists=exists, surface_velocity_max=v_surface, width=20.0,
                           x_tail=50.0, frame_position=0.0)
    ref = SimpleNamespace(periodic=periodic, x_col=np.linspace(0.0, 100.0, 101))
    series = {"t": np.asarray(t, float), "excess_mass": np.asarray(mass, float)}
    return SimpleNamespace(snapshots=[snap], problem=SimpleNamespace(ref=ref), L=100.0,
                           tolerance=0.05, series=series.__getitem__)


@pytest.mark.parametrize("periodic, exists, v, t, mass, verdict", [
    (False, True, 0.5, [0.0, 10.0], [5.0, 5.0], "undecided"),  # 2 outputs in the window
    (False, True, 0.5, [0.0, 5.0, 10.0], [5.0, 5.0, 5.0], "steady"),  # 3: a trend
    (False, True, 0.5, [0.0, 5.0, 10.0], [5.0, 4.0, 3.0], "decays"),
    (False, False, 0.5, [0.0, 5.0, 10.0], [0.0, 0.0, 0.0], "decays"),  # a moving remnant
    (True, False, 0.5, [0.0, 5.0, 10.0], [0.0, 0.0, 0.0], "whole layer flows"),  # uniform
    (False, False, 1e-5, [0.0, 5.0, 10.0], [0.0, 0.0, 0.0], "arrested"),
])
def test_the_fate_says_only_what_its_outputs_show(periodic, exists, v, t, mass, verdict):
    from pft_fem.avalanche.diagnostics import fate

    assert fate(_tracker(periodic, exists, v, t, mass), window=20.0)[0] == verdict
