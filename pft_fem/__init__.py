"""pft_fem: finite elements for the partial fluidization theory of dense granular flows.

``import pft_fem`` loads the physics and the solvers only: no plotting, no case
files, no command line (see ``docs/architecture.md``).
"""

from . import laws
from .calibration import CalibrationResult, DataError, calibrate, load_dataset
from .dispersion import Dispersion, NeutralPoint, dispersion, neutral_depth
from .nonlinear import ConvergenceError, NewtonResult
from .params import (
    Material,
    ParameterError,
    Scales,
    SoftGrainLaw,
    StepperOptions,
    angle_from_slope,
    slope_from_angle,
)
from .steady import (
    ChuteProblem,
    FirstIntegral,
    FlowRule,
    NoFlowError,
    SteadyProfile,
    delta_start,
    delta_stop,
    flow_rule,
    h_start,
    h_stop,
    h_stop_continuation,
    h_stop_quadrature,
    steady_profile,
)

__version__ = "0.7.0"

__all__ = [
    "Material",
    "Scales",
    "SoftGrainLaw",
    "StepperOptions",
    "ParameterError",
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
    "dispersion",
    "Dispersion",
    "neutral_depth",
    "NeutralPoint",
]
