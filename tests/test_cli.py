"""Every case in cases/ runs through the CLI; bad input gives one clear error."""

import subprocess
import sys
from pathlib import Path

import pytest

from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
CASES = sorted((ROOT / "cases").rglob("*.toml"))

# Shortening of long cases by case parameters (never by detecting CI).
SHORTEN = {
    "stability": ["stability.check_continuation=2"],
    # the paper's avalanche runs take an hour: run them on a small domain, briefly
    "avalanche": ["avalanche.L=30", "avalanche.Nx=60", "avalanche.Nz=8", "bump.center=8",
                  "bump.width=4", "bump.height=4", "time.t_end=2", "output.interval=1"],
}


def _kind(path):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    with open(path, "rb") as fh:
        return tomllib.load(fh).get("kind")


def short_args(path):
    return SHORTEN.get(_kind(path), []) + EXTRA_SHORTEN.get(path.name, [])


EXTRA_SHORTEN: dict = {
    "solitary_small.toml": ["time.t_end=4"],
    "fig11_point.toml": ["output.plots=true", "avalanche.slope=0.633"],
    "solitary_neighbours.toml": [
        'sweep.axes={"avalanche.slope" = [0.633], "material.mu0" = [2.0], "avalanche.L" = [30.0],'
        ' "avalanche.Nx" = [60], "avalanche.Nz" = [6], "bump.center" = [8.0],'
        ' "bump.width" = [4.0], "time.t_end" = [2.0]}'],
    "fig11_width_vs_angle.toml": [
        'sweep.axes={"avalanche.slope" = [0.633], "material.mu0" = [2.0], "avalanche.L" = [30.0],'
        ' "avalanche.Nx" = [60], "avalanche.Nz" = [6], "bump.center" = [8.0],'
        ' "bump.width" = [4.0], "time.t_end" = [2.0]}'],
}


@pytest.mark.parametrize("case", CASES, ids=lambda p: str(p.relative_to(ROOT / "cases")))
def test_every_case_runs(case, tmp_path, capsys):
    if _kind(case) is None:
        pytest.skip("not a case file (no kind): the figure manifest")
    args = ["run", str(case), "--out", str(tmp_path), "-q"]
    for s in short_args(case):
        args += ["--set", s]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "outputs in" in out
    pngs = list(tmp_path.glob("*.png"))
    csvs = list(tmp_path.glob("*.csv"))
    assert pngs and csvs
    for p in pngs:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _write(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


BAD = [
    ('kind = "steady"\n[steady]\nslope = 0.633\nh_over_hstop = 2\n',
     ["unknown key 'h_over_hstop'", "did you mean 'h_over_h_stop'", "valid keys"]),
    ('kind = "steady"\n[steady]\nslope = "steep"\nh = 10\n', ["[steady] slope must be a number"]),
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
     ["h_over_h_stop values must be >= 1"]),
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
        assert f"kind = '{kind}'" in out
    assert "newton_tol" in out and "stop_when_stationary" in out
