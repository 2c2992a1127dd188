"""The finite-element layer: pattern-reusing assembly, the 1-D depth space,
and the weak forms of the model as pure pointwise coefficient functions."""

from .assembly import Assembler, GroupedTrial, set_dirichlet_rows
from .line import LineSpace, PointEvaluator, line_space

__all__ = ["Assembler", "GroupedTrial", "set_dirichlet_rows", "LineSpace", "PointEvaluator",
           "line_space"]
