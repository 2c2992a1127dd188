"""Run the benchmarks, write their figures, and check them against the reference.

    python benchmarks/run.py [NAME ...] [--quick] [--check] [--list] [--save-reference]

Each benchmark is a module of ``benchmarks/suite/`` with ``NAME``, ``DESCRIPTION``,
``FIGURES`` (name -> kind, unit and tolerance, see ``benchmarks/benchlib.py``) and
``run(quick) -> {figure: value}``.  Without NAMEs every benchmark runs, one after the
other, in this process.  Each writes ``benchmarks/results/NAME.json`` (``NAME.quick.json``
with ``--quick``): the figures with their units and kinds, the machine (cores, cpu,
platform, python), the git commit, the date and the load average before and after.

``--check`` compares the figures with those of ``benchmarks/results/reference.json``
(the section of the same mode, quick or full): accuracy figures and speed ratios
within their relative tolerance, bounded figures below their bound; wall times are
recorded and never checked.  It prints one table and exits with 1 naming every figure
that left its tolerance or was not measured (and every benchmark that failed).
``--save-reference`` writes this run's figures as the reference of its mode.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import benchlib  # noqa: E402

SUITE = ROOT / "benchmarks" / "suite"
INTERFACE = ("NAME", "DESCRIPTION", "FIGURES", "run")


def names() -> list[str]:
    return sorted(p.stem for p in SUITE.glob("*.py") if not p.stem.startswith("_"))


def load(name: str):
    mod = importlib.import_module(f"benchmarks.suite.{name}")
    missing = [a for a in INTERFACE if not hasattr(mod, a)]
    if missing:
        raise SystemExit(f"benchmarks/suite/{name}.py lacks {', '.join(missing)}")
    if mod.NAME != name:
        raise SystemExit(f"benchmarks/suite/{name}.py: NAME is {mod.NAME!r}")
    return mod


def measure(mod, quick: bool) -> dict:
    """Run one benchmark; the results document (``error`` set if it failed)."""
    doc = {"benchmark": mod.NAME, "description": mod.DESCRIPTION, "quick": quick,
           "machine": benchlib.machine(), "commit": benchlib.commit(),
           "date": benchlib.now(), "load_before": benchlib.load()}
    t0 = time.perf_counter()
    try:
        values = mod.run(quick)
        error = None
    except Exception as e:  # one benchmark's failure does not stop the others
        traceback.print_exc()
        values, error = {}, f"{type(e).__name__}: {e}"
    doc["wall_seconds"] = round(time.perf_counter() - t0, 2)
    doc["load_after"] = benchlib.load()
    unknown = sorted(set(values) - set(mod.FIGURES))
    if unknown and error is None:
        error = f"figures not declared in FIGURES: {', '.join(unknown)}"
    doc["error"] = error
    doc["figures"] = {k: {"value": float(values[k]), "unit": f.unit, "kind": f.kind}
                      for k, f in mod.FIGURES.items() if k in values}
    return doc


def save_reference(docs: list[dict], quick: bool, path: Path = benchlib.REFERENCE):
    ref = json.loads(path.read_text()) if path.exists() else {}
    ref.setdefault("note", "reference figures of python benchmarks/run.py, written by "
                           "--save-reference from a real run; tolerances are in the "
                           "benchmarks' FIGURES")
    mode = "quick" if quick else "full"
    section = ref.setdefault(mode, {})
    for doc in docs:
        if doc["error"] is None:
            section[doc["benchmark"]] = {k: doc[k] for k in (
                "commit", "date", "machine", "load_before", "load_after", "wall_seconds",
                "figures")}
    ref[mode] = dict(sorted(section.items()))
    benchlib.write_json(path, {"note": ref["note"],
                               **{m: ref[m] for m in ("quick", "full") if m in ref}})


def check(docs: list[dict], quick: bool, reference: dict | None = None) -> list[str]:
    """Print the comparison table; the failures (``benchmark: figure``)."""
    reference = benchlib.read_reference() if reference is None else reference
    mode = "quick" if quick else "full"
    print(f"\ncheck against {benchlib.REFERENCE.relative_to(ROOT)} [{mode}]")
    print(benchlib.TABLE_HEAD)
    bad = []
    for doc in docs:
        name = doc["benchmark"]
        if doc["error"]:
            print(f"{name:<16} FAILED: {doc['error']}")
            bad.append(f"{name}: failed")
            continue
        ref = reference.get(mode, {}).get(name)
        spec = load(name).FIGURES
        values = {k: v["value"] for k, v in doc["figures"].items()}
        rows = benchlib.compare(values, ref, spec)
        print(benchlib.table(name, rows))
        if ref is None:
            bad.append(f"{name}: no reference in the {mode} section")
        bad += [f"{name}: {f}" for f in benchlib.failed(rows)]
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", metavar="NAME", help="benchmarks to run (default all)")
    ap.add_argument("--quick", action="store_true", help="short settings (minutes in all)")
    ap.add_argument("--check", action="store_true",
                    help="compare with benchmarks/results/reference.json; exit 1 on a miss")
    ap.add_argument("--list", action="store_true", help="list the benchmarks and their figures")
    ap.add_argument("--save-reference", action="store_true",
                    help="write this run's figures as the reference of its mode")
    args = ap.parse_args(argv)
    all_names = names()
    unknown = [n for n in args.names if n not in all_names]
    if unknown:
        print(f"unknown benchmark {unknown[0]!r}; valid: {', '.join(all_names)}", file=sys.stderr)
        return 2
    chosen = args.names or all_names
    if args.list:
        for n in chosen:
            mod = load(n)
            print(f"{n:<16} {mod.DESCRIPTION}")
            for k, f in mod.FIGURES.items():
                unit = f" [{f.unit}]" if f.unit else ""
                print(f"    {k:<34} {f.kind:<8} {f.tolerance:<12} {f.doc}{unit}")
        return 0
    from pft_fem.threads import keep_freed_memory, limit_blas_threads

    limit_blas_threads()  # as `pft run` does (PFT_BLAS_THREADS, default 1)
    keep_freed_memory()  # as `pft run` does (PFT_MALLOC_TUNE, default 1)
    docs = []
    for n in chosen:
        mod = load(n)
        print(f"{n}: {mod.DESCRIPTION} ...", flush=True)
        doc = measure(mod, args.quick)
        path = benchlib.result_path(n, args.quick)
        benchlib.write_json(path, doc)
        state = f"failed: {doc['error']}" if doc["error"] else "done"
        print(f"  {state} in {doc['wall_seconds']:.1f} s (load {doc['load_before']} -> "
              f"{doc['load_after']}); {path.relative_to(ROOT)}", flush=True)
        docs.append(doc)
    if args.save_reference:
        save_reference(docs, args.quick)
        print(f"reference written: {benchlib.REFERENCE.relative_to(ROOT)}")
    if args.check:
        bad = check(docs, args.quick)
        if bad:
            print("\noutside the tolerance or not measured:\n  " + "\n  ".join(bad))
            return 1
        print("\nevery checked figure within its tolerance")
    elif any(d["error"] for d in docs):
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
