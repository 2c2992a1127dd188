r"""Implicit time schemes by name: ``backward_euler`` (order 1) and ``bdf2``
(order 2, variable step), both L-stable.

For either, the derivative at the new time is
:math:`\dot y^{n+1} = (a_0 y^{n+1} + \sum_j a_j y^j)/\Delta t` with the
coefficients of the Lagrange polynomial through the step's nodes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..params import ParameterError

__all__ = ["Scheme", "SCHEMES", "scheme_by_name", "extrapolation_weights"]


@dataclass(frozen=True)
class Scheme:
    name: str
    order: int

    def coefficients(self, t_new, times):
        """``a`` (for the new time first, then each history time) of the BDF formula."""
        nodes = np.concatenate([[t_new], times[: self.order]])
        dt = t_new - times[0]
        a = np.zeros(len(nodes))
        for j in range(len(nodes)):
            # derivative of the j-th Lagrange basis polynomial at t_new
            others = [m for m in range(len(nodes)) if m != j]
            denom = np.prod([nodes[j] - nodes[m] for m in others])
            total = 0.0
            for k in others:
                prod = 1.0
                for m in others:
                    if m != k:
                        prod *= t_new - nodes[m]
                total += prod
            a[j] = total / denom * dt
        return a

    def used(self, nhist):
        return min(self.order, nhist)


SCHEMES = {"backward_euler": Scheme("backward_euler", 1), "bdf2": Scheme("bdf2", 2)}


def scheme_by_name(name) -> Scheme:
    if name not in SCHEMES:
        raise ParameterError(f"unknown time scheme {name!r}; valid values: "
                             f"{', '.join(map(repr, SCHEMES))}")
    return SCHEMES[name]


def extrapolation_weights(t_new, times):
    """Lagrange weights extrapolating the values at ``times`` to ``t_new``."""
    w = np.ones(len(times))
    for j in range(len(times)):
        for m in range(len(times)):
            if m != j:
                w[j] *= (t_new - times[m]) / (times[j] - times[m])
    return w
