"""Sizes that cannot finish are refused before anything is built, with the figure and
the key: a dispersion analysis's dense depth operators, a moving mesh's elements."""

from pathlib import Path

import pytest
from clihelp import cli, one_clear_line

CASES = Path(__file__).resolve().parents[1] / "cases"


@pytest.mark.parametrize("case, over, fragments", [
    ("dispersion_32deg.toml", ["dispersion.n_elements=100000"],
     ["n_elements = 100000 is out of range: valid range is [0, 2000]"]),
    ("dispersion_32deg.toml", ["dispersion.h_over_h_stop=1000"],
     ["the deepest profile (5782 grains) needs 23,127 depth elements", "limit of 2,000"]),
    ("paper/dispersion_32deg_depths.toml", ["dispersion.scan_h_over_h_stop=[1.01, 1000.0]"],
     ["the deepest profile (5782 grains)"]),
    ("solitary_small.toml", ["avalanche.Nx=2000", "avalanche.Nz=101"],
     ["Nx = 2000, Nz = 101, cells = 'tri' give 404,000 elements", "limit of 200,000"]),
    ("solitary_small.toml", ["avalanche.Nx=2000", "avalanche.Nz=101", 'avalanche.cells="quad"'],
     ["give 202,000 elements"]),
    ("steady_32deg.toml", ["steady.n_elements=1"],
     ["[steady] n_elements = 1: give 0 (automatic) or 2 to 200000"]),
    ("fig7_flow_rule.toml", ["flow_rule.n_elements=1"], ["[flow_rule] n_elements = 1"]),
    ("dispersion_32deg.toml", ["dispersion.n_elements=1"],
     ["[dispersion] n_elements = 1: give 0 (automatic) or 2 to 2000"]),
    ("steady_32deg.toml", ["scales.l_over_d=1e-300"],  # (a singular profile matrix)
     ["[scales] l_over_d = 1e-300 is out of range: valid range is [0.001, 1000]"]),
])
def test_a_size_that_cannot_finish_is_refused(case, over, fragments, tmp_path, capsys):
    args = ["run", str(CASES / case), "--out", str(tmp_path / "o"), "-q"]
    for o in over:
        args += ["--set", o]
    rc, _, err = cli(args, capsys)
    one_clear_line(err, fragments)
    assert rc == 2
    assert not (tmp_path / "o").exists()  # refused before the run folder is made
