"""The findings registry (cases/paper/findings.toml): its format, the reading of values
from run outputs, the check that fails naming a finding, and the quick check of every
finding with a quick variant (the short settings of the manifest)."""

import csv
import re
from pathlib import Path

import pytest

from pft_fem.app import findings as reg
from pft_fem.app.schema import CaseError
from pft_fem.cli import main

ROOT = Path(__file__).resolve().parents[1]
PAPER_CLAIMS = ROOT.parent / "shared" / "reference" / "paper-claims.md"

ENTRY = """
[[finding]]
id = "a"
topic = "steady"
claims = [1]
where = "Fig. 6"
paper = "h about 5.8"
paper_value = 5.8
answer = "h = {value}"
value = 5.0  # a comment the record keeps
unit = "d"
digits = 3
tolerance = 1e-3
figure = "fig6"
read = { file = "t.csv", column = "h", row = { s = 0.5 } }
verdict = "reproduced"
why = "because"
quick = { value = 1.0, tolerance = 1e-6 }

[[result]]
id = "b"
topic = "steady"
title = "a ratio"
value = 2.5
tolerance = 1e-9
figure = "fig6"
read.x = { file = "t.csv", column = "h", reduce = "max" }
read.y = { file = "t.csv", column = "h", index = 0 }
expr = "x / y"
"""


def _folder(tmp_path):
    out = tmp_path / "out" / "fig6"
    out.mkdir(parents=True)
    (out / "t.csv").write_text("s,h,name\n0.25,2.0,x\n0.5,5.0,y\n0.75,4.0,z\n")
    (out / "s.toml").write_text('[run]\nstatus = "done"\nn = 3\n')
    return out


def test_values_are_read_from_rows_reductions_keys_and_expressions(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text(ENTRY)
    a, b = reg.load_findings(path)
    folder = _folder(tmp_path)
    assert reg.read_value(a, folder) == 5.0
    assert reg.read_value(b, folder) == pytest.approx(5.0 / 2.0)
    f = reg.Finding("c", "result", "steady", "done", "fig6",
                    {"file": "s.toml", "key": "run.status"})
    assert reg.read_value(f, folder) == "done"
    f = reg.Finding("c", "result", "steady", 3, "fig6",
                    {"file": "t.csv", "column": "name", "row": {"h": 4}})
    assert reg.read_value(f, folder) == "z"
    f = reg.Finding("c", "result", "steady", 3, "fig6", {"file": "t.csv", "column": "h",
                                                          "reduce": "count"})
    assert reg.read_value(f, folder) == 3


def test_finite_reductions_skip_nan_and_refuse_all_nan(tmp_path):
    (tmp_path / "n.csv").write_text("a,b\nnan,nan\n2.5,nan\n-1,nan\nnan,nan\n")
    get = lambda col, how: reg.read_value(reg.Finding(  # noqa: E731
        "c", "result", "steady", 0, "fig6", {"file": "n.csv", "column": col, "reduce": how}),
        tmp_path)
    assert get("a", "finite_min") == -1 and get("a", "finite_max") == 2.5
    assert get("a", "finite_count") == 2 and get("b", "finite_count") == 0
    with pytest.raises(CaseError, match="no finite value"):
        get("b", "finite_max")


def test_a_read_that_does_not_match_one_row_says_why(tmp_path):
    folder = _folder(tmp_path)
    many = reg.Finding("c", "result", "steady", 1, "fig6", {"file": "t.csv", "column": "h"})
    with pytest.raises(CaseError, match="3 rows match"):
        reg.read_value(many, folder)
    typo = reg.Finding("c", "result", "steady", 1, "fig6", {"file": "t.csv", "column": "hh"})
    with pytest.raises(CaseError, match="no column 'hh'.*did you mean 'h'"):
        reg.read_value(typo, folder)
    gone = reg.Finding("c", "result", "steady", 1, "fig6", {"file": "u.csv", "column": "h"})
    with pytest.raises(CaseError, match="no such output file"):
        reg.read_value(gone, folder)


@pytest.mark.parametrize("edit, message", [
    (("verdict = \"reproduced\"", "verdict = \"fine\""), "verdict 'fine'; valid: reproduced"),
    (("why = ", "whyy = "), "unknown key 'whyy' \\(did you mean 'why'\\?\\)"),
    (("figure = \"fig6\"", "figure = \"fig66\""), "figure 'fig66' is not in the manifest"),
    (("topic = \"steady\"\nclaims", "topic = \"stedy\"\nclaims"), "topic 'stedy'; valid"),
    (("column = \"h\", row", "colum = \"h\", row"), "unknown read key 'colum'"),
    (("expr = \"x / y\"", "expr = \"x / __import__('os')\""), "is not allowed"),
    (("id = \"b\"", "id = \"a\""), "id 'a' appears twice"),
    (("tolerance = 1e-3\n", ""), "needs tolerance"),
])
def test_a_bad_registry_entry_is_refused_naming_it(tmp_path, edit, message):
    path = tmp_path / "f.toml"
    path.write_text(ENTRY.replace(*edit, 1))
    with pytest.raises(CaseError, match=message):
        reg.load_findings(path)


def test_the_check_fails_naming_the_finding_and_record_writes_the_measured_value(
        tmp_path, capsys):
    path = tmp_path / "f.toml"
    path.write_text(ENTRY.replace("value = 5.0", "value = 5.1"))
    _folder(tmp_path)
    argv = ["reproduce", "--check", "--no-run", "--registry", str(path), "--out",
            str(tmp_path / "out"), "-q"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "check failed: 1 of 2" in err and "a (measured 5, registry 5.1" in err
    with open(tmp_path / "out" / "findings_check.csv") as fh:
        rows = {r["id"]: r for r in csv.DictReader(fh)}
    assert rows["a"]["status"] == "FAILED" and rows["b"]["status"] == "ok"
    assert main(argv[:1] + ["--record"] + argv[2:]) == 0
    text = path.read_text()
    assert "value = 5.0  # a comment the record keeps" not in text  # the value changed ...
    assert re.search(r"(?m)^value = 5\.0$", text) and "paper_value = 5.8" in text  # ... alone
    assert "quick = { value = 1.0" in text
    assert main(argv) == 0
    assert "all 2 finding(s) within their tolerance" in capsys.readouterr().out


@pytest.mark.parametrize("value, digits, unit, text", [
    (5.78171, 3, "d", "5.78 d"), (0.000123456, 2, "", "0.00012"), (-1.9e-7, 2, "1/time",
     "−1.9e-7 1/time"), (212.4, 3, "d^2", "212 d^2"), (3.44, 2, "", "3.4"),
    (32.25, 4, "deg", "32.25°"), (12, 3, "", "12"), ("decays", 3, "", "decays"),
    (0.5, 2, "%", "0.50%")])
def test_values_are_printed_at_their_digits(value, digits, unit, text):
    assert reg.format_value(value, digits, unit) == text


def test_generated_blocks_are_made_from_the_registry_and_the_timings(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text(ENTRY)
    entries = reg.load_findings(path)
    timings = {"time": {"main_job": {"seconds": 204.4}}}
    text = ("x <!-- pft:timing main_job -->old<!-- /pft:timing --> y "
            "<!-- pft:finding a:paper -->?<!-- /pft:finding -->\n"
            "<!-- pft:findings a -->\nold\n<!-- /pft:findings -->\n")
    new = reg.render_blocks(text, entries, timings)
    assert "x <!-- pft:timing main_job -->3 min 24 s<!-- /pft:timing --> y" in new
    assert "<!-- pft:finding a:paper -->5.8 d<!-- /pft:finding -->" in new
    assert "| h about 5.8 (Fig. 6) | h = 5.00 d | reproduced | `pft reproduce --only fig6` |" \
        in new
    assert reg.render_blocks(new, entries, timings) == new
    with pytest.raises(CaseError, match="no timing 'main'"):
        reg.render_blocks("<!-- pft:timing main -->1<!-- /pft:timing -->", entries, timings)


# ---- the shipped registry ------------------------------------------------------------------

def test_the_registry_loads_and_covers_the_papers_statements():
    entries = reg.load_findings()
    found = [f for f in entries if f.table == "finding"]
    covered = {c for f in found for c in f.claims}
    rows = {int(m) for m in re.findall(r"(?m)^\| (\d+) \|", PAPER_CLAIMS.read_text())} \
        if PAPER_CLAIMS.exists() else set(range(1, 24))
    addressed = (set(range(1, 24)) - {22}) & rows  # 22 (the DEM fit) is not addressed
    assert addressed <= covered, f"paper statements without a finding: {addressed - covered}"
    topics = {f.topic for f in found}
    assert topics == set(reg.TOPICS)
    for f in found:
        assert f.verdict in reg.VERDICTS and f.why and "{value}" in f.answer, f.id


@pytest.mark.slow  # 23 s of runs: the default run stays under three minutes without it
def test_every_finding_with_a_quick_variant_holds_on_the_short_settings(tmp_path, capsys):
    """pft reproduce --check --quick: the figures of the quick variants on the manifest's
    short settings, every value against the registry (the full check: --runslow)."""
    assert main(["reproduce", "--check", "--quick", "--out", str(tmp_path), "-q"]) == 0, \
        capsys.readouterr().err
    out = capsys.readouterr().out
    n = sum(1 for f in reg.load_findings() if f.quick is not None)
    assert f"all {n} finding(s) within their tolerance" in out and n >= 10


@pytest.mark.slow  # every figure the findings read, on the full settings (see the docs)
def test_every_finding_holds_on_the_full_settings(tmp_path):
    assert main(["reproduce", "--check", "--out", str(tmp_path), "-q"]) == 0
