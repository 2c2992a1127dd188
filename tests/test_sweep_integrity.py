"""A sweep's points and plots against what its cases and files really are: a file that
changes while a point runs is not cached under the old contents, points equal however
their numbers are written are one point, an axis over the includes is refused, plot_y
names outputs the points give, and an axis of names plots."""

import csv

import pytest
from clihelp import cli, one_clear_line

from pft_fem.app import runner
from pft_fem.app.runner import load_case, run_case

STEADY = 'kind = "steady"\n[steady]\nslope = 0.633\nh = 10.0\neigenvalue = false\n'
STABILITY = ('kind = "stability"\n[stability]\nangles_deg = [33.0, 35.0]\n'
             'method = "quadrature"\ncheck_continuation = 0\ndata = "data.csv"\n')


def _sweep(tmp, axes, extra=""):
    (tmp / "s.toml").write_text('kind = "sweep"\n[sweep]\nbase = "base.toml"\nworkers = 1\n'
                                f"axes = {axes}\n{extra}")
    return tmp / "s.toml"


def _rows(folder):
    with open(folder / "sweep.csv") as fh:
        return list(csv.DictReader(fh))


def test_a_file_changed_while_a_point_runs_is_not_cached(tmp_path, monkeypatch):
    (tmp_path / "base.toml").write_text(STABILITY)
    data = tmp_path / "data.csv"
    data.write_text("angle_deg,h_stop\n33.0,5.0\n")
    s = _sweep(tmp_path, '{ "material.A" = [5.5, 6.0] }')
    real = runner.run_point

    def changing(raw, base_path, folder):  # the data file is edited during the first point
        row = real(raw, base_path, folder)
        if not (tmp_path / "edited").exists():
            (tmp_path / "edited").touch()
            data.write_text("angle_deg,h_stop\n33.0,6.0\n")
        return row

    monkeypatch.setattr(runner, "run_point", changing)
    res = run_case(load_case(s), tmp_path / "o")
    rows = _rows(tmp_path / "o")
    # both: the second point's key was made from the file as it was when the sweep began
    assert [r["status"] for r in rows] == ["failed", "failed"], rows
    assert all("changed while it ran" in r["error"] for r in rows)
    monkeypatch.setattr(runner, "run_point", real)
    again = run_case(load_case(s), tmp_path / "o", resume=True)  # computed on the new file
    assert (res.summary["failed"], again.summary["cached"], again.summary["failed"]) == \
        (2, 0, 0)
    third = run_case(load_case(s), tmp_path / "o", resume=True)
    assert third.summary["cached"] == 2


def test_points_equal_however_written_are_one_point(tmp_path, capsys):
    (tmp_path / "base.toml").write_text(STEADY)
    for axes in ('{ "steady.h" = [10, 10.0] }', '{ "steady.h" = [10.0, 12.0], '
                 '"material.A" = [0.0, -0.0] }'):
        s = _sweep(tmp_path, axes)
        rc, _, err = cli(["run", str(s), "--out", str(tmp_path / "o"), "-q"], capsys)
        one_clear_line(err, ["are the same case"])
        assert rc == 2


def test_an_axis_over_the_includes_is_refused(tmp_path, capsys):
    (tmp_path / "base.toml").write_text(STEADY)
    s = _sweep(tmp_path, '{ "include.x" = ["a.toml"] }')
    rc, _, err = cli(["run", str(s), "--out", str(tmp_path / "o"), "-q"], capsys)
    one_clear_line(err, ["axis 'include.x'", "includes are the base case's"])
    assert rc == 2


def test_plot_y_naming_no_output_is_refused(tmp_path, capsys):
    (tmp_path / "base.toml").write_text(STEADY)
    s = _sweep(tmp_path, '{ "steady.h" = [10.0] }', 'plot_y = ["fluxx"]\n')
    rc, _, err = cli(["run", str(s), "--out", str(tmp_path / "o"), "-q"], capsys)
    one_clear_line(err, ["[sweep] plot_y: 'fluxx' is not in the summary", "'flux'"])
    assert rc == 2


@pytest.mark.slow  # 4 s
def test_an_axis_of_names_plots(tmp_path, capsys):
    """The branches as an axis, with the default outputs (h_start = inf has no finite
    value): the plot has the names on its axis."""
    (tmp_path / "base.toml").write_text(STEADY.replace("h = 10.0", "h = 7.0"))
    s = _sweep(tmp_path, '{ "steady.branch" = ["fluidized", "weak"] }')
    rc, _, err = cli(["run", str(s), "--out", str(tmp_path / "o"), "-q"], capsys)
    assert rc == 0, err
    assert (tmp_path / "o" / "sweep.png").stat().st_size > 1000
    assert [r["status"] for r in _rows(tmp_path / "o")] == ["ok", "ok"]
