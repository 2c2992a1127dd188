"""Sweeps: serial against parallel, and the Dask path against the local pool.

1. The Fig. 7 sweep (cases/sweeps/fig7_slopes.toml, 15 flow-rule points): wall time
   with 1 process and with 2, and the speed-up.
2. Without ``--quick``, the Fig. 11 sweep (cases/paper/fig11_width_vs_angle.toml, 30
   avalanche points) shortened to t_end = 20: serial against 2 processes.
3. Without ``--quick`` and if ``dask.distributed`` is installed, the Fig. 7 sweep on a
   Dask LocalCluster with 2 workers against the local pool of 2.

Every run starts from an empty cache (a fresh temporary folder).  On a machine with
other work the speed-ups fall: the load before and after is in the results file.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from benchmarks.benchlib import ROOT, info, ratio, seconds
from pft_fem.app.runner import load_case, run_case
from pft_fem.app.sweep import sweep_points

NAME = "sweeps"
DESCRIPTION = "the Fig. 7 (and Fig. 11) sweeps serial vs 2 processes, Dask vs the local pool"
WORKERS = 2
FIGURES = {
    "fig7_serial_s": seconds("Fig. 7 sweep, 15 points, 1 process"),
    "fig7_parallel_s": seconds("Fig. 7 sweep, 2 processes"),
    "fig7_speedup": ratio(0.5, "serial / 2 processes"),
    "fig11_points": info("", "full only: points of the Fig. 11 sweep", optional=True),
    "fig11_serial_s": seconds("full only: Fig. 11 sweep to t = 20, 1 process", optional=True),
    "fig11_speedup": ratio(0.5, "full only: Fig. 11 sweep serial / 2 processes", optional=True),
    "dask_over_local": ratio(0.5, "full, with dask.distributed only: Fig. 7 sweep on a "
                                  "LocalCluster "
                                  "/ the local pool", optional=True),
}


def timed(case, workers=None, scheduler=None):
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        res = run_case(case, Path(d), workers=workers, scheduler=scheduler)
        wall = time.perf_counter() - t
    if res.summary["failed"]:
        raise RuntimeError(f"{res.summary['failed']} sweep points failed: {res.lines}")
    return wall


def run(quick: bool) -> dict:
    fig7 = load_case(ROOT / "cases" / "sweeps" / "fig7_slopes.toml")
    s, p = timed(fig7, workers=1), timed(fig7, workers=WORKERS)
    out = {"fig7_serial_s": s, "fig7_parallel_s": p, "fig7_speedup": s / p}
    if not quick:
        fig11 = load_case(ROOT / "cases" / "paper" / "fig11_width_vs_angle.toml")
        base = ROOT / "cases" / "paper" / "fig11_point.toml"
        with tempfile.TemporaryDirectory() as d:
            short = Path(d) / "fig11_point_short.toml"
            short.write_text(f'include = ["{base}"]\n[time]\nt_end = 20.0\n')
            fig11.data["sweep"]["base"] = str(short)
            s11, p11 = timed(fig11, workers=1), timed(fig11, workers=WORKERS)
        out.update(fig11_points=len(sweep_points(fig11)), fig11_serial_s=s11,
                   fig11_speedup=s11 / p11)
    try:
        from dask.distributed import LocalCluster
    except ImportError:
        return out
    if quick:
        return out
    local = timed(fig7, workers=WORKERS)
    with LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = timed(fig7, scheduler=cluster.scheduler_address)
    out["dask_over_local"] = dask / local
    return out
