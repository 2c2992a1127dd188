"""Solitary erosion-deposition avalanches: the 2-D moving-mesh solver (Sec. V).

See :mod:`pft_fem.avalanche.problem` for the equations and their discretization.
"""

from .mesh import ReferenceMesh, load_reference_mesh, structured_mesh
from .problem import AvalancheProblem, AvalancheState
from .stepper import SCHEMES, StepInfo, TimeStepper

__all__ = [
    "ReferenceMesh",
    "structured_mesh",
    "load_reference_mesh",
    "AvalancheProblem",
    "AvalancheState",
    "TimeStepper",
    "StepInfo",
    "SCHEMES",
]
