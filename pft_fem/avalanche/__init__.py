"""Solitary erosion-deposition avalanches: the 2-D moving-mesh solver (Sec. V).

See :mod:`pft_fem.avalanche.problem` for the equations and their discretization,
:mod:`pft_fem.avalanche.stepper` for the time stepping and
:mod:`pft_fem.avalanche.run` for runs with observers.
"""

from .diagnostics import WaveOptions, WaveTracker
from .initial import Bump, initial_state
from .mesh import ReferenceMesh, load_reference_mesh, structured_mesh
from .problem import AvalancheProblem, AvalancheState
from .run import AvalancheRun, Observer
from .stepper import SCHEMES, SolverStop, StepInfo, TimeStepper

__all__ = [
    "ReferenceMesh",
    "structured_mesh",
    "load_reference_mesh",
    "AvalancheProblem",
    "AvalancheState",
    "TimeStepper",
    "StepInfo",
    "SolverStop",
    "SCHEMES",
    "WaveOptions",
    "WaveTracker",
    "Bump",
    "initial_state",
    "AvalancheRun",
    "Observer",
]
