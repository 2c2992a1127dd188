"""Benchmark of sweeps: serial vs parallel, and the Dask path vs the local pool.

    python benchmarks/sweeps.py [--fig11-t-end 20] [--workers 2]

1. The Fig. 7 sweep (cases/sweeps/fig7_slopes.toml, 15 flow-rule points):
   wall time with 1 process and with ``--workers`` processes, and the ratio.
2. The Fig. 11 sweep (cases/paper/fig11_width_vs_angle.toml, 30 avalanche
   points) shortened to ``t_end = --fig11-t-end`` so that it fits in a
   benchmark: serial vs parallel.
3. The Fig. 7 sweep on a Dask LocalCluster with the same number of workers:
   overhead relative to the local process pool.

Every run starts from an empty cache (fresh temporary folders).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pft_fem.app.runner import load_case
from pft_fem.app.runner import run_case as run_sweep
from pft_fem.app.sweep import sweep_points

ROOT = Path(__file__).resolve().parents[1]


def timed(case, workers=None, scheduler=None):
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        res = run_sweep(case, Path(d), workers=workers, scheduler=scheduler)
        wall = time.perf_counter() - t
    assert res.summary["failed"] == 0, res.lines
    return wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--fig11-t-end", type=float, default=20.0)
    args = ap.parse_args()
    w = args.workers

    fig7 = load_case(ROOT / "cases" / "sweeps" / "fig7_slopes.toml")
    s = timed(fig7, workers=1)
    p = timed(fig7, workers=w)
    print(f"Fig. 7 sweep (15 points): serial {s:.1f} s, {w} workers {p:.1f} s, "
          f"speed-up {s / p:.2f}x")

    fig11 = load_case(ROOT / "cases" / "paper" / "fig11_width_vs_angle.toml")
    base = ROOT / "cases" / "paper" / "fig11_point.toml"
    short = Path(tempfile.mkdtemp()) / "fig11_point_short.toml"
    short.write_text(f'include = ["{base}"]\n[time]\nt_end = {args.fig11_t_end}\n')
    fig11.data["sweep"]["base"] = str(short)
    n = len(sweep_points(fig11))
    s = timed(fig11, workers=1)
    p = timed(fig11, workers=w)
    print(f"Fig. 11 sweep ({n} avalanche points to t = {args.fig11_t_end:g}): serial {s:.1f} s, "
          f"{w} workers {p:.1f} s, speed-up {s / p:.2f}x")

    from dask.distributed import LocalCluster

    local = timed(fig7, workers=w)
    with LocalCluster(n_workers=w, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = timed(fig7, scheduler=cluster.scheduler_address)
    print(f"Fig. 7 sweep on a Dask LocalCluster ({w} workers): {dask:.1f} s vs the local pool "
          f"{local:.1f} s: Dask overhead {dask / local:.2f}x ({dask - local:+.1f} s)")


if __name__ == "__main__":
    main()
