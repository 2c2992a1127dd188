"""The explicit registry of case kinds: one module per kind in :mod:`pft_fem.app.kinds`.

A kind module declares ``KIND`` (its name), ``SECTIONS`` (its sections besides
the common ``[material]``, ``[scales]``, ``[fluid_law]``), ``check(case[,
context])`` (consistency checks beyond the schema) and ``run(case, out,
context)``; optionally ``RESUMABLE`` and ``PARALLEL``.  A new kind is one new
module and one line here.
"""

from __future__ import annotations

from .kinds import (
    avalanche,
    avalanche3d,
    calibrate,
    dispersion,
    flow_rule,
    stability_diagram,
    steady,
    sweep,
    transverse,
    travelling_wave,
)
from .schema import COMMON

__all__ = ["KINDS", "SCHEMAS", "kind_module"]

KINDS = {m.KIND: m for m in (steady, stability_diagram, flow_rule, dispersion, avalanche, calibrate,
                             sweep, travelling_wave, transverse, avalanche3d)}
SCHEMAS = {name: {**COMMON, **m.SECTIONS} for name, m in KINDS.items()}


def kind_module(name: str):
    return KINDS[name]
