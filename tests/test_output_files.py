"""What the output files of a run say is what the run did: the git commit of a package
installed from a clone, the mesh's real columns in case.toml and run.log, no static
layer at rest in the surface VTU, one vertical exaggeration for rho.png and
open_in_paraview.py (rho.png with rulers in grains), the solver cells computed once
per run."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pft_fem.app.provenance import package_commit, resolved_case_text
from pft_fem.app.registry import SCHEMAS
from pft_fem.app.runner import load_case
from pft_fem.cli import main

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
OPEN = ROOT / "cases" / "solitary_32deg_open.toml"
needs_git = pytest.mark.skipif(shutil.which("git") is None, reason="git is not installed")


def _git(folder, *args):
    return subprocess.run(["git", "-C", str(folder), "-c", "user.name=t", "-c",
                           "user.email=t@example.org", *args], capture_output=True, text=True,
                          check=True).stdout.strip()


def _clone(folder, files):
    """A git clone at ``folder`` holding ``files`` (name: text), committed."""
    folder.mkdir(parents=True)
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)
    _git(folder, "init", "-q")
    _git(folder, "add", "-A")
    _git(folder, "commit", "-q", "-m", "c")
    return _git(folder, "rev-parse", "HEAD")


# -- the git commit in provenance.toml -------------------------------------------------

@needs_git
def test_commit_of_the_clone_the_package_runs_from(tmp_path):
    head = _clone(tmp_path / "clone", {"pft_fem/__init__.py": ""})
    got = package_commit(tmp_path / "clone" / "pft_fem")
    assert got["pft_fem_git_commit"] == head and got["pft_fem_git_dirty"] is False
    assert got["pft_fem_git_commit_source"].startswith("the clone the package runs from")


@needs_git
def test_commit_of_a_package_installed_from_a_clone(tmp_path):
    """An installed package (no clone around it) reads the commit it was built from."""
    from pft_fem.buildinfo import BUILD_INFO, build_info_text

    head = _clone(tmp_path / "clone", {"pft_fem/__init__.py": ""})
    site = tmp_path / "site-packages" / "pft_fem"
    site.mkdir(parents=True)
    (site / BUILD_INFO).write_text(build_info_text(tmp_path / "clone"))
    got = package_commit(site)
    assert got["pft_fem_git_commit"] == head and got["pft_fem_git_dirty"] is False
    assert got["pft_fem_git_commit_source"].startswith("recorded when the installed package")
    assert package_commit(tmp_path / "nowhere" / "pft_fem") == {}  # neither: nothing claimed


@needs_git
def test_setup_py_writes_the_commit_into_the_built_package(tmp_path):
    """``pip install .`` runs setup.py's build_py: the built package holds the commit."""
    clone = tmp_path / "clone"
    shutil.copytree(ROOT / "pft_fem", clone / "pft_fem",
                    ignore=shutil.ignore_patterns("__pycache__", "_build_info.py"))
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, clone / name)
    _git(clone, "init", "-q")
    _git(clone, "add", "-A")
    _git(clone, "commit", "-q", "-m", "c")
    head = _git(clone, "rev-parse", "HEAD")
    subprocess.run([sys.executable, "setup.py", "-q", "build_py", "--build-lib",
                    str(tmp_path / "b")], cwd=clone, check=True, capture_output=True)
    built = tmp_path / "b" / "pft_fem"
    assert (built / "app" / "provenance.py").exists()
    got = package_commit(built)
    assert got["pft_fem_git_commit"] == head, got
    assert str(clone) in got["pft_fem_git_commit_source"]


# -- a short run of the open, front-graded case ---------------------------------------

@pytest.fixture(scope="module")
def open_run(tmp_path_factory):
    """``pft run cases/solitary_32deg_open.toml --set time.t_end=2`` (seconds), with the
    calls of interest recorded: the solver-cell computations, rho.png's exaggeration and
    rulers."""
    import pyvista

    from pft_fem.avalanche import observers
    from pft_fem.plots import avalanche as plots

    out = tmp_path_factory.mktemp("open") / "o"
    seen = {"cells": 0, "zscale": [], "rulers": []}
    cells = getattr(observers, "_solver_cells", None)
    render, ruler = plots.render_rho, pyvista.Plotter.add_ruler

    def count(ref):
        seen["cells"] += 1
        return cells(ref)

    def spy_render(prob, state, path, tracker=None, zscale=None):
        seen["zscale"].append(zscale)
        return render(prob, state, path, tracker, zscale)

    def spy_ruler(self, pointa, pointb, *a, **k):
        seen["rulers"].append((list(pointa), list(pointb), k))
        return ruler(self, pointa, pointb, *a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(observers, "_solver_cells", count, raising=False)
        mp.setattr(plots, "render_rho", spy_render)
        mp.setattr(pyvista.Plotter, "add_ruler", spy_ruler)
        assert main(["run", str(OPEN), "--set", "time.t_end=2", "--out", str(out), "-q"]) == 0
    return out, seen


def test_case_toml_does_not_claim_nx_of_a_front_graded_mesh(open_run):
    out, _ = open_run
    text = (out / "case.toml").read_text()
    assert not re.search(r"^Nx\s*=", text, flags=re.M), "Nx has no effect: a comment"
    assert '# Nx: not used: x_grading = "front" sets the cells along x (489 here)' in text
    assert tomllib.loads(text)["avalanche"]["x_grading"] == "front"
    again = load_case(out / "case.toml")  # reads back, runs the same mesh
    assert again.section("avalanche")["x_grading"] == "front"
    first = (out / "run.log").read_text().splitlines()[0]
    assert first.startswith("mesh: 489 x 50 tri cells") and "490 columns" in first
    assert "Nx not used" in first
    import csv

    with open(out / "summary.csv", newline="") as fh:
        assert next(csv.DictReader(fh))["mesh"].startswith("489 x 50 ")


def test_unused_keys_of_other_meshes(tmp_path):
    from pft_fem.app.builder import unused_keys

    small = load_case(ROOT / "cases" / "solitary_small.toml")  # uniform: Nx is the mesh's
    assert unused_keys(small) == {}
    assert re.search(r"^Nx = 120 ", resolved_case_text(small, SCHEMAS["avalanche"]), re.M)
    graded = load_case(ROOT / "cases" / "solitary_graded_mesh.toml")  # a mesh file
    assert {"avalanche.Nx", "avalanche.Nz"} <= set(unused_keys(graded))
    given = load_case(OPEN, ["avalanche.Nx=1000"])
    text = resolved_case_text(given, SCHEMAS["avalanche"], unused=unused_keys(given))
    assert "# Nx: not used (given 1000): " in text


def test_surface_vtu_has_no_static_layer_at_rest(open_run):
    """z_stat is NaN where the column rests, by the plots' own rule."""
    import meshio

    out, _ = open_run
    m = meshio.read(sorted(out.glob("avalanche_surface_0*.vtu"))[-1])
    z, v = m.point_data["static_layer"], m.point_data["surface_velocity"]
    resting = ~(v > 0.01 * v.max())  # at most 1 % of the largest surface velocity
    assert resting.any() and (~resting).any()
    assert np.all(np.isnan(z[resting])) and np.all(np.isfinite(z[~resting]))


def test_static_layer_rule_is_the_plots_rule():
    from pft_fem.avalanche.diagnostics import static_layer_where_moving
    from pft_fem.plots import avalanche as plots

    assert plots.static_layer_where_moving is static_layer_where_moving
    z = static_layer_where_moving([1.0, 2.0, 3.0, np.nan], [0.0, 0.005, 1.0, 0.5])
    assert np.isnan(z[0]) and np.isnan(z[1]) and z[2] == 3.0 and np.isnan(z[3])


def test_one_vertical_exaggeration_and_rulers_in_rho_png(open_run):
    out, seen = open_run
    script = (out / "open_in_paraview.py").read_text()
    z = float(re.search(r"^Z = ([0-9.]+)", script, re.M).group(1))
    assert seen["zscale"] == [z] and z == 7.0  # L = 700 by a bump 11.8 deep
    assert (out / "rho.png").stat().st_size > 10_000
    x, zr = seen["rulers"]
    assert x[2]["title"] == "x (grains)" and x[0][0] == 0.0 and x[1][0] == 700.0
    assert zr[2]["title"] == "" and zr[2]["scale"] == pytest.approx(1.0 / z)  # in grains


def test_solver_cells_computed_once_per_run(open_run):
    """Two VTU writes and rho.png: the cells of the solver mesh are computed once."""
    out, seen = open_run
    assert len(list(out.glob("avalanche_0*.vtu"))) == 2
    assert seen["cells"] == 1


def test_solver_cells_cached_per_mesh():
    from pft_fem.avalanche.mesh import structured_mesh
    from pft_fem.avalanche.observers import solver_cells

    a, b = structured_mesh(10.0, 10, 3), structured_mesh(10.0, 12, 3)
    ka, ca = solver_cells(a)
    assert solver_cells(a)[1] is ca and not ca.flags.writeable
    assert len(solver_cells(b)[1]) == 2 * 12 * 3 and len(ca) == 2 * 10 * 3
