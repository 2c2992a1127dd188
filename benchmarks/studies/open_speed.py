"""Speed of the open-bed avalanche at a stated accuracy of the front speed (prints figures).

    python benchmarks/studies/open_speed.py [--out DIR (out/open_speed)] [--t-end 1000]
                                            [--fd-window 10] [--reference DIR]
                                            [--no-baseline] [--no-fd]

All in one run, one job at a time:

1. **Open graded run, speed settings**: ``cases/solitary_32deg_open.toml`` (the paper's
   material, slope and bump on a fresh bed at h_stop, the frame following the front)
   with columns of 0.25 grains at the front (growing to 2 away from it, 663 columns),
   20 levels instead of 50, ``rtol = atol = 1e-2`` (the periodic paper case's
   tolerance) and ``newton_tol = 1e-3`` (a tenth of it), to ``--t-end`` through
   ``pft run`` in this process (outputs every 10 time units, plots and checkpoints as a
   user gets them; no VTU series; no stop at stationarity).  Wall time, wall time per time unit.
2. **The shipped open case** (50 levels, ``rtol = 3e-3``) to the same time: its wall time
   and front speed (the accuracy of the speed settings against it).
3. **Baseline in the same process**: the shipped case with the factorization of the
   previous release (SuperLU's MMD ordering on A^T + A instead of the column-by-column
   band), and the ratio of wall times (``--no-baseline`` skips it).
4. **Periodic uniform run**: ``cases/solitary_32deg.toml`` (800 x 50 P1, the periodic
   domain of the paper), t = 0-200 (before its first lap): wall time per time unit.
5. **Explicit finite differences**: ``benchmarks/studies/fd_reference.py`` (an independent numpy
   code of the same equations, Heun, one core) on the cheapest grid measured to give the
   front speed to 0.2 % of its converged value (800 x 25, dt = 0.004; see
   ``fd_reference_results.txt``), the paper's surface condition, every column integrated,
   over t = 0 - ``--fd-window``: the time loop's wall time per time unit (constant for a
   fixed explicit step; its start-up is not counted), extrapolated to ``--t-end``
   (``--no-fd`` skips it).

The periodic and the open runs are compared per time unit over different windows
(0-200 before the periodic run's lap, 0-1000 open): the open figure spreads its start-up
and its transient over five times as many time units.

Front speeds are least-squares slopes of the lab-frame front position over t = 100-200,
200-500 and 500-1000.  ``--reference`` names the output folder of a finer run of the same
case (e.g. ``pft run cases/solitary_32deg_open.toml --out REF --set time.t_end=1000 --set
avalanche.dx_front=0.125 --set avalanche.dx_far=0.5 --set time.rtol=1e-3 --set
time.atol=1e-3 --set time.dt_max=2``): the speeds of 1 and 2 are then given relative to
its speeds.  Runs already in ``--out`` are not reused: every figure is measured anew.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
OPEN = ROOT / "cases" / "solitary_32deg_open.toml"
PERIODIC = ROOT / "cases" / "solitary_32deg.toml"
SPEED_SETTINGS = ["avalanche.dx_front=0.25", "avalanche.Nz=20", "time.rtol=1e-2",
                  "time.atol=1e-2", "time.newton_tol=1e-3"]
WINDOWS = ((100.0, 200.0), (200.0, 500.0), (500.0, 1000.0))


def pft_run(case: Path, out: Path, t_end: float, settings=(), factorize=None) -> float:
    """``pft run`` in this process (its output swallowed); the wall time in seconds.
    ``factorize`` replaces the stepper's choice of sparse LU (the baseline)."""
    from pft_fem.avalanche import stepper
    from pft_fem.cli import main

    argv = ["run", str(case), "--out", str(out), "--overwrite", "-q",
            "--set", f"time.t_end={t_end}", "--set", "output.vtu_every=0",
            "--set", "wave.stop_when_stationary=false"]
    for s in settings:
        argv += ["--set", s]
    keep = stepper.TimeStepper.__dict__["_factorizer"]  # the staticmethod itself
    if factorize is not None:
        stepper.TimeStepper._factorizer = staticmethod(lambda problem: factorize)
    try:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            code = main(argv)
        wall = time.perf_counter() - t0
    finally:
        stepper.TimeStepper._factorizer = keep
    if code:
        raise SystemExit(f"pft run {case.name} failed (exit {code}); see {out}/run.log")
    return wall


def speeds(out: Path) -> dict:
    ts = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    res = {}
    for a, b in WINDOWS:
        w = (ts["t"] >= a) & (ts["t"] <= b)
        if np.count_nonzero(w) > 2:
            res[(a, b)] = float(np.polyfit(ts["t"][w], ts["x_front"][w], 1)[0])
    return res


def fd_per_time_unit(window: float, out: Path) -> float:
    """Seconds per time unit of the FD code's time loop (its own ``wall`` figure: the
    start-up, about 12 s of steady profiles for the initial state, is not counted)."""
    cmd = [sys.executable, str(ROOT / "benchmarks" / "studies" / "fd_reference.py"), "--nx", "800",
           "--nz", "25", "--dt", "0.004", "--t-end", str(window), "--surface", "dz",
           "--all-columns", "--quiet", "--window", "0", str(window),
           "--out", str(out / "fd.csv")]
    r = subprocess.run(cmd, check=True, capture_output=True, text=True)
    m = re.search(r"wall = ([0-9.]+) s", r.stdout)
    if m is None:
        raise SystemExit(f"fd_reference.py printed no wall time:\n{r.stdout[-2000:]}")
    return float(m.group(1)) / window


def _line(label, wall, t_end, sp, ref):
    parts = [f"{label}: {wall:.1f} s to t = {t_end:g} ({wall / t_end:.4f} s per time unit)"]
    for (a, b), c in sp.items():
        rel = f" ({100 * (c / ref[(a, b)] - 1):+.3f} % of the reference)" if ref and (
            a, b) in ref else ""
        parts.append(f"    front speed t = {a:g}-{b:g}: {c:.6f}{rel}")
    print("\n".join(parts), flush=True)


def main(argv=None):
    from pft_fem.nonlinear.linear import splu
    from pft_fem.threads import keep_freed_memory, limit_blas_threads
    from pft_fem.travelling.wavefile import load_wave

    limit_blas_threads()  # as `pft run` does
    keep_freed_memory()
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "open_speed")
    ap.add_argument("--t-end", type=float, default=1000.0)
    ap.add_argument("--fd-window", type=float, default=10.0)
    ap.add_argument("--reference", type=Path, default=None,
                    help="output folder of a finer run of the open case")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-fd", action="store_true")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    ref = speeds(a.reference) if a.reference else None
    if a.reference:
        print(f"reference {a.reference}: " + ", ".join(
            f"t = {x:g}-{y:g}: {c:.6f}" for (x, y), c in ref.items()))

    w_fast = pft_run(OPEN, a.out / "open_speed", a.t_end, SPEED_SETTINGS)
    _line("1. open graded, speed settings (dx_front 0.25, 20 levels, rtol 1e-2)", w_fast, a.t_end,
          speeds(a.out / "open_speed"), ref)
    w_case = pft_run(OPEN, a.out / "open_case", a.t_end)
    _line("2. open graded, the shipped case (50 levels, rtol 3e-3)", w_case, a.t_end,
          speeds(a.out / "open_case"), ref)
    s1, s2 = speeds(a.out / "open_speed"), speeds(a.out / "open_case")
    print("   1 against 2: " + ", ".join(f"t = {x:g}-{y:g}: {100 * (s1[k] / s2[k] - 1):+.3f} %"
                                          for k in s1 if k in s2 for x, y in [k]))
    if not a.no_baseline:
        w_base = pft_run(OPEN, a.out / "open_baseline", a.t_end, factorize=splu)
        same = np.allclose(load_wave(a.out / "open_baseline" / "final_state.npz").h,
                           load_wave(a.out / "open_case" / "final_state.npz").h,
                           rtol=0, atol=1e-6)
        print(f"3. baseline (2 with the MMD-ordered LU): {w_base:.1f} s; 2 is "
              f"{w_base / w_case:.2f}x faster; final h the same to 1e-6: {same}")
    w_per = pft_run(PERIODIC, a.out / "periodic", 200.0)
    print(f"4. periodic 800 x 50 uniform, t = 0-200: {w_per:.1f} s ({w_per / 200:.4f} s per "
          f"time unit; t = {a.t_end:g} at this rate: {w_per / 200 * a.t_end:.0f} s); 1 is "
          f"{w_per / 200 / (w_fast / a.t_end):.1f}x faster per time unit")
    if not a.no_fd:
        fd = fd_per_time_unit(a.fd_window, a.out)
        print(f"5. explicit FD 800 x 25, dt = 0.004, all columns, t = 0-{a.fd_window:g}: "
              f"{fd:.3f} s per time unit (t = {a.t_end:g}: {fd * a.t_end:.0f} s); 1 is "
              f"{fd / (w_fast / a.t_end):.1f}x faster")


if __name__ == "__main__":
    main()
