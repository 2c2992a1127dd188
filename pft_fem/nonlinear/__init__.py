"""One Newton machinery for every nonlinear solve (steady profiles, continuation,
the avalanche time stepper, travelling waves)."""

from .linear import BORDERED, BorderedLU, KeptFactorization, bordered_solve, splu
from .newton import (
    Anderson,
    ContractionRate,
    ConvergenceError,
    DirectSolve,
    LineSearch,
    NewtonResult,
    ResidualTest,
    UpdateTest,
    newton,
    newton_direct,
    residual_history_text,
    sparse_solve,
)

__all__ = ["Anderson", "ContractionRate", "ConvergenceError", "DirectSolve", "LineSearch",
           "NewtonResult", "ResidualTest", "UpdateTest", "newton", "newton_direct",
           "residual_history_text", "sparse_solve", "KeptFactorization", "BorderedLU",
           "bordered_solve", "splu", "BORDERED"]
