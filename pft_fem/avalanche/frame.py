r"""The frame of an avalanche run: the lab, a frame moving at a fixed speed, or
one that follows the front.

In a frame moving down the slope with speed :math:`c(t)`, the coordinate is
:math:`\xi = x - X(t)`, :math:`X = \int_0^t c\,dt'`; the equations gain the
frame terms of :mod:`pft_fem.fem.forms.avalanche` (advection with
:math:`v_x - c`, flux :math:`J - c\,h`).  The speed is held constant within a
time step.

``mode = "front"`` holds the front at :math:`\xi_f = \mathrm{target}\cdot L`:
before each step

.. math:: c = \hat v + g\,(\xi_{front} - \xi_f),

with :math:`\hat v` the front's lab speed (least-squares slope of
:math:`x_{front} = \xi_{front} + X` over the accepted steps of the last ``window``
time units, at least the last five) and the gain ``g`` (1/time): a front that runs ahead of the
target by a distance :math:`e` is pulled back as :math:`e\,e^{-g t}`, and a change
of the front speed is followed within a few ``window``.  The front is where
``h`` falls to ``h_bed + threshold`` ahead of the highest column.

The speed estimate follows the front's own motion, whatever its speed: a front that
jumps from 0.5 to 2 at once runs at most 10 grains ahead of its target before
the frame catches up, one that ramps from 0.5 to 2 over 20 time units about 8
(``tests/test_open_domain.py::test_the_frame_follows_a_front_accelerating_from_half_to_two``).
A front that still gets within a tenth of the room ahead of its target from the
inflow boundary at :math:`\xi = L` (:meth:`FrameController.escaping`) stops the run:
there, the bed entering at the boundary piles up in front of it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import Parameters, param

__all__ = ["FrameOptions", "FrameController", "front_position"]

FRAME_MODES = ("lab", "fixed", "front")


@dataclass(frozen=True)
class FrameOptions(Parameters):
    """The frame of reference (the ``[frame]`` section of an avalanche case)."""

    mode: str = param("lab", choices=FRAME_MODES,
                      doc="lab (c = 0), fixed (c = speed) or front (c follows the front)")
    speed: float = param(0.0, -100.0, 100.0,
                         doc="frame speed (fixed), first speed (front), sqrt(g d)")
    target: float = param(0.75, 0.0, 1.0, low_open=True, high_open=True,
                          doc="front: position held, as a fraction of L")
    gain: float = param(0.05, 0.0, 10.0, doc="front: pull towards the target (1/time)")
    window: float = param(20.0, 0.0, 1000.0, low_open=True,
                          doc="front: time over which the front speed is measured (at least "
                              "the last 5 steps)")
    threshold: float = param(0.1, 0.0, math.inf, low_open=True, high_open=True,
                             doc="front: h = h_bed + threshold")


def front_position(x, h, h_bed, threshold):
    """Position where ``h`` falls to ``h_bed + threshold`` ahead (towards larger x) of
    the highest column, linearly interpolated; ``nan`` if ``h`` is nowhere above it."""
    level = h_bed + threshold
    ip = int(np.argmax(h))
    if h[ip] <= level:
        return math.nan
    below = np.nonzero(h[ip:] <= level)[0]
    if below.size == 0:
        return float(x[-1])
    j = ip + int(below[0])
    y0, y1 = h[j - 1], h[j]
    f = 0.0 if y0 == y1 else (y0 - level) / (y0 - y1)
    return float(x[j - 1] + f * (x[j] - x[j - 1]))


class FrameController:
    """The frame speed before each step, and the frame position ``X(t)``."""

    def __init__(self, options: FrameOptions, x_col, L, h_bed, profile=None):
        """``profile`` maps the thickness at the columns to the profile along ``x`` whose
        front the frame follows (default: the columns are one row along ``x``; on a 3-D
        bed, e.g. :meth:`~pft_fem.avalanche.mesh3d.ReferenceMesh3D.centreline`)."""
        self.options = options
        self.profile = profile if profile is not None else (lambda h: h)
        self.x = np.asarray(x_col, float)
        self.L = float(L)
        self.h_bed = float(h_bed)
        self.position = 0.0  # X(t)
        self.speed = options.speed if options.mode != "lab" else 0.0
        self.samples: list[tuple[float, float]] = []  # (t, lab front position)

    @property
    def moving(self) -> bool:
        return self.options.mode != "lab"

    def observe(self, t, h):
        """Record the front of an accepted state (mode ``front``)."""
        if self.options.mode != "front":
            return
        xi = self.front(h)
        if math.isfinite(xi):
            self.samples.append((float(t), xi + self.position))
        w = self.options.window
        while len(self.samples) > 5 and self.samples[0][0] < t - w:
            self.samples.pop(0)

    def speed_for_step(self, t, h):
        """The speed of the next step (held constant within it)."""
        o = self.options
        if o.mode == "lab":
            return 0.0
        if o.mode == "fixed":
            return o.speed
        xi = self.front(h)
        if not math.isfinite(xi):
            return self.speed
        if len(self.samples) >= 3 and self.samples[-1][0] - self.samples[0][0] > 0:
            ts, xs = np.array(self.samples).T
            v = float(np.polyfit(ts - ts[-1], xs, 1)[0])
        else:
            v = self.speed
        self.speed = v + o.gain * (xi - o.target * self.L)
        return self.speed

    def front(self, h) -> float:
        """The front's position in the frame (``nan`` where there is none)."""
        return front_position(self.x, self.profile(h), self.h_bed, self.options.threshold)

    def escaping(self, h):
        """``(front, limit)`` when the front has come closer to the inflow boundary at
        ``L`` than a tenth of the room the target leaves ahead of it (``front > limit``),
        else ``None``; mode ``front`` only."""
        if self.options.mode != "front":
            return None
        limit = self.L - 0.1 * (1.0 - self.options.target) * self.L
        xi = self.front(h)
        return (xi, limit) if math.isfinite(xi) and xi > limit else None

    def advance(self, c, dt):
        self.position += c * dt

    def state_dict(self):
        return {"position": self.position, "speed": self.speed,
                "samples": [list(s) for s in self.samples]}

    def load_state(self, d):
        self.position = float(d["position"])
        self.speed = float(d["speed"])
        self.samples = [tuple(s) for s in d["samples"]]
