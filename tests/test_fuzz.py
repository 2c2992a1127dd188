"""Fuzz the case files: every shipped case, every key, hostile values; unknown keys;
garbage bytes.  Each mutation must load (and, for the cheap kinds, run) or stop with
one of the input errors (exit 2) or a solver stop (exit 1): never another exception,
never a hang.  The whole test runs in well under a minute."""

import math
import random
import signal
import time
from pathlib import Path

import pytest

from pft_fem.app.runner import load_case, run_case
from pft_fem.app.schema import CaseError
from pft_fem.avalanche.stepper import SolverStop
from pft_fem.calibration import DataError
from pft_fem.io import OutputError
from pft_fem.nonlinear import ConvergenceError
from pft_fem.params import ParameterError
from pft_fem.steady.thresholds import NoFlowError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
CASES = [p for p in sorted((ROOT / "cases").rglob("*.toml"))
         if "kind" in tomllib.loads(p.read_text())]
INPUT_ERRORS = (CaseError, ParameterError, NoFlowError, DataError, OutputError)
SOLVER_STOPS = (ConvergenceError, SolverStop)
VALUES = ["x", "", True, [1], [], {}, {"a": 1}, math.nan, math.inf, -math.inf, -1, 0, 0.5,
          1e300, -1e300, 1e-300, 10**30, 2**63, "x" * 5000]
PER_MUTATION = 20.0  # seconds: more is a hang
RUN_KINDS = {"steady"}  # kinds cheap enough to run (a second or so)
EXTREME = (1e300, 1e-300, 10**30, 2**63)
MAX_RUNS = 8  # runs of valid mutations with extreme values, one per key


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang


def _keys(raw, prefix=()):
    for k, v in raw.items():
        if isinstance(v, dict):
            yield from _keys(v, prefix + (k,))
        elif k != "include":
            yield prefix + (k,)


def _mutations():
    for case in CASES:
        raw = tomllib.loads(case.read_text())
        for key in _keys(raw):
            for v in VALUES:
                yield case, [(list(key), v)]
        for sec in [k for k, v in raw.items() if isinstance(v, dict)] + ["material"]:
            yield case, [([sec, "zzz_unknown"], 1.0)]
        yield case, [(["zzz_top"], 1)]


def _garbage(tmp_path, rng):
    import shutil

    copy = tmp_path / "cases"
    shutil.copytree(ROOT / "cases", copy)  # a case's includes resolve beside it
    for case in CASES:
        data = bytearray(case.read_bytes())
        for j in range(3):
            d = bytearray(data)
            for _ in range(rng.randint(1, 6)):
                i = rng.randrange(len(d))
                d[i] = rng.randrange(256)
            p = copy / case.relative_to(ROOT / "cases").parent / f"fuzz-{case.stem}-{j}.toml"
            yield case, p, bytes(d)


def _check(fn, what, failures):
    signal.alarm(int(PER_MUTATION))
    t0 = time.perf_counter()
    try:
        fn()
    except INPUT_ERRORS + SOLVER_STOPS:
        pass
    except Hang:
        failures.append(f"{what}: no answer after {PER_MUTATION:g} s")
    except Exception as e:  # a traceback: a bug
        failures.append(f"{what}: {type(e).__name__}: {str(e)[:200]}")
    finally:
        signal.alarm(0)
    return time.perf_counter() - t0


@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="needs SIGALRM")
@pytest.mark.parametrize("every", [5, pytest.param(1, marks=pytest.mark.slow)])
def test_fuzz_case_files(tmp_path, every):
    """Every mutation (slow), or every fifth (the default run)."""
    old = signal.signal(signal.SIGALRM, _alarm)
    failures, n, ran, run_keys, accepted = [], 0, 0, set(), 0
    t0 = time.perf_counter()
    try:
        for i, (case, over) in enumerate(_mutations()):
            if i % every:
                continue
            n += 1
            holder = {}

            def load(case=case, over=over):
                holder["case"] = load_case(case, over)

            _check(load, f"{case.name} {over}", failures)
            c = holder.get("case")
            accepted += c is not None
            (key, value), = over
            if (c is not None and c.kind in RUN_KINDS and ran < MAX_RUNS
                    and value in EXTREME and tuple(key) not in run_keys):
                run_keys.add(tuple(key))
                ran += 1
                _check(lambda c=c, n=n: run_case(c, tmp_path / f"r{n}"),
                       f"run {case.name} {over}", failures)
        rng = random.Random(15)
        for i, (case, p, data) in enumerate(_garbage(tmp_path, rng)):
            if i % every:
                continue
            n += 1
            try:
                p.write_bytes(data)
                _check(lambda p=p: load_case(p), f"garbage bytes in {case.name}", failures)
            finally:
                p.unlink(missing_ok=True)
    finally:
        signal.signal(signal.SIGALRM, old)
    wall = time.perf_counter() - t0
    print(f"fuzz: {n} mutations, {accepted} accepted loads, {ran} runs, {wall:.1f} s")
    assert not failures, "\n".join(failures[:40])
    assert n > 1000 // every
    # neither side may be empty: a loader that refused (or accepted) everything would pass
    # the checks above; valid values (0.5, 1e-300, a 5000-character string, ...) load
    assert accepted > n // 20 and n - accepted > n // 20, (accepted, n)


# -- the files a case reads: devices, FIFOs, folders, garbage, truncated copies ------------

def _path_keys(case):
    """``[(section, key, value)]`` of the path keys a case sets (and its data tables)."""
    from pft_fem.app.registry import SCHEMAS

    out = []
    for sec, keys in SCHEMAS[case.kind].items():
        for k, spec in keys.items():
            v = case.section(sec).get(k) if isinstance(case.section(sec), dict) else None
            if spec.type == "path" and v:
                out.append((sec, k, str(v)))
    for i, d in enumerate(case.section("calibrate").get("data", []) or []):
        out.append(("calibrate", f"data[{i}]", str(d["file"])))
    return out


def _hostile_files(tmp_path, original: Path):
    import os

    fifo = tmp_path / "fifo"
    if not fifo.exists():
        os.mkfifo(fifo)
    yield "/dev/zero", "/dev/zero"
    yield "a FIFO", str(fifo)
    yield "a folder", str(tmp_path)
    yield "an empty file", _write(tmp_path / f"empty{original.suffix}", b"")
    rng = random.Random(original.name)
    data = bytearray(original.read_bytes()) if original.is_file() else bytearray(b"x" * 64)
    yield "garbage", _write(tmp_path / f"garbage{original.suffix}",
                            bytes(rng.randrange(256) for _ in range(len(data) // 4 + 16)))
    yield "a truncated copy", _write(tmp_path / f"cut{original.suffix}",
                                     bytes(data[: len(data) // 2]))
    flipped = bytearray(data)
    for _ in range(8):
        flipped[rng.randrange(len(flipped))] ^= 0xFF
    yield "a copy with bytes changed", _write(tmp_path / f"flip{original.suffix}",
                                              bytes(flipped))


def _write(p: Path, data: bytes) -> str:
    p.write_bytes(data)
    return str(p)


def _use_files(case):
    """Read what the case reads at its start: the problem of the moving-mesh kinds, the
    tables of a calibration (their check), a stability diagram's overlay."""
    from pft_fem.app.builder import build_problem

    if case.kind in ("avalanche", "travelling_wave"):
        build_problem(case)


@pytest.mark.slow  # 26 s: the default run keeps the fuzz of case files (test_fuzz_case_files)
@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="needs SIGALRM")
def test_fuzz_the_files_a_case_reads(tmp_path):
    """Every path a shipped case names, replaced by a device, a FIFO, a folder, an empty
    file, garbage, a truncated copy and a copy with bytes changed: the case loads and
    builds (a changed copy may still be a valid file) or stops with one of the input
    errors; never another exception, never a hang (a FIFO would block a plain read)."""
    import shutil

    old = signal.signal(signal.SIGALRM, _alarm)
    copy = tmp_path / "cases"
    shutil.copytree(ROOT / "cases", copy)
    failures, n, accepted = [], 0, 0
    try:
        for path in [p for p in sorted(copy.rglob("*.toml")) if "kind" in p.read_text()]:
            try:
                case = load_case(path)
            except INPUT_ERRORS:
                continue
            for sec, key, value in _path_keys(case):
                original = Path(value) if Path(value).is_absolute() else path.parent / value
                for what, bad in _hostile_files(tmp_path, original):
                    n += 1
                    if key.startswith("data["):
                        shutil.copy(bad, original) if Path(bad).is_file() else None
                        target = original if Path(bad).is_file() else None
                        if target is None:
                            continue
                        over = []
                    else:
                        over = [f"{sec}.{key}={bad!r}"]
                    holder = {}

                    def use(path=path, over=over):
                        c = load_case(path, over)
                        _use_files(c)
                        holder["ok"] = True

                    _check(use, f"{path.name} {sec}.{key} = {what}", failures)
                    accepted += holder.get("ok", False)
                    if key.startswith("data["):
                        shutil.copy(ROOT / "cases" / original.relative_to(copy), original)
    finally:
        signal.signal(signal.SIGALRM, old)
    print(f"file fuzz: {n} files, {accepted} accepted")
    assert not failures, "\n".join(failures[:40])
    assert n > 50 and 0 < accepted < n, (n, accepted)


# -- joint inconsistency: values valid one by one, set relative to each other -------------

JOINT_FACTORS = (0.0, 0.5, 1.0, 1.0001, 2.0, -1.0)


def _numeric_keys(case):
    """``{"section.key": value}`` of the numbers (not booleans) a case resolves to."""
    out = {}
    for sec, keys in case.resolved().items():
        if isinstance(keys, dict):
            out.update({f"{sec}.{k}": v for k, v in keys.items() if isinstance(v, (int, float))
                        and not isinstance(v, bool) and math.isfinite(v)})
    return out


def _joint_mutations(rng, count):
    """Pairs of a case's numbers set relative to each other (a := b * factor): a bump
    centre at the domain's end, a width of one column, k_min = k_max, a depth at a
    threshold, ... each value valid alone."""
    cases = []
    for p in CASES:
        try:
            c = load_case(p)
        except INPUT_ERRORS:
            continue
        if c.kind in ("avalanche", "dispersion", "steady", "flow_rule", "stability_diagram"):
            keys = _numeric_keys(c)
            if len(keys) > 1:
                cases.append((p, keys))
    for _ in range(count):
        p, keys = rng.choice(cases)
        a, b = rng.sample(sorted(keys), 2)
        f = rng.choice(JOINT_FACTORS)
        value = keys[b] * f
        if isinstance(keys[a], int) and not isinstance(keys[a], bool):
            value = int(round(value))
        yield p, f"{a}={value!r}"


@pytest.mark.skipif(not hasattr(signal, "SIGALRM"), reason="needs SIGALRM")
@pytest.mark.parametrize("count", [40, pytest.param(200, marks=pytest.mark.slow)])
def test_fuzz_joint_inconsistency(count):
    """Each joint mutation loads and builds what the run starts from (the mesh, the
    problem and its initial state of a moving-mesh case) or stops with one input error
    of one line; never another exception, never a hang.  Both outcomes must occur."""
    old = signal.signal(signal.SIGALRM, _alarm)
    failures, n, accepted = [], 0, 0
    try:
        for p, over in _joint_mutations(random.Random(33), count):
            n += 1
            signal.alarm(int(PER_MUTATION))
            try:
                _use_files(load_case(p, [over]))
                accepted += 1
            except INPUT_ERRORS as e:
                if "\n" in str(e).strip() or not str(e).strip():
                    failures.append(f"{p.name} {over}: not one line: {str(e)[:300]!r}")
            except Hang:
                failures.append(f"{p.name} {over}: no answer after {PER_MUTATION:g} s")
            except Exception as e:  # a traceback: a bug
                failures.append(f"{p.name} {over}: {type(e).__name__}: {str(e)[:200]}")
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    print(f"joint fuzz: {n} mutations, {accepted} accepted")
    assert not failures, "\n".join(failures[:40])
    assert n == count and n // 10 < accepted < n - n // 10, (n, accepted)


# -- contents changed between runs: the cache and resume compare contents ----------------

BASE = 'kind = "steady"\n[steady]\nslope = 0.633\nh = 10.0\neigenvalue = false\n'
CONTENT_MUTATIONS = {  # name: the base case's new text
    "a comment added": "# a note\n" + BASE,
    "h changed": BASE.replace("h = 10.0", "h = 11.0"),
    "the same value written otherwise": BASE.replace("h = 10.0", "h = 1e1"),
    "a material section added": BASE + "[material]\nA = 5.0\n",
}


def _numbers(folder):
    import csv

    with open(folder / "sweep.csv") as fh:
        rows = [r for r in csv.DictReader(fh)]
    return [{k: v for k, v in r.items() if k not in ("point", "hash", "error",
                                                     "wall_seconds_point")} for r in rows]


@pytest.mark.slow  # 6 s
def test_fuzz_contents_changed_between_runs(tmp_path):
    """The base case of a sweep rewritten between runs of one folder (a comment, a new
    value, a section added, the same value written otherwise): the rerun's table equals
    that of a fresh sweep of the changed case: a point is taken from the cache only if
    it is the same computation, and no stale number survives a changed input."""
    sweep = ('kind = "sweep"\n[sweep]\nbase = "base.toml"\nworkers = 1\n'
             'axes = { "steady.degree" = [2] }\noutputs = ["flux", "froude"]\n')
    (tmp_path / "s.toml").write_text(sweep)
    reused, cached = tmp_path / "reused", 0
    for i, (what, text) in enumerate(CONTENT_MUTATIONS.items()):
        (tmp_path / "base.toml").write_text(text)
        res = run_case(load_case(tmp_path / "s.toml"), reused, resume=i > 0)
        cached += res.summary["cached"]
        fresh = run_case(load_case(tmp_path / "s.toml"), tmp_path / f"fresh{i}")
        assert fresh.summary["cached"] == 0
        assert _numbers(reused) == _numbers(tmp_path / f"fresh{i}"), what
    # the same computation is found again (same text: cached), a change recomputed
    (tmp_path / "base.toml").write_text(CONTENT_MUTATIONS["a material section added"])
    assert run_case(load_case(tmp_path / "s.toml"), reused, resume=True).summary["cached"] == 1
