"""pft reproduce: every figure of the manifest regenerates on its short setting."""

from pathlib import Path

import pytest

from pft_fem.app.reproduce import read_manifest
from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_manifest_lists_every_paper_figure():
    ids = {f["id"] for f in read_manifest()}
    assert {"fig6", "fig7", "fig8", "fig9", "fig10b_mu2", "fig10b_mu05", "fig11"} <= ids
    for f in read_manifest():
        assert f["case_path"].exists(), f["case"]


def _check_figures(out, ids):
    from test_cli import FIGURES, _kind

    for f in read_manifest():
        if f["id"] not in ids:
            continue
        folder = out / f["id"]
        assert list(folder.glob("*.png")), f["id"]
        assert list(folder.glob("*.csv")), f["id"]
        # a computed figure of each, against an independent value (as for every case)
        check = FIGURES.get(f["case_path"].name) or FIGURES[_kind(f["case_path"])]
        check(folder)


def test_reproduce_quick_runs_the_chain(tmp_path, capsys):
    """Two figures of two kinds through pft reproduce --quick (every case also runs
    on its short settings in tests/test_cli.py; the whole manifest is the slow test)."""
    ids = ["fig6", "dispersion"]  # two kinds; every case runs in test_cli
    assert main(["reproduce", "--quick", "--only", *ids, "--out", str(tmp_path), "-q"]) == 0
    _check_figures(tmp_path, ids)
    text = (tmp_path / "reproduction_summary.md").read_text()
    assert "Fig. 6" in text and "smoke-test" in text and "Fig. 11" not in text
    assert main(["reproduce", "--quick", "--only", "fig99", "--out", str(tmp_path)]) == 2
    assert "unknown figure id" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_quick_regenerates_every_figure(tmp_path):
    assert main(["reproduce", "--quick", "--out", str(tmp_path), "-q"]) == 0
    _check_figures(tmp_path, {f["id"] for f in read_manifest()})
    text = (tmp_path / "reproduction_summary.md").read_text()
    assert "Fig. 11" in text and "smoke-test" in text


def test_reproduce_runs_an_edited_figure_of_a_kind_without_checkpoints_again(tmp_path):
    """A steady figure whose case changed since the last pft reproduce is run again
    (nothing to continue), not refused as a changed --resume."""
    case = tmp_path / "c.toml"
    (tmp_path / "m.toml").write_text('[[figure]]\nid = "s"\ntitle = "s"\ncase = "c.toml"\n')
    out = tmp_path / "out"
    froude = []
    for h in (2.0, 3.0):
        case.write_text(f'kind = "steady"\n[steady]\nslope = 0.7\nh_over_h_stop = {h}\n')
        assert main(["reproduce", "--manifest", str(tmp_path / "m.toml"), "--out", str(out),
                     "-q"]) == 0
        with open(out / "s" / "profile.csv") as fh:
            froude.append(fh.read())
    assert froude[0] != froude[1]
