"""Every output folder says how it was made, and reruns itself: case.toml (the
resolved case), provenance.toml (command, times, host, versions), run.log of the
run's decisions, parameters and units in the VTU field data."""

import csv
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from pft_fem.app.registry import SCHEMAS
from pft_fem.app.runner import load_case
from pft_fem.cli import main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
VOLATILE = {"wall_seconds", "seconds_per_newton_iteration", "start_seconds", "newton_seconds"}


def _row(path):
    with open(path, newline="") as fh:
        return next(csv.DictReader(fh))


def _same_numbers(a, b):
    ra, rb = _row(a), _row(b)
    assert ra.keys() == rb.keys()
    for k in ra:
        if k not in VOLATILE:
            assert ra[k] == rb[k], (k, ra[k], rb[k])


SMALL = ["--set", "time.t_end=6", "--set", "output.interval=1", "--set", "output.plots=false"]


@pytest.mark.parametrize("case,extra", [
    ("steady_32deg.toml", ["--set", "steady.h_over_h_stop=1.5"]),
    ("solitary_small.toml", SMALL),
    pytest.param("fig9_velocity_ratio.toml", ["--set", "flow_rule.h_over_h_stop=[1.1, 2.0]"],
                 marks=pytest.mark.slow),  # the steady kind's path is already covered
    pytest.param("calibration/fig6_fit.toml", [], marks=pytest.mark.slow),
])
def test_output_folder_reruns_itself(case, extra, tmp_path, monkeypatch):
    """pft run OUT/case.toml, from another folder, gives the same numbers."""
    first, second = tmp_path / "first", tmp_path / "second"
    assert main(["run", str(ROOT / "cases" / case), "--out", str(first), "-q", *extra]) == 0
    text = (first / "case.toml").read_text()
    data = tomllib.loads(text)
    kind = data["kind"]
    for sec, keys in SCHEMAS[kind].items():  # every key is listed, set or commented
        for k in keys:
            assert k in data.get(sec, {}) or f"# {k}: " in text, (sec, k)
    monkeypatch.chdir(tmp_path)  # paths in case.toml are absolute
    assert main(["run", str(first / "case.toml"), "--out", str(second), "-q"]) == 0
    summary = {"calibrate": "calibration.csv", "flow_rule": "flow_rule.csv"}.get(kind,
                                                                                 "summary.csv")
    _same_numbers(first / summary, second / summary)
    if kind == "flow_rule":
        assert (first / summary).read_text() == (second / summary).read_text()


def test_provenance_records_command_times_host_versions(tmp_path):
    out = tmp_path / "o"
    args = ["run", str(ROOT / "cases" / "steady_32deg.toml"), "--out", str(out), "-q",
            "--set", "material.mu0=1.5"]
    assert main(args) == 0
    p = tomllib.loads((out / "provenance.toml").read_text())
    run = p["run"]
    assert run["command"].startswith("pft run ") and "material.mu0=1.5" in run["command"]
    assert run["overrides"] == ["material.mu0=1.5"]
    assert run["status"] == "done" and run["finished"] >= run["started"]
    assert run["wall_seconds"] > 0 and run["kind"] == "steady"
    assert p["machine"]["host"] and p["machine"]["cores"] >= 1
    import numpy
    import scipy

    from pft_fem import __version__

    v = p["versions"]
    assert v["pft_fem"] == __version__ and v["numpy"] == numpy.__version__
    assert v["scipy"] == scipy.__version__ and "scikit-fem" in v and "meshio" in v
    case = tomllib.loads((out / "case.toml").read_text())
    assert case["material"]["mu0"] == 1.5 and case["steady"]["branch"] == "fluidized"
    summary = _row(out / "summary.csv")
    assert float(summary["mu0"]) == 1.5


def test_failed_run_is_recorded(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('kind = "steady"\n[steady]\nslope = 0.633\nh = 3.0\n')  # below h_stop
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "-q"]) == 2
    prov = tomllib.loads((tmp_path / "o" / "provenance.toml").read_text())
    assert prov["run"]["status"].startswith("failed: NoFlowError")


def test_avalanche_log_summary_and_vtu_field_data(tmp_path):
    out = tmp_path / "o"
    assert main(["run", str(ROOT / "cases" / "solitary_small.toml"), "--out", str(out), "-q",
                 *SMALL, "--set", "output.vtu_every=3"]) == 0
    log = (out / "run.log").read_text()
    assert "factorizations" in log and "stationarity check" in log
    assert "step size" in log and "end time reached" in log
    s = _row(out / "summary.csv")
    for k in ("rho_star", "A", "delta0", "u", "mu0", "l_over_d", "tau", "fluid_law"):
        assert k in s
    import meshio

    m = meshio.read(out / "avalanche_00001.vtu")
    assert m.field_data["TimeValue"][0] == pytest.approx(3.0)
    assert m.field_data["mu0"][0] == 2.0 and m.field_data["L [d]"][0] == 60.0
    assert "unit of time: sqrt(d/g)" in m.field_data
    # the solver's cells: 120 x 12 columns of two triangles each
    assert m.cells[0].type == "triangle" and len(m.cells[0].data) == 2 * 120 * 12
    assert "pft_fem" in (out / "avalanche.pvd").read_text()


def test_log_steps(tmp_path):
    out = tmp_path / "o"
    assert main(["run", str(ROOT / "cases" / "solitary_small.toml"), "--out", str(out), "-q",
                 *SMALL, "--set", 'output.log="steps"']) == 0
    assert "step 1: t = " in (out / "run.log").read_text()


@pytest.mark.parametrize("cells,degree,vtk,n", [("tri", 1, "triangle", 3),
                                                 ("tri", 2, "triangle6", 6),
                                                 ("quad", 1, "quad", 4), ("quad", 2, "quad9", 9)])
@pytest.mark.parametrize("periodic", [True, False])
def test_vtu_cells_are_the_solvers(cells, degree, vtk, n, periodic):
    """The written cells are the solver's: counter-clockwise, covering the domain once,
    each node at the position of its dof (midpoints halfway between the vertices)."""
    from pft_fem.avalanche.mesh import structured_mesh
    from pft_fem.avalanche.observers import solver_cells

    ref = structured_mesh(10.0, 5, 3, cells, degree, periodic=periodic)
    kind, conn = solver_cells(ref)
    assert kind == vtk and conn.shape == (ref.mesh.t.shape[1], n)
    xc = np.concatenate([ref.x_col, [ref.L]]) if periodic else ref.x_col
    x, s = xc[conn // ref.nlev], ref.s_lev[conn % ref.nlev]
    nv = 3 if cells == "tri" else 4
    area = 0.5 * np.sum(x[:, :nv] * np.roll(s[:, :nv], -1, 1)
                        - np.roll(x[:, :nv], -1, 1) * s[:, :nv], axis=1)
    assert np.all(area > 0) and np.isclose(area.sum(), 10.0)
    if degree == 2:
        for e in range(nv):  # edge e joins vertices e and e + 1
            a, b = e, (e + 1) % nv
            assert np.allclose(x[:, nv + e], 0.5 * (x[:, a] + x[:, b]))
            assert np.allclose(s[:, nv + e], 0.5 * (s[:, a] + s[:, b]))


def test_paraview_script_runs_against_paraview_simple(tmp_path, monkeypatch):
    """open_in_paraview.py, run against a stand-in for paraview.simple that records what
    it is asked: it opens both series, colours by rho, sets the exaggeration."""
    from pft_fem.avalanche.observers import write_paraview_script

    calls = []

    class Proxy:
        def __init__(self, **kw):
            self.__dict__.update(kw)

        def __getattr__(self, name):
            return lambda *a, **k: calls.append((name, a, k)) or Proxy()

    simple = types.ModuleType("paraview.simple")
    for name in ("ColorBy", "GetAnimationScene", "GetColorTransferFunction", "GetScalarBar",
                 "Render", "ResetCamera", "Show"):
        setattr(simple, name, lambda *a, _n=name, **k: calls.append((_n, a, k)) or Proxy())
    simple.GetActiveViewOrCreate = lambda *a: Proxy(ViewSize=[800, 400], CameraFocalPoint=[
        0.0, 0.0, 0.0], CameraPosition=[0.0, 0.0, 1.0])
    simple.PVDReader = lambda **k: calls.append(("PVDReader", (), k)) or Proxy(**k)
    monkeypatch.setitem(sys.modules, "paraview", types.ModuleType("paraview"))
    monkeypatch.setitem(sys.modules, "paraview.simple", simple)
    path = write_paraview_script(tmp_path, "avalanche", 400.0, 6.5)
    code = compile(path.read_text(), str(path), "exec")
    exec(code, {"__file__": str(path), "__name__": "__main__"})
    files = [k["FileName"] for n, _, k in calls if n == "PVDReader"]
    assert files == [str(tmp_path / "avalanche.pvd"), str(tmp_path / "avalanche_surface.pvd")]
    assert ("ColorBy", ) == calls[[c[0] for c in calls].index("ColorBy")][:1]
    # ParaView 5.11 refuses ColorBy(rep, None) on an uncoloured representation
    assert all(a[1:] != (None,) for n, a, _ in calls if n == "ColorBy")
    assert "Z = 8.0" in path.read_text()


def test_loaded_case_equals_written(tmp_path):
    """Every shipped case's resolved TOML reads back to the same case."""
    from pft_fem.app.provenance import resolved_case_text
    from pft_fem.app.runner import unused_keys

    for path in sorted((ROOT / "cases").rglob("*.toml")):
        raw = tomllib.loads(path.read_text())
        if "kind" not in raw:
            continue
        case = load_case(path)
        f = tmp_path / f"{path.stem}.toml"
        unused = unused_keys(case)  # (written as comments: they have no effect)
        f.write_text(resolved_case_text(case, SCHEMAS[case.kind], unused=unused))
        again = load_case(f)
        a, b = _norm(case.resolved(), path.parent), _norm(again.resolved(), tmp_path)
        for d in (a, b):
            d.pop("output_dir", None)
            for key in unused:
                sec, _, name = key.rpartition(".")
                (d.get(sec, {}) if sec else d).pop(name, None)
        assert a == b, path


def _norm(v, folder):
    """File names resolved (the written case has them absolute)."""
    if isinstance(v, dict):
        return {k: _norm(x, folder) for k, x in v.items()}
    if isinstance(v, list):
        return [_norm(x, folder) for x in v]
    if isinstance(v, str) and v.endswith((".csv", ".toml", ".vtu")):
        return str((folder / v).resolve())
    return v
