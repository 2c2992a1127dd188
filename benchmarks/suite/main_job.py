"""The main job, ``pft run cases/solitary_32deg_open.toml``, in a fresh process as a user
runs it: its wall time, and the front speed, h_max and deposit its summary.csv reports.

The wall time is recorded, not checked (the machine's, and the solver is being made
faster); the accuracy figures are checked.  ``--quick`` runs the same job (it is the
job whose time the README quotes).
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.benchlib import ROOT, accuracy, info, seconds

NAME = "main_job"
DESCRIPTION = "pft run cases/solitary_32deg_open.toml in a subprocess: wall time, front, deposit"
CASE = "cases/solitary_32deg_open.toml"
FIGURES = {
    "wall_s": seconds("wall time of the whole command (fresh process, import included)"),
    "front_speed": accuracy(1e-2, "sqrt(gd)", "summary.csv front_speed"),
    "h_max": accuracy(1e-2, "d", "summary.csv h_max at the end"),
    "deposit": accuracy(1e-2, "d", "summary.csv deposit behind the wave"),
    "t_end": accuracy(1e-9, "sqrt(d/g)", "the time the run reached"),
    "steps": info("", "time steps (summary.csv)"),
    "newton_iterations": info("", "Newton iterations (summary.csv)"),
}


def run(quick: bool) -> dict:
    with tempfile.TemporaryDirectory(prefix="pft-bench-main-") as tmp:
        out = Path(tmp) / "main"
        cmd = [sys.executable, "-m", "pft_fem", "run", CASE, "--out", str(out), "-q"]
        env = dict(os.environ, MPLBACKEND="Agg")
        t0 = time.perf_counter()
        r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(f"pft run exited with {r.returncode}: "
                               f"{(r.stdout + r.stderr)[-1500:]}")
        with open(out / "summary.csv", newline="") as fh:
            row = next(csv.DictReader(fh))
    return {"wall_s": wall, "front_speed": float(row["front_speed"]),
            "h_max": float(row["h_max"]), "deposit": float(row["deposit"]),
            "t_end": float(row["t"]), "steps": float(row["steps"]),
            "newton_iterations": float(row["newton_iterations"])}
