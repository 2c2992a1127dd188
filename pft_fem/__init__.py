"""pft_fem: finite elements for the partial fluidization theory of dense granular flows."""

from .material import Material, Scales, SoftGrainLaw, angle_from_slope, slope_from_angle
from .newton import ConvergenceError, NewtonResult
from .stability import (
    FirstIntegral,
    NoFlowError,
    delta_start,
    delta_stop,
    h_start,
    h_stop_quadrature,
)
from .steady import ChuteProblem, SteadyProfile, steady_profile

__version__ = "0.1.0"

__all__ = [
    "Material",
    "Scales",
    "SoftGrainLaw",
    "slope_from_angle",
    "angle_from_slope",
    "ConvergenceError",
    "NewtonResult",
    "NoFlowError",
    "FirstIntegral",
    "delta_stop",
    "delta_start",
    "h_start",
    "h_stop_quadrature",
    "ChuteProblem",
    "SteadyProfile",
    "steady_profile",
]
