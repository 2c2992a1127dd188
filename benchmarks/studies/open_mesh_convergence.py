"""Mesh convergence of the time-dependent avalanche on the open, front-graded domain.

    python benchmarks/studies/open_mesh_convergence.py [--out DIR] [--t-end 200] [--levels 4]

Runs ``cases/solitary_32deg_open.toml`` (the paper's case on a fresh bed, the frame
following the front) to ``--t-end`` on a sequence of front-graded meshes that halve
``dx_front`` (2 -> 1 -> 0.5 -> 0.25 grains at the front) and ``dx_far`` (= 4
``dx_front``) with the case's growth of 1.05 per column between them, so that the
graded zones are not halved (143, 259, 490, 952 columns; 50 levels on every mesh, so
the rates are those in xi),
with ``output.interval = 1`` (steps <= 1) and ``rtol = atol = 1e-3``, then prints,
per mesh, the unknowns of rho, the wall time and

* the front speed (least squares of the lab-frame ``x_front`` over the second half of
  the run), ``h_max`` and ``x_front`` at the end,
* the L2 distance of ``h(x)`` at the end (lab coordinates, exact for the piecewise
  linear columns) to the finest mesh's, relative to the L2 norm of its ``h - h_bed``,

and the orders and Richardson limits fitted from each three consecutive meshes.
Runs already in ``--out`` (a ``final_state.npz``) are reused; one run at a time (the
finest costs most: about 7 min on the 2-core machine).
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pft_fem.travelling.wavefile import load_wave

ROOT = Path(__file__).resolve().parents[2]
CASE = ROOT / "cases" / "solitary_32deg_open.toml"
DX_FRONT = [2.0, 1.0, 0.5, 0.25]


def run(out: Path, dx: float, t_end: float) -> float:
    """Run one mesh (skipped if done); its wall time in seconds (nan if reused)."""
    if (out / "final_state.npz").exists():
        return math.nan
    cmd = [sys.executable, "-m", "pft_fem", "run", str(CASE), "--out", str(out), "-q",
           "--overwrite", "--set", f"time.t_end={t_end}", "--set", "output.interval=1",
           "--set", "output.vtu_every=0", "--set", f"avalanche.dx_front={dx}",
           "--set", f"avalanche.dx_far={4 * dx}", "--set", "avalanche.Nz=50",
           "--set", "time.rtol=1e-3", "--set", "time.atol=1e-3"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def measure(out: Path, t_end: float) -> dict:
    ts = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    prof = np.load(out / "profiles.npz")
    state = load_wave(out / "final_state.npz")
    i = int(np.argmin(np.abs(ts["t"] - t_end)))
    win = (ts["t"] >= 0.5 * t_end) & (ts["t"] <= t_end)
    j = int(np.argmin(np.abs(prof["t"] - t_end)))
    return {"speed": float(np.polyfit(ts["t"][win], ts["x_front"][win], 1)[0]),
            "h_max": float(ts["h_max"][i]), "x_front": float(ts["x_front"][i]),
            "x": prof["x"] + prof["frame_position"][j], "h": prof["h"][j],
            "unknowns": int(state.rho.size)}


def l2_distance(x1, h1, x2, h2, lo, hi) -> float:
    """L2 norm on [lo, hi] of the difference of two piecewise linear functions
    (Simpson on the union of their vertices: exact)."""
    g = np.union1d(np.union1d(x1, x2), [lo, hi])
    g = g[(g >= lo) & (g <= hi)]

    def f(z):
        return np.interp(z, x1, h1) - np.interp(z, x2, h2)

    a, m, b = f(g[:-1]), f(0.5 * (g[1:] + g[:-1])), f(g[1:])
    return float(np.sqrt(np.sum(np.diff(g) / 6.0 * (a * a + 4 * m * m + b * b))))


def orders(values):
    """Order and Richardson limit from each three consecutive values (halving)."""
    out = []
    for a, b, c in zip(values[:-2], values[1:-1], values[2:], strict=True):
        d1, d2 = a - b, b - c
        if d1 * d2 <= 0 or d1 == d2:
            out.append((math.nan, math.nan))
            continue
        p = math.log2(d1 / d2)
        out.append((p, c - d2 / (2 ** p - 1)))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "open_mesh_convergence")
    ap.add_argument("--t-end", type=float, default=200.0)
    ap.add_argument("--levels", type=int, default=4, choices=[3, 4])
    args = ap.parse_args(argv)
    dxs = DX_FRONT[:args.levels]
    res = []
    for dx in dxs:
        folder = args.out / f"dx_front_{dx:g}"
        wall = run(folder, dx, args.t_end)
        r = measure(folder, args.t_end)
        r["wall"] = wall
        res.append(r)
    ref = res[-1]
    h_bed = float(ref["h"][-1])
    lo = max(r["x"][0] for r in res) + 5.0
    hi = min(r["x"][-1] for r in res) - 5.0
    norm = l2_distance(ref["x"], ref["h"], ref["x"], np.full_like(ref["h"], h_bed), lo, hi)
    print(f"open graded domain, t = 0-{args.t_end:g}, 50 levels, dx_far = 4 dx_front; "
          f"L2 over x in [{lo:.1f}, {hi:.1f}]")
    print(f"{'dx_front':>8} {'unknowns':>9} {'wall s':>7} {'front speed':>12} {'h_max':>9} "
          f"{'x_front':>10} {'|h - h_fine|/|h_fine - h_bed|':>30}")
    for dx, r in zip(dxs, res, strict=True):
        d = l2_distance(r["x"], r["h"], ref["x"], ref["h"], lo, hi) / norm
        print(f"{dx:8g} {r['unknowns']:9d} {r['wall']:7.0f} {r['speed']:12.6f} "
              f"{r['h_max']:9.6f} {r['x_front']:10.4f} {d:30.3e}")
    for key in ("speed", "h_max", "x_front"):
        vals = [r[key] for r in res]
        for k, (p, lim) in enumerate(orders(vals)):
            errs = " ".join(f"{(v / lim - 1) * 100:+.3f} %" for v in vals[k:k + 3])
            print(f"{key}: meshes {dxs[k]:g}-{dxs[k + 2]:g}: order {p:.2f}, limit "
                  f"{lim:.6f}; errors {errs}")
    l2 = [l2_distance(r["x"], r["h"], ref["x"], ref["h"], lo, hi) for r in res[:-1]]
    for k in range(len(l2) - 1):
        print(f"L2 distance to the finest, {dxs[k]:g} -> {dxs[k + 1]:g}: order "
              f"{math.log2(l2[k] / l2[k + 1]):.2f} (against the finest, not the limit: "
              f"the last pair's order is biased low)")


if __name__ == "__main__":
    main()
