"""The evaluation log of a fit: the one file a calibration writes while it runs.

:class:`EvaluationLog` keeps residuals and Jacobians in memory and appends each to a
file (one JSON line each, written and flushed as it comes), so that a killed fit, run
again with the same start, takes every evaluation it already did from the file: the
optimizer's path is deterministic, so it replays to where it stopped.  A line cut short
by the kill is ignored.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io import record

__all__ = ["EvaluationLog"]


class EvaluationLog:
    """Residuals and Jacobians of a fit by kind (``f:``, ``v:``, ``j:`` and the fit's
    tag) and point ``y`` (the scaled free parameters, exactly: their hex digits), in
    memory and, with a ``path``, in a JSON-lines file (see the module docstring)."""

    def __init__(self, path=None):
        self.path = None if path is None else Path(path)
        self.data: dict = {}
        self.reused = 0
        if self.path is not None and self.path.exists():
            for line in self.path.read_text().splitlines():
                try:
                    d = json.loads(line)
                    self.data[(d["kind"], d["y"])] = np.array(d["value"], float)
                except (ValueError, KeyError, TypeError):
                    continue

    @staticmethod
    def key(y) -> str:
        """The exact text of a point (its coordinates' hex digits)."""
        return ",".join(float(v).hex() for v in np.asarray(y, float))

    def get(self, kind, y):
        """The value stored for ``kind`` at ``y`` (a copy), or None."""
        v = self.data.get((kind, self.key(y)))
        if v is not None:
            self.reused += 1
            return v.copy()
        return None

    def put(self, kind, y, value):
        """Store ``value`` for ``kind`` at ``y`` (and append it to the file)."""
        key = self.key(y)
        value = np.asarray(value, float)
        self.data[(kind, key)] = value.copy()
        if self.path is not None:
            record(self.path)
            with open(self.path, "a") as fh:
                fh.write(json.dumps({"kind": kind, "y": key, "value": value.tolist()}) + "\n")
                fh.flush()

    def __len__(self):
        return len(self.data)
