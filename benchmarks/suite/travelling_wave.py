"""The travelling-wave solver on the paper's case (cases/travelling_wave_32deg.toml:
32.3 deg, mu0 = 2, excess mass fixed, bed free; the shipped mesh, 0.5 / 2 grains at the
front / far from it, 50 levels), from the shipped wave
cases/waves/travelling_wave_32deg_M130.npz:

* Newton from the wave 5 % lighter to the wave of the start's mass x 1.05: iterations,
  time, the wave's speed, bed and height;
* the spectrum (10 eigenvalues) and the mass mode (one linear solve) of the start's
  wave: times, the leading growth rate, the mass mode's rate -c dh_bed/dM;
* without ``--quick``, the case's co-moving time-dependent run of the paper's bump to
  the case's start time, then Newton from its state: time stepping over Newton.
"""

from __future__ import annotations

import math
import time

import numpy as np

from benchmarks.benchlib import ROOT, accuracy, info, ratio, seconds
from pft_fem.app.builder import build_problem
from pft_fem.app.runner import load_case
from pft_fem.travelling.spectrum import mass_mode, spectrum
from pft_fem.travelling.wave import TravellingWaveProblem, transfer
from pft_fem.travelling.wavefile import load_wave

NAME = "travelling_wave"
DESCRIPTION = "Newton, spectrum and mass mode of the 32.3 deg wave; time stepping vs Newton"
CASE = ROOT / "cases" / "travelling_wave_32deg.toml"
START = ROOT / "cases" / "waves" / "travelling_wave_32deg_M130.npz"
FIGURES = {
    "unknowns": info("", "unknowns of the bordered system"),
    "newton_iterations": accuracy(0.2, "", "Newton iterations from the wave 5 % lighter"),
    "newton_s": seconds("that Newton solve"),
    "speed": accuracy(1e-6, "sqrt(gd)", "the heavier wave's speed"),
    "h_bed": accuracy(1e-6, "d", "the heavier wave's bed"),
    "h_max": accuracy(1e-6, "d", "the heavier wave's largest thickness"),
    "spectrum_s": seconds("the spectrum, 10 eigenvalues"),
    "growth_rate": accuracy(1e-3, "sqrt(g/d)", "leading eigenvalue (translation excluded)"),
    "mass_mode_s": seconds("the mass mode, one linear solve"),
    "mass_mode_rate": accuracy(1e-4, "sqrt(g/d)", "the mass mode's rate -c dh_bed/dM"),
    "spectrum_over_newton": ratio(0.35, "spectrum / Newton solve"),
    "spectrum_over_mass_mode": ratio(0.35, "spectrum / mass mode"),
    "time_stepping_s": seconds("full only: co-moving run of the bump to the case's start "
                               "time", optional=True),
    "time_stepping_over_newton": ratio(0.35, "full only: that run / Newton from its state",
                                       optional=True),
    "time_stepping_gap": accuracy(0.05, "d", "full only: max |h - h_wave| of the run's state "
                                             "to the wave of its mass", optional=True),
}


def case_problem(path, keys=()):
    """The case at ``path`` with ``keys`` (KEY=VALUE) set, and its problem."""
    case = load_case(path, list(keys))
    return case, build_problem(case)[0]


def problem(dx_front, dx_far, nz, overrides=()):
    return case_problem(CASE, [f"avalanche.dx_front={dx_front}", f"avalanche.dx_far={dx_far}",
                               f"avalanche.Nz={nz}", *overrides])


def load_start(path):
    """``(rho, h, speed, h_bed, x_col, s_lev)`` of a wave file."""
    w = load_wave(path, need=("speed", "h_bed", "grid"))
    return w.rho, w.h, float(w.speed), float(w.h_bed), w.x_col, w.s_lev


def on_family(prob, start, mass=None, phase=0.85):
    """The wave of excess mass ``mass`` (None: the start's on this mesh) on ``prob``'s
    mesh from ``start`` (rho, h, c, h_bed, x_col, s_lev), the phase at ``phase`` L (None:
    at the start's front): the problem and the wave."""
    from pft_fem.avalanche.frame import front_position

    rho, h, c, hb, xc, sl = start
    rho, h = transfer(rho, h, xc, sl, prob.ref)
    if mass is None:
        mass = float(prob.ref.column_weights() @ (h - hb))
    xi = (front_position(prob.ref.x_col, h, hb, 0.1) if phase is None
          else phase * prob.ref.L)
    twp = TravellingWaveProblem(prob, xi, 0.1, "excess_mass", mass)
    return twp, twp.solve(twp.start_from(rho, h, c, hb))


def solve_on(prob, start, mass, eigenvalues=6):
    """The wave of excess mass ``mass`` on ``prob``'s mesh from ``start``; its measures,
    leading eigenvalue and timings, and the wave as a start."""
    t0 = time.perf_counter()
    twp, w = on_family(prob, start, mass)
    t1 = time.perf_counter()
    sp = spectrum(twp, w, k=eigenvalues) if eigenvalues else None
    t2 = time.perf_counter()
    m = w.measures()
    m["growth_rate"] = sp.growth_rate if sp else math.nan
    m["second"] = float(sorted(sp.eigenvalues[sp.others].real)[-2]) if sp else math.nan
    m.update(unknowns=twp.n_unknowns, iterations=w.newton.iterations, newton_s=t1 - t0,
             spectrum_s=t2 - t1)
    ref = prob.ref
    return m, (w.rho, w.h, w.speed, w.h_bed, ref.x_col, ref.s_lev)


def time_stepping(case, prob, w0):
    """The case's co-moving run to its start time, and Newton from its state."""
    from pft_fem.app.kinds.travelling_wave import start_state

    prob2, state0, info_ = build_problem(case)
    t = time.perf_counter()
    rho, h, c, _ = start_state(case, prob2, state0, info_, None, lambda s: None)
    t_run = time.perf_counter() - t
    mass = float(w0 @ (h - info_["h_bed"]))
    twp = TravellingWaveProblem(prob2, 0.85 * prob.ref.L, 0.1, "excess_mass", mass)
    t = time.perf_counter()
    w = twp.solve(twp.start_from(rho, h, c))
    t_newton = time.perf_counter() - t
    return {"time_stepping_s": t_run, "time_stepping_over_newton": t_run / t_newton,
            "time_stepping_gap": float(np.max(np.abs(h - w.h)))}


def run(quick: bool) -> dict:
    case, prob = problem(0.5, 2.0, 50)
    near = load_start(START)
    w0 = prob.ref.column_weights()
    m_near = float(w0 @ (transfer(*near[:2], *near[4:], prob.ref)[1] - near[3]))
    m, _ = solve_on(prob, near, 1.05 * m_near, eigenvalues=0)
    twp = TravellingWaveProblem(prob, 0.85 * prob.ref.L, 0.1, "excess_mass", m_near)
    w = twp.solve(twp.start_from(near[0], near[1], near[2], near[3]))
    t = time.perf_counter()
    sp = spectrum(twp, w, k=10)
    t_sp = time.perf_counter() - t
    t = time.perf_counter()
    mm = mass_mode(twp, w)  # a fresh LU (no Newton step left one)
    t_mm = time.perf_counter() - t
    out = {"unknowns": m["unknowns"], "newton_iterations": m["iterations"],
           "newton_s": m["newton_s"], "speed": m["speed"], "h_bed": m["h_bed"],
           "h_max": m["h_max"], "spectrum_s": t_sp, "growth_rate": sp.growth_rate,
           "mass_mode_s": t_mm, "mass_mode_rate": mm.rate,
           "spectrum_over_newton": t_sp / m["newton_s"], "spectrum_over_mass_mode": t_sp / t_mm}
    if not quick:
        out.update(time_stepping(case, prob, w0))
    return out
