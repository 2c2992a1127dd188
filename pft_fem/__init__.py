"""pft_fem: finite elements for the partial fluidization theory of dense granular flows."""

from . import laws
from .calibrate import CalibrationResult, DataError, calibrate, load_dataset
from .chute import FlowRule, flow_rule, h_stop
from .continuation import h_stop_continuation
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
    "h_stop",
    "h_stop_continuation",
    "flow_rule",
    "FlowRule",
    "calibrate",
    "CalibrationResult",
    "load_dataset",
    "DataError",
    "laws",
    "ChuteProblem",
    "SteadyProfile",
    "steady_profile",
]
