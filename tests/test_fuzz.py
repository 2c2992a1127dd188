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
