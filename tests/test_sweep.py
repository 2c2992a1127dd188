"""Sweeps: grid/list points, caching, failures, resume, local pool and Dask."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pft_fem.app.runner import load_case
from pft_fem.app.runner import run_case as run_sweep
from pft_fem.app.sweep import sweep_points
from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _sweep_file(tmp_path, axes, mode="grid", base="steady_32deg.toml", extra=""):
    p = tmp_path / "sweep.toml"
    ax = ", ".join(f'"{k}" = {json.dumps(v)}' for k, v in axes.items())
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{ROOT / "cases" / base}"\nmode = "{mode}"\n'
                 f"axes = {{ {ax} }}\noutputs = [\"velocity_ratio\", \"froude\"]\n{extra}")
    return p


@pytest.mark.slow  # a sweep run three times: --runslow
def test_grid_points_cache_and_partial_rerun(tmp_path):
    p = _sweep_file(tmp_path, {"material.u": [0.5, 2.7], "steady.h_over_h_stop": [1.5, 2.0]})
    case = load_case(p)
    assert len(sweep_points(case)) == 4
    out = tmp_path / "out"
    r1 = run_sweep(case, out, workers=2)
    assert r1.summary == {**r1.summary, "points": 4, "run": 4, "failed": 0, "cached": 0}
    rows = np.genfromtxt(out / "sweep.csv", delimiter=",", names=True, dtype=None,
                         encoding=None)
    assert len(rows) == 4 and set(rows["status"]) == {"ok"}
    # u = 0.5 gives a larger velocity ratio than u = 2.7 at the same depth (Fig. 9)
    r = {(a, b): c for a, b, c in zip(rows["materialu"], rows["steadyh_over_h_stop"],
                                      rows["velocity_ratio"], strict=True)}
    assert r[(0.5, 1.5)] > r[(2.7, 1.5)]
    r2 = run_sweep(case, out, resume=True)
    assert r2.summary["cached"] == 4 and r2.summary["run"] == 0
    # remove one finished point: only it runs again
    victim = next((out / "points").iterdir())
    (victim / "result.json").unlink()
    r3 = run_sweep(case, out, workers=1, resume=True)
    assert r3.summary["run"] == 1 and r3.summary["cached"] == 3


def test_failed_point_is_recorded_and_the_sweep_goes_on(tmp_path, capsys):
    p = tmp_path / "sweep.toml"
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{ROOT / "cases" / "steady_32deg.toml"}"\n'
                 'mode = "list"\naxes = { "steady.slope" = [0.55, 0.7], "steady.h" = [20.0, 8.0],'
                 ' "steady.h_over_h_stop" = [false, false] }\n')
    # (h_over_h_stop = false is not a number: the case check refuses it clearly)
    assert main(["run", str(p), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "h_over_h_stop must be a real number in [1, inf), got False" in capsys.readouterr().err
    base = tmp_path / "base.toml"
    base.write_text('kind = "steady"\n[steady]\nslope = 0.7\nh = 10.0\n')
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{base}"\nmode = "list"\n'
                 'axes = { "steady.slope" = [0.55, 0.7] }\noutputs = ["froude"]\n')
    assert main(["run", str(p), "--out", str(tmp_path / "o2"), "-q"]) == 0
    text = (tmp_path / "o2" / "sweep.csv").read_text()
    assert "failed" in text and "NoFlowError" in text and "delta_stop" in text
    assert text.count(",ok,") == 1


def test_sweep_bad_axis_is_a_clear_error(tmp_path, capsys):
    p = _sweep_file(tmp_path, {"material.mu": [1.0, 2.0]})
    assert main(["run", str(p), "-q"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'mu'" in err and "did you mean 'mu0'" in err


def test_killed_sweep_resumes(tmp_path):
    # avalanche points take seconds each, so the kill comes after the first finished
    # point and before the last
    p = tmp_path / "sweep.toml"
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{ROOT / "cases" / "solitary_small.toml"}"\n'
                 'mode = "list"\naxes = { "time.t_end" = [1.0, 1.5, 2.0, 2.5, 3.0, 3.5], '
                 '"output.plots" = [false, false, false, false, false, false] }\n'
                 'outputs = ["h_max"]\n')
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "pft_fem", "run", str(p), "--out", str(out),
                             "-q", "--workers", "1"], start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while time.time() - t0 < 300:
        n = len(list((out / "points").glob("*/result.json"))) if (out / "points").exists() else 0
        if n >= 1 or proc.poll() is not None:
            break
        time.sleep(0.02)
    import os

    assert proc.poll() is None, "the sweep finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    n_done = len(list((out / "points").glob("*/result.json")))
    assert 1 <= n_done < 6
    r = run_sweep(load_case(p), out, workers=1, resume=True)
    assert r.summary["cached"] == n_done and r.summary["cached"] + r.summary["run"] == 6
    assert r.summary["failed"] == 0


@pytest.mark.slow
def test_sweep_on_a_dask_local_cluster_matches_the_local_pool(tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    p = _sweep_file(tmp_path, {"material.mu0": [0.5, 2.0], "steady.h_over_h_stop": [1.5, 2.5]})
    case = load_case(p)
    local = run_sweep(case, tmp_path / "local", workers=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        assert main(["run", str(p), "--out", str(tmp_path / "dask"), "-q", "--scheduler",
                     cluster.scheduler_address]) == 0
    a = (tmp_path / "local" / "sweep.csv").read_text()
    b = (tmp_path / "dask" / "sweep.csv").read_text()
    assert a == b
    assert local.summary["failed"] == 0


def test_avalanche_point_status_is_kept_as_run_status(tmp_path):
    p = tmp_path / "sweep.toml"
    p.write_text(f'kind = "sweep"\n[sweep]\nbase = "{ROOT / "cases" / "solitary_small.toml"}"\n'
                 'mode = "list"\naxes = { "time.t_end" = [1.0], "output.plots" = [false] }\n'
                 'outputs = ["run_status", "front_speed"]\n')
    r = run_sweep(load_case(p), tmp_path / "o", workers=1)
    assert r.summary["failed"] == 0
    text = (tmp_path / "o" / "sweep.csv").read_text()
    assert ",ok,end time reached," in text
    # a row cached by an earlier version (status = the run's status) is read as ok
    res = next((tmp_path / "o" / "points").glob("*/result.json"))
    row = json.loads(res.read_text())
    row["status"] = row.pop("run_status")
    res.write_text(json.dumps(row))
    r2 = run_sweep(load_case(p), tmp_path / "o", workers=1, resume=True)
    assert r2.summary["cached"] == 1 and r2.summary["failed"] == 0
    assert ",ok,end time reached," in (tmp_path / "o" / "sweep.csv").read_text()


def test_map_of_categories_and_numbers_with_a_failed_point(tmp_path):
    """map.png: every ok point coloured by its category (or number) also when a point
    failed (a failed point must not turn the map grey), no map for an output no point
    has."""
    from matplotlib.image import imread

    from pft_fem.app.sweep import MAP_COLOURS, plot_map

    axes = {"a.x": [1.0, 2.0], "a.y": [3.0, 4.0]}
    rows = [({"a.x": x, "a.y": y}, "h", {"status": "ok", "fate": f, "rate": float(x * y)})
            for (x, y), f in zip([(1.0, 3.0), (2.0, 3.0), (1.0, 4.0)],
                                 ["decays", "grows", "decays"], strict=True)]
    rows.append(({"a.x": 2.0, "a.y": 4.0}, "h", {"status": "failed", "error": "boom"}))
    img = imread(plot_map(tmp_path / "rate.png", axes, "a.x", "a.y", "rate", rows, "t"))
    colourful = np.abs(img[..., 0] - img[..., 1]) + np.abs(img[..., 1] - img[..., 2]) > 0.3
    assert colourful.sum() > 1000  # the viridis squares and colour bar, not grey
    img = imread(plot_map(tmp_path / "fate.png", axes, "a.x", "a.y", "fate", rows, "t"))[..., :3]
    for c in (MAP_COLOURS["decays"], MAP_COLOURS["grows"]):
        rgb = np.array([int(c[i:i + 2], 16) / 255 for i in (1, 3, 5)])
        assert np.any(np.all(np.abs(img - rgb) < 0.02, axis=-1)), c
    assert plot_map(tmp_path / "none.png", axes, "a.x", "a.y", "absent", rows, "t") is None
    # the colours are the caller's (pft_fem.plots knows no fates)
    from pft_fem.plots.sweep import plot_map as draw

    img = imread(draw(tmp_path / "own.png", axes, "a.x", "a.y", "fate", rows, "t",
                      colours={"grows": "#00ff00"}))[..., :3]
    assert np.any(np.all(np.abs(img - [0.0, 1.0, 0.0]) < 0.02, axis=-1))
    rgb = np.array([int(MAP_COLOURS["grows"][i:i + 2], 16) / 255 for i in (1, 3, 5)])
    assert not np.any(np.all(np.abs(img - rgb) < 0.02, axis=-1))


def test_map_axes_are_checked(tmp_path, capsys):
    (tmp_path / "base.toml").write_text('kind = "steady"\n[steady]\nslope = 0.7\nh = 5.0\n')
    for extra, msg in [('map_y = "steady.slope"', "horizontal axis"),
                       ('map_y = "steady.hh"', "not an axis"),
                       ('map_y = "steady.h"\nmode = "list"', 'mode = "grid"'),
                       ('map_y = "steady.h"\noutputs = ["froude"]\nmap_of = "fate"',
                        "not among outputs")]:
        (tmp_path / "s.toml").write_text(
            'kind = "sweep"\n[sweep]\nbase = "base.toml"\n'
            f'axes = {{ "steady.slope" = [0.7, 0.8], "steady.h" = [5.0, 6.0] }}\n{extra}\n')
        assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]) == 2
        assert msg in capsys.readouterr().err


@pytest.mark.slow  # 6 s
def test_plot_group_separates_the_curves_by_the_chosen_axes_only(tmp_path, capsys,
                                                                monkeypatch):
    """A list sweep whose points also differ in a resolution key: with plot_group the
    curves are one per value of the chosen axes, so each curve has every point of its
    group; a plot_group that is not an axis, or is plot_x, is a clear error."""
    from pft_fem.app.sweep import curve_axes

    axes = {"a.x": [1.0, 2.0, 1.0, 2.0], "a.g": [0.5, 0.5, 2.0, 2.0],
            "a.dx": [0.25, 0.125, 0.25, 0.25]}
    rows = [({k: v[i] for k, v in axes.items()}, "h", {"status": "ok"}) for i in range(4)]
    assert curve_axes(list(axes), "a.x", rows) == ["a.g", "a.dx"]
    assert curve_axes(list(axes), "a.x", rows, ["a.g"]) == ["a.g"]
    assert curve_axes(list(axes), "a.x", rows[:2], ["a.g"]) == []  # a.g does not vary
    (tmp_path / "base.toml").write_text('kind = "steady"\n[steady]\nslope = 0.7\nh = 5.0\n')
    sweep = ('kind = "sweep"\n[sweep]\nbase = "base.toml"\nmode = "list"\n'
             'axes = { "steady.h" = [5.0, 6.0, 5.0, 6.0], "steady.slope" = [0.7, 0.7, 0.8, 0.8],'
             ' "steady.n_elements" = [40, 80, 40, 40] }\noutputs = ["froude"]\n'
             'plot_x = "steady.h"\n')
    for extra, msg in [('plot_group = ["steady.slop"]', "not an axis"),
                       ('plot_group = ["steady.h"]', "horizontal axis"),
                       ('plot_group = "steady.slope"', "must be a list of names")]:
        (tmp_path / "s.toml").write_text(sweep + extra + "\n")
        assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]) == 2
        assert msg in capsys.readouterr().err
    import pft_fem.app.sweep as sweep_module

    seen = []
    real = sweep_module.curve_axes

    def spy(axes_, px, rows_, group=None):
        seen.append(real(axes_, px, rows_, group))
        return seen[-1]

    monkeypatch.setattr(sweep_module, "curve_axes", spy)
    (tmp_path / "s.toml").write_text(sweep + 'plot_group = ["steady.slope"]\n')
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]) == 0
    assert (tmp_path / "o" / "sweep.png").stat().st_size > 0
    assert seen and all(a == ["steady.slope"] for a in seen)  # the plot's curves: by slope


def test_plot_x_may_be_an_output_of_the_points(tmp_path, capsys, monkeypatch):
    """sweep.png against an output (the mass a bump starts with, say) instead of an
    axis: each point is placed at its own value of that output, sorted along it, and
    a point without it is left out (also when it comes first and an output has no value
    anywhere); a plot_x that is neither an axis nor among the outputs, or an output
    with several axes and no plot_group, is a clear error."""
    import pft_fem.plots.sweep as sweep_plots

    rows = [({"a.w": w, "a.g": g}, "h", {"status": "ok", "m": m, "y": 2.0 * m})
            for w, g, m in [(3.0, 1.0, 30.0), (1.0, 1.0, 10.0), (2.0, 1.0, 20.0),
                            (1.0, 2.0, 11.0)]]
    rows.append(({"a.w": 4.0, "a.g": 1.0}, "h", {"status": "failed", "error": "boom"}))
    drawn = []
    monkeypatch.setattr(sweep_plots, "save", lambda fig, path: drawn.append(fig) or path)
    sweep_plots.plot_sweep(tmp_path / "s.png", "m", ["y"], rows, ["a.g"])
    lines = {tuple(ln.get_xdata()): tuple(ln.get_ydata()) for ln in drawn[0].axes[0].lines}
    assert lines == {(10.0, 20.0, 30.0): (20.0, 40.0, 60.0), (11.0,): (22.0,)}
    # a point without the output first, and an output with no value anywhere: drawn
    sweep_plots.plot_sweep(tmp_path / "s.png", "m", ["y", "z"], rows[::-1], ["a.g"])
    monkeypatch.undo()
    (tmp_path / "base.toml").write_text('kind = "steady"\n[steady]\nslope = 0.7\nh = 5.0\n')
    sweep = ('kind = "sweep"\n[sweep]\nbase = "base.toml"\n'
             'axes = { "steady.h" = [5.0, 6.0] }\noutputs = ["froude"]\n')
    two = sweep.replace('"steady.h" = [5.0, 6.0] }',
                        '"steady.h" = [5.0, 6.0], "steady.slope" = [0.7, 0.8] }')
    for text, extra, msg in [(sweep, 'plot_x = "frude"', "neither an axis nor one of outputs"),
                             (two, 'plot_x = "froude"\nmap_y = "steady.h"\n'
                              'plot_group = ["steady.slope"]', "map_y needs plot_x"),
                             (two, 'plot_x = "froude"', "give plot_group")]:
        (tmp_path / "s.toml").write_text(text + extra + "\n")
        assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]) == 2
        err = capsys.readouterr().err
        assert msg in err, err
    (tmp_path / "s.toml").write_text(sweep + 'plot_x = "froude"\n')
    assert main(["run", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "-q"]) == 0
    assert (tmp_path / "o" / "sweep.png").stat().st_size > 0
