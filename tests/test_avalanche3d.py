"""The avalanche3d case kind: a y-uniform case is the 2-D avalanche case on the same
quadrilaterals, a resumed run is the uninterrupted one, its figures and files, and bad
settings are one clear line before anything is built."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from pft_fem.app.manifest import read_short_settings, short_settings
from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
UNIFORM = ROOT / "cases" / "solitary_3d_uniform.toml"


def _short(path):
    out = []
    for s in short_settings(path, read_short_settings()):
        out += ["--set", s]
    return out


def _row(path):
    with open(path, newline="") as fh:
        return next(csv.DictReader(fh))


def test_a_uniform_3d_case_is_the_2d_case_on_quadrilaterals(tmp_path):
    """cases/solitary_3d_uniform.toml on its short settings (the open bed, a frame that
    follows the front, two cells across a periodic plane) against the avalanche kind's
    run of the same sections on quadrilaterals: the same steps, h and frame position
    to 1e-7 (the 2-D run solves with a single-precision LU, the 3-D one with GMRES, to
    the same Newton tolerance)."""
    out3, out2 = tmp_path / "3d", tmp_path / "2d"
    tight = ["--set", "time.newton_tol=1e-10"]
    assert main(["run", str(UNIFORM), "--out", str(out3), "-q", *_short(UNIFORM), *tight,
                 "--set", "output.plots=false"]) == 0
    text = UNIFORM.read_text().replace('kind = "avalanche3d"', 'kind = "avalanche"')
    start, end = text.index("[width]"), text.index("[frame]")
    case2 = tmp_path / "case2d.toml"
    case2.write_text(text[:start] + text[end:].replace("[avalanche]", "[avalanche]"))
    case2.write_text(case2.read_text().replace('surface_condition = "dz"',
                                               'surface_condition = "dz"\ncells = "quad"'))
    assert main(["run", str(case2), "--out", str(out2), "-q", *_short(UNIFORM), *tight,
                 "--set", "output.plots=false"]) == 0
    s3, s2 = _row(out3 / "summary.csv"), _row(out2 / "summary.csv")
    assert int(s3["steps"]) == int(s2["steps"]) > 5
    with np.load(out3 / "final_state.npz") as z3, np.load(out2 / "final_state.npz") as z2:
        H = z3["h"].reshape(len(z3["x_col"]), len(z3["y_col"]))
        assert np.max(np.abs(H - z2["h"][:, None])) < 1e-7
        assert np.ptp(H, axis=1).max() < 1e-10  # uniform across the slope
        assert float(z3["frame_position"]) == pytest.approx(float(s2["frame_position"]),
                                                            abs=1e-7)
    assert float(s3["max_relative_mass_error"]) < 1e-12
    # the 3-D run's own 2-D twin (output.twin, run after it) is that 2-D run
    with np.load(out3 / "twin.npz") as tw, np.load(out2 / "final_state.npz") as z2:
        assert float(tw["t"][-1]) == float(s3["t"])
        assert np.max(np.abs(tw["h"][-1] - z2["h"])) < 1e-9
        assert float(tw["frame_position"][-1]) == pytest.approx(float(s2["frame_position"]),
                                                                 abs=1e-9)
    assert float(s3["twin_h_max"]) == pytest.approx(float(s2["h_max"]), rel=1e-9)
    # the summary's figure is the largest departure of any output, the 2-D kind's too
    drift = [abs(float(r["mass_drift"])) for r in csv.DictReader(
        open(out3 / "timeseries.csv", newline=""))]
    assert len(drift) > 2 and float(s3["max_relative_mass_error"]) >= max(drift)
    d2 = [abs(float(r["mass_drift"])) for r in csv.DictReader(
        open(out2 / "timeseries.csv", newline=""))]
    assert float(s2["max_relative_mass_error"]) == pytest.approx(max(d2), rel=1e-9)


def _template(tmp_path, name="t.toml"):
    path = tmp_path / name
    assert main(["new", "avalanche3d", str(path)]) == 0
    return path


@pytest.mark.slow  # 6 s
def test_a_resumed_3d_run_is_the_uninterrupted_one(tmp_path):
    """A run to t = 10 resumed to t = 20 ends where a run straight to t = 20 does (the
    checkpoint keeps the stepper's state and its kept Jacobian), with one row per
    output in timeseries.csv, and the figures and VTU files are there (a coarse mesh:
    40 x 6 columns, 7 levels)."""
    case = _template(tmp_path)
    common = ["--set", "output.interval=5", "--set", "checkpoint.every=1",
              "--set", "avalanche.Nx=40", "--set", "avalanche.Nz=6", "--set", "width.Ny=5",
              "--set", "width.W=25"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(case), "--out", str(straight), "-q", *common]) == 0
    assert main(["run", str(case), "--out", str(split), "-q", *common,
                 "--set", "time.t_end=10", "--set", "output.plots=false"]) == 0
    assert main(["run", str(case), "--out", str(split), "-q", *common, "--resume",
                 "--set", "output.twin=false"]) == 0
    # the first part's twin (to t = 10) is not left beside the resumed run's t = 20
    assert not (split / "twin.npz").exists() and not (split / "centreline.png").exists()
    with np.load(straight / "final_state.npz") as a, np.load(split / "final_state.npz") as b:
        assert float(a["t"]) == float(b["t"]) == 20.0
        assert np.max(np.abs(a["h"] - b["h"])) < 1e-10
    rows = list(csv.DictReader(open(split / "timeseries.csv", newline="")))
    assert [float(r["t"]) for r in rows] == [0, 5, 10, 15, 20]
    for f in ("h_maps.png", "front_lines.png", "timeseries.png", "layer.pvd",
              "layer_surface.pvd", "open_in_paraview.py", "maps.npz", "centreline.png",
              "twin.npz"):
        assert (straight / f).is_file(), f
    with np.load(straight / "maps.npz") as z:
        assert z["h"].shape[0] == len(rows) and np.all(np.isfinite(z["front_line"][:, 0]))
    s = _row(straight / "summary.csv")
    assert math.isfinite(float(s["front_speed"])) and float(s["half_width"]) > 5.0
    assert float(s["max_relative_mass_error"]) < 1e-12
    # the bump spread sideways: its half-width grew from the initial 10 * sqrt(ln 2)
    first = float(rows[0]["half_width"])
    assert first == pytest.approx(10 * math.sqrt(math.log(2)), rel=0.05)
    assert float(rows[-1]["half_width"]) > first


@pytest.mark.parametrize("sets,words", [
    (["width.Ny=3000", "avalanche.Nx=600", "avalanche.Nz=40"], ["unknowns of rho"]),
    (["width.Ny=60", "avalanche.Nx=200", "avalanche.Nz=30", "width.W=120"],
     ["378,200 unknowns", "needs about 8.7 GB", "has 8.0 GB", "coarsen the mesh"]),
    (['width.y_boundary="periodic"', "width.Ny=1"], ["needs Ny >= 2"]),
    (["width.half_width=2"], ["half_width = 2", "narrower than two cells"]),
    (["width.Nyy=3"], ["unknown key 'Nyy'", "did you mean 'Ny'"]),
    (['width.y_boundary="mirror"'], ["y_boundary", "'symmetry'"]),
])
def test_bad_3d_settings_are_one_clear_line(tmp_path, capsys, monkeypatch, sets, words):
    from pft_fem.app.kinds import avalanche3d

    monkeypatch.setattr(avalanche3d, "_machine_memory_gb", lambda: 8.0)  # any machine
    case = _template(tmp_path)
    args = ["run", str(case), "--out", str(tmp_path / "out"), "-q"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
