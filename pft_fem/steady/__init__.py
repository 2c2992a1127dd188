"""Steady chute flow (1-D in depth): the stability diagram, profiles, continuation,
flow rules."""

from .chute import FLOW_RULE_COLUMNS, FlowRule, flow_rule, h_stop
from .continuation import h_stop_continuation
from .problem import ChuteProblem, default_elements
from .profile import BRANCHES, SteadyProfile, profiles_along, solve_on_branch, steady_profile
from .thresholds import (
    FirstIntegral,
    NoFlowError,
    delta_start,
    delta_stop,
    first_integral,
    h_start,
    h_stop_quadrature,
)

__all__ = ["FLOW_RULE_COLUMNS", "FlowRule", "flow_rule", "h_stop", "h_stop_continuation",
           "ChuteProblem", "default_elements", "BRANCHES", "SteadyProfile", "profiles_along",
           "solve_on_branch", "steady_profile", "FirstIntegral", "NoFlowError", "delta_start",
           "delta_stop", "first_integral", "h_start", "h_stop_quadrature"]
