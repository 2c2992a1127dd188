"""What a case kind's run returns (:class:`RunResult`), what it is given
(:class:`RunContext`), and the CSV helpers every kind uses.

Kinds never print: progress goes to ``context.progress(done, total, note)``;
the CLI prints the result's ``lines``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io import atomic_write

__all__ = ["RunResult", "RunContext", "write_csv", "read_numeric_csv"]


@dataclass
class RunResult:
    """What a driver produced."""

    kind: str
    output_dir: Path
    files: list = field(default_factory=list)
    lines: list = field(default_factory=list)  # human-readable summary
    summary: dict = field(default_factory=dict)
    data: object = None


@dataclass
class RunContext:
    """What a kind's ``run(case, out, context)`` may use besides the case.

    ``progress(done, total, note)``; ``resume`` (continue from a checkpoint);
    ``scheduler``, ``workers`` (sweeps); ``run_point(raw, base_path, folder)`` and
    ``validate_point(raw, base_path)`` (sweeps: run or check one point's case,
    supplied by the runner so that no kind imports the registry)."""

    progress: Callable | None = None
    resume: bool = False
    scheduler: str | None = None
    workers: int | None = None
    run_point: Callable | None = None
    validate_point: Callable | None = None

    def report(self, done, total, note=""):
        if self.progress:
            self.progress(done, total, note)


def write_csv(path, header, rows):
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([f"{x:.12g}" if isinstance(x, float) else x for x in r])
    return Path(path)


def read_numeric_csv(path):
    """Read a CSV with a header into a dict of float arrays (empty or non-numeric
    entries are NaN); unreadable files raise a :class:`~pft_fem.calibration.DataError`."""
    from ..calibration import DataError, read_csv_rows

    rows = [r for _, r in read_csv_rows(path)]
    if not rows:
        raise DataError(f"{path}: no header line")
    head = [h.strip() for h in rows[0]]
    cols = {h: [] for h in head}
    for r in rows[1:]:
        for i, h in enumerate(head):
            try:
                cols[h].append(float(r[i]) if i < len(r) else math.nan)
            except ValueError:
                cols[h].append(math.nan)
    return {h: np.asarray(v) for h, v in cols.items()}


