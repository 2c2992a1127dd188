"""The times the README and the docs quote, measured here and written to
``benchmarks/results/timings.toml`` with the machine they ran on.

    python benchmarks/timings.py [KEY ...] [--list] [--reproduction DIR] [--out FILE]

Each KEY is one command run in a fresh process from the clone's root, as a user runs it
(``--list`` shows them); without KEYs every key but ``install`` and ``reproduce_full``
is measured.  ``reproduce_full`` is not run here (it takes an hour or more): with
``--reproduction DIR`` it is read from the wall times that ``pft reproduce --check``
recorded in the ``provenance.toml`` of every figure of DIR (default out/reproduction),
plus the check itself.  Keys measured before and not measured now keep their entry.

Every entry records the seconds, the command and its exit code, the git commit, the
date and the load average of the machine before and after (a busy machine is slower:
the docs say the times are for the machine recorded here, 2 cores).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.benchlib import machine  # noqa: E402  (one description of the machine)

PY = sys.executable
COMMANDS = {  # key: (what, command)
    "main_job": ("the main job, pft run cases/solitary_32deg_open.toml",
                 [PY, "-m", "pft_fem", "run", "cases/solitary_32deg_open.toml", "--out",
                  "{tmp}/main", "-q"]),
    "first_look": ("the first look, pft run cases/solitary_small.toml",
                   [PY, "-m", "pft_fem", "run", "cases/solitary_small.toml", "--out",
                    "{tmp}/small", "-q"]),
    "tests_default": ("the default test run, python -m pytest -q",
                      [PY, "-m", "pytest", "-q", "-p", "no:cacheprovider"]),
    "tests_fast": ("the fast tier, python -m pytest -q -m fast",
                   [PY, "-m", "pytest", "-q", "-m", "fast", "-p", "no:cacheprovider"]),
    "reproduce_check_quick": ("pft reproduce --check --quick",
                              [PY, "-m", "pft_fem", "reproduce", "--check", "--quick",
                               "--out", "{tmp}/quick", "-q"]),
    "docs_build": ("the documentation site without the gallery's runs",
                   [PY, "-m", "sphinx", "-W", "-q", "-b", "html", "-D", "pft_gallery_run=0",
                    "docs", "{tmp}/html"]),
    "install": ("python3 -m venv .venv && .venv/bin/pip install -q . (a new venv)",
                None),
}
DEFAULT = [k for k in COMMANDS if k not in ("install",)]


def commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                       capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else ""


def _load():
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return -1.0


def run_one(key: str, tmp: Path) -> dict:
    what, cmd = COMMANDS[key]
    if key == "install":
        venv = tmp / "venv"
        cmd = ["bash", "-c", f"python3 -m venv {venv} && {venv}/bin/pip install -q ."]
    cmd = [c.replace("{tmp}", str(tmp)) for c in cmd]
    env = dict(os.environ, MPLBACKEND="Agg")
    before = _load()
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if r.returncode != 0:  # timed all the same; the entry says it failed
        tail = (r.stdout + r.stderr)[-1500:]
        print(f"  warning: {key} exited with {r.returncode}:\n{tail}", flush=True)
    return {"what": what, "seconds": round(seconds, 1), "command": " ".join(
        c.replace(str(tmp), "TMP").replace(PY, "python") for c in cmd),
        "exit_code": r.returncode, "load_before": before, "load_after": _load()}


def from_reproduction(folder: Path) -> dict:
    """The full reproduction's time: the wall times its figures' provenance.toml hold."""
    from pft_fem.app.findings import load_findings

    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    figures = sorted({f.figure for f in load_findings()})
    total, parts = 0.0, {}
    for fid in figures:
        prov = folder / fid / "provenance.toml"
        if not prov.exists():
            raise SystemExit(f"{prov}: missing (run pft reproduce --check first)")
        doc = tomllib.loads(prov.read_text())
        # a resumed figure: the wall time of every segment ([[earlier_segment]])
        wall = float(doc["run"]["wall_seconds"]) + sum(
            float(s.get("wall_seconds") or 0.0) for s in doc.get("earlier_segment", []))
        parts[fid] = round(float(wall), 1)
        total += float(wall)
    return {"what": "pft reproduce --check (every figure the findings read, one after the "
                    "other, then the check)",
            "seconds": round(total, 1), "command": "pft reproduce --check",
            "figures": parts, "load_before": -1.0, "load_after": -1.0}


def write(path: Path, entries: dict):
    import tomli_w

    from pft_fem.io import atomic_write

    old = {}
    if path.exists():
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib
        old = tomllib.loads(path.read_text()).get("time", {})
    old.update(entries)
    doc = {"note": "written by python benchmarks/timings.py; seconds of wall time on the "
                   "machine below",
           "machine": machine(), "time": dict(sorted(old.items()))}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as fh:
        tomli_w.dump(doc, fh)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("keys", nargs="*", help=f"what to time (default: {', '.join(DEFAULT)})")
    p.add_argument("--list", action="store_true", help="list the keys and their commands")
    p.add_argument("--reproduction", metavar="DIR", nargs="?", const="out/reproduction",
                   help="also read reproduce_full from DIR's provenance files")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "timings.toml"))
    args = p.parse_args(argv)
    if args.list:
        for k, (what, _cmd) in COMMANDS.items():
            print(f"{k:<22} {what}")
        return 0
    unknown = [k for k in args.keys if k not in COMMANDS]
    if unknown:
        raise SystemExit(f"unknown key {unknown[0]!r}; valid: {', '.join(COMMANDS)}")
    keys = args.keys or ([] if args.reproduction else DEFAULT)
    stamp = {"commit": commit(), "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")}
    entries = {}
    tmp = Path(tempfile.mkdtemp(prefix="pft-timings-"))
    # each key as soon as it is measured, into a file beside the timings: the tests timed
    # after it read the timings as they were (their README check would fail on a
    # half-updated file); a killed run leaves what it measured there
    partial = Path(str(args.out) + ".partial")
    if partial.exists():
        partial.unlink()
    try:
        for key in keys:
            print(f"{key}: {COMMANDS[key][0]} ...", flush=True)
            entries[key] = {**run_one(key, tmp), **stamp}
            e = entries[key]
            print(f"  {e['seconds']:.1f} s (load {e['load_before']} -> {e['load_after']})",
                  flush=True)
            write(partial, {key: e})
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.reproduction:
        entries["reproduce_full"] = {**from_reproduction(ROOT / args.reproduction), **stamp}
        print(f"reproduce_full: {entries['reproduce_full']['seconds']:.1f} s")
    write(Path(args.out), entries)
    if partial.exists():
        partial.unlink()
    m = machine()
    print(f"written: {args.out} ({m['cores']} cores, {m['cpu']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
