"""The benchmark suite's machinery (``benchmarks/run.py``), without running a benchmark:
the list, the interface of every benchmark module, the reference file, and the
comparison that ``--check`` makes."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import benchlib, run  # noqa: E402


def test_list_names_every_benchmark():
    r = subprocess.run([sys.executable, "benchmarks/run.py", "--list"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    listed = [line.split()[0] for line in r.stdout.splitlines() if not line.startswith(" ")]
    assert listed == run.names()
    assert "main_job" in listed


def test_an_unknown_name_is_refused():
    assert run.main(["no_such_benchmark", "--list"]) == 2


@pytest.mark.parametrize("name", run.names())
def test_every_benchmark_has_the_interface(name):
    mod = run.load(name)
    assert mod.NAME == name and mod.DESCRIPTION
    assert callable(mod.run)
    assert mod.FIGURES and all(isinstance(f, benchlib.Figure) for f in mod.FIGURES.values())
    # what the suite promises: seconds are never checked, the checked figures have a
    # tolerance (relative for accuracy figures and speed ratios)
    for f in mod.FIGURES.values():
        assert (f.kind == "seconds") == (f.unit == "s")
        if f.kind in ("accuracy", "ratio"):
            assert 0 < f.rtol < 1
    src = Path(mod.__file__).read_text()
    for line in src.splitlines():
        if line.lstrip().startswith("from pft_fem") and " import " in line:
            names = line.split(" import ", 1)[1].replace("(", "").split(",")
            assert not any(n.strip().startswith("_") for n in names), line


def test_the_main_job_checks_no_time():
    spec = run.load("main_job").FIGURES
    assert spec["wall_s"].kind == "seconds"
    assert {"front_speed", "h_max", "deposit"} <= {k for k, f in spec.items()
                                                   if f.kind == "accuracy"}


def test_the_reference_names_only_known_benchmarks_and_figures():
    doc = json.loads(benchlib.REFERENCE.read_text())
    assert set(doc) <= {"note", "quick", "full"}
    ref = benchlib.read_reference()
    assert ref["quick"], "no quick reference recorded"
    known = set(run.names())
    for mode in ("quick", "full"):
        for name, figures in ref[mode].items():
            assert name in known, (mode, name)
            spec = run.load(name).FIGURES
            assert set(figures) <= set(spec), (mode, name, set(figures) - set(spec))
            for k, v in figures.items():
                assert isinstance(v, float), (mode, name, k)
            required = {k for k, f in spec.items() if not f.optional}
            assert required <= set(figures), (mode, name, required - set(figures))
            entry = doc[mode][name]
            assert {"commit", "date", "machine"} <= set(entry)


SPEC = {"speed": benchlib.accuracy(0.01, "sqrt(gd)"),
        "faster": benchlib.ratio(0.3),
        "roundoff": benchlib.at_most(1e-10),
        "wall_s": benchlib.seconds(),
        "extra": benchlib.accuracy(0.1, optional=True)}
REF = {"speed": 0.88, "faster": 2.0, "roundoff": 1e-14, "wall_s": 60.0}


def _status(figures, ref=REF):
    return {r["figure"]: r["status"] for r in benchlib.compare(figures, ref, SPEC)}


def test_compare_passes_figures_within_their_tolerance():
    st = _status({"speed": 0.884, "faster": 1.5, "roundoff": 3e-12, "wall_s": 600.0})
    assert st == {"speed": "ok", "faster": "ok", "roundoff": "ok", "wall_s": "-", "extra": "-"}


def test_compare_flags_what_left_its_tolerance():
    rows = benchlib.compare({"speed": 0.90, "faster": 1.2, "roundoff": 1e-9, "wall_s": 1.0},
                            REF, SPEC)
    assert benchlib.failed(rows) == ["speed", "faster", "roundoff"]
    speed = rows[0]
    assert math.isclose(speed["deviation"], 0.90 / 0.88 - 1)


def test_compare_flags_a_figure_not_measured():
    st = _status({"speed": math.nan, "faster": 2.0, "roundoff": 0.0})
    assert st["speed"] == "missing" and st["wall_s"] == "missing"
    assert st["extra"] == "-"  # optional


def test_check_exits_naming_the_figure(capsys):
    doc = {"benchmark": "main_job", "error": None,
           "figures": {k: {"value": v} for k, v in {
               "wall_s": 1.0, "front_speed": 0.5, "h_max": 1.0, "deposit": 1.0,
               "t_end": 1000.0, "steps": 1.0, "newton_iterations": 1.0}.items()}}
    ref = {"quick": {"main_job": {"front_speed": 0.88, "h_max": 1.0, "deposit": 1.0,
                                  "t_end": 1000.0}}, "full": {}}
    bad = run.check([doc], quick=True, reference=ref)
    assert bad == ["main_job: front_speed"]
    out = capsys.readouterr().out
    assert "FAIL" in out and "front_speed" in out
    # a benchmark without a reference in its mode is named too
    assert run.check([doc], quick=False, reference=ref) == [
        "main_job: no reference in the full section"]
