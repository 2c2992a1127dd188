"""The ``avalanche`` case kind: build, run (with checkpoints and resume), report.

Case sections (all keys have defaults except the slope):

``[avalanche]``  ``slope`` or ``angle_deg``; ``L``, ``Nx``, ``Nz``, ``cells``
(``"tri"``/``"quad"``), ``degree`` (1/2), ``mesh`` (reference-mesh file in
``meshes/``, replaces the structured mesh), ``grading`` (``s`` levels
``s = (k/Nz)^grading``, 1 = uniform; > 1 refines towards the bed).

``[bed]`` ``thickness`` (default ``h_stop`` of the slope).

``[bump]`` ``shape``, ``height``, ``width``, ``center`` (default ``L/4``);
``[initial]`` ``rho = "profile" | "jammed"``.

``[time]`` ``t_end``, ``dt``, ``scheme``, ``adaptive``, ``rtol``, ``atol``,
``error_norm``, ``dt_min``, ``dt_max``, ``newton_tol``, ``newton_max``,
``jacobian_age``, ``anderson`` (acceleration depth of the kept-LU Newton, 0 =
off), ``newton_start`` (``"auto"``: the better, by residual, of the
extrapolation in time and the newest state translated by its measured speed;
``"extrapolation"``; ``"travelling"``), ``front_cfl`` (the step is capped so that
the measured translation of the wave moves at most this many column spacings;
0 = off).

``[output]`` ``interval`` (time between diagnostics), ``vtu_every`` (a VTU
every so many diagnostics, 0 = initial and final only), ``plots``.

``[checkpoint]`` ``every`` (diagnostics between checkpoints).

``[wave]`` ``threshold``, ``velocity_fraction``, ``deposit_window``, ``window``,
``tolerance``, ``stop_when_stationary``.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

import numpy as np

from ..cases import Case, CaseError, Key, one_of, register_check, register_kind
from ..io import atomic_path
from ..material import angle_from_slope, slope_from_angle
from ..stability import FirstIntegral
from .diagnostics import WaveTracker, column_profiles_of, stationary_status
from .initial import BUMP_SHAPES, initial_state
from .mesh import MeshError, load_reference_mesh, structured_mesh
from .output import Checkpoint, VTUSeries, write_timeseries
from .problem import AvalancheProblem
from .stepper import SCHEMES, STARTS, SolverStop, TimeStepper

__all__ = ["run_avalanche", "build_problem", "case_hash"]

INF = math.inf


def _k(t, default, low=-INF, high=INF, lo_open=False, hi_open=False, doc="", choices=()):
    return Key(t, default, low, high, lo_open, hi_open, choices, doc)


register_kind("avalanche", {
    "avalanche": {
        "slope": _k("float", None, 0, INF, True, True, "chute slope tan(phi)"),
        "angle_deg": _k("float", None, 0, 90, True, True, "chute angle in degrees"),
        "L": _k("float", 400.0, 0, INF, True, True, "domain length (grains)"),
        "Nx": _k("int", 800, 2, 10**6, doc="cells along x"),
        "Nz": _k("int", 50, 1, 10**5, doc="cells across the depth"),
        "cells": _k("choice", "tri", choices=("tri", "quad")),
        "degree": _k("int", 1, 1, 2),
        "mesh": _k("path", "", doc="reference-mesh file (meshio), replaces Nx, Nz"),
        "grading": _k("float", 1.0, 0, INF, True, True, "s = (k/Nz)^grading"),
    },
    "bed": {"thickness": _k("float", None, 0, INF, True, True, "default: h_stop")},
    "bump": {
        "shape": _k("choice", "gaussian", choices=tuple(BUMP_SHAPES)),
        "height": _k("float", 6.0, 0, INF, False, True),
        "width": _k("float", 20.0, 0, INF, True, True),
        "center": _k("float", None, doc="default L/4"),
    },
    "initial": {"rho": _k("choice", "profile", choices=("profile", "jammed"))},
    "time": {
        "t_end": _k("float", 1000.0, 0, INF, True, True),
        "dt": _k("float", 0.05, 0, INF, True, True, "first step"),
        "scheme": _k("choice", "bdf2", choices=tuple(SCHEMES)),
        "adaptive": _k("bool", True),
        "rtol": _k("float", 1e-2, 0, 1, True, False),
        "atol": _k("float", 1e-2, 0, INF, True, True),
        "error_norm": _k("choice", "rms", choices=("rms", "max")),
        "dt_min": _k("float", 1e-5, 0, INF, True, True),
        "dt_max": _k("float", 5.0, 0, INF, True, True),
        "newton_tol": _k("float", 1e-4, 0, 1, True, True,
                         "max-norm Newton update at convergence (rho, relative h)"),
        "newton_max": _k("int", 15, 2, 1000),
        "jacobian_age": _k("int", 25, 1, 10**6),
        "anderson": _k("int", 5, 0, 50, doc="Anderson acceleration depth of Newton (0: off)"),
        "front_cfl": _k("float", 2.0, 0, INF, False, True,
                        doc="max column spacings the measured translation moves per step "
                            "(0: off)"),
        "newton_start": _k("choice", "auto", choices=STARTS,
                           doc="Newton's first iterate: auto = the better of extrapolation "
                               "and the translated state"),
    },
    "output": {
        "interval": _k("float", 10.0, 0, INF, True, True, "time between diagnostics"),
        "vtu_every": _k("int", 1, 0, 10**6, doc="a VTU every n diagnostics (0: first/last)"),
        "plots": _k("bool", True),
    },
    "checkpoint": {"every": _k("int", 5, 1, 10**6, doc="diagnostics between checkpoints")},
    "wave": {
        "threshold": _k("float", 0.1, 0, INF, True, True, "front: h = h_bed + threshold"),
        "velocity_fraction": _k("float", 0.01, 0, 1, True, True),
        "deposit_window": _k("float", 10.0, 0, INF, True, True),
        "window": _k("float", 100.0, 0, INF, True, True, "stationarity window (time)"),
        "tolerance": _k("float", 0.02, 0, INF, True, True, "stationarity tolerance"),
        "stop_when_stationary": _k("bool", True),
    },
})


def _check(case: Case):
    one_of(case, "avalanche", "slope", "angle_deg")
    t = case.section("time")
    if t["dt_min"] > t["dt"]:
        raise CaseError(f"{case.path}: [time] dt_min = {t['dt_min']:g} exceeds dt = {t['dt']:g}")
    a = case.section("avalanche")
    if a["degree"] == 2 and a["mesh"] == "" and a["Nz"] < 1:
        raise CaseError(f"{case.path}: [avalanche] Nz must be >= 1")


register_check("avalanche", _check)


def case_hash(case: Case) -> str:
    """Hash of the resolved case (without output settings), for checkpoints."""
    d = case.resolved()
    for k in ("output", "output_dir", "name", "description", "checkpoint"):
        d.pop(k, None)
    d.get("time", {}).pop("t_end", None)  # a resumed run may be extended
    d.get("wave", {}).pop("stop_when_stationary", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def build_problem(case: Case):
    """Mesh, problem and initial state of an avalanche case."""
    a = case.section("avalanche")
    name, val = one_of(case, "avalanche", "slope", "angle_deg")
    slope = float(val) if name == "slope" else slope_from_angle(val)
    m, sc = case.material(), case.scales()
    try:
        if a["mesh"]:
            ref = load_reference_mesh(a["mesh"], a["L"], a["degree"])
        else:
            levels = np.linspace(0, 1, a["Nz"] + 1) ** a["grading"]
            ref = structured_mesh(a["L"], a["Nx"], a["Nz"], a["cells"], a["degree"], levels)
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    prob = AvalancheProblem(ref, slope, m, sc)
    fi = FirstIntegral(slope, m, sc)
    hs, _ = fi.fold()
    if not math.isfinite(hs):
        raise CaseError(f"{case.path}: slope {slope:g} is below delta_stop: no flow, h_stop = inf")
    b, bump = case.section("bed"), case.section("bump")
    h_bed = b["thickness"] if b["thickness"] is not None else hs
    state = initial_state(prob, h_bed, bump["height"], bump["width"], bump["center"],
                          bump["shape"], case.section("initial")["rho"])
    return prob, state, {"slope": slope, "h_stop": hs, "h_bed": h_bed}


def _stepper(case, prob, state, log):
    t = case.section("time")
    return TimeStepper(prob, state, t["scheme"], dt=t["dt"], adaptive=t["adaptive"],
                       rtol=t["rtol"], atol=t["atol"], dt_min=t["dt_min"], dt_max=t["dt_max"],
                       newton_tol=t["newton_tol"], newton_max=t["newton_max"],
                       jacobian_age=t["jacobian_age"], error_norm=t["error_norm"],
                       anderson=t["anderson"], start=t["newton_start"],
                       front_cfl=t["front_cfl"], log=log)


def run_avalanche(case: Case, out: Path, progress=None, resume: bool = False):
    from ..drivers import RunResult

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    prob, state0, info = build_problem(case)
    w, o, tsec = case.section("wave"), case.section("output"), case.section("time")
    log_lines: list[str] = []
    logfile = out / "run.log"

    def log(msg):
        log_lines.append(msg)

    tracker = WaveTracker(prob, info["h_bed"], info["h_stop"], w["threshold"],
                          w["velocity_fraction"], w["deposit_window"], w["window"], w["tolerance"])
    stepper = _stepper(case, prob, state0, log)
    vtu = VTUSeries(out)
    ck = Checkpoint(out / "checkpoint.npz")
    h = case_hash(case)
    n_out = 0
    resumed_from = None
    if resume and ck.exists():
        data, extra = ck.load()
        if extra.get("case_hash") != h:
            raise CaseError(f"{ck.path}: the checkpoint belongs to a different case "
                            f"(hash {extra.get('case_hash')} != {h}); remove it or run without "
                            "--resume")
        stepper.restore(data)
        tracker.load_state(extra["tracker"])
        vtu.restore(extra["vtu"])
        n_out = int(extra["n_out"])
        log_lines.extend(extra.get("log", []))
        resumed_from = stepper.t
        log(f"resumed from checkpoint at t = {stepper.t:.6g}")
    t_end = tsec["t_end"]
    interval = o["interval"]
    status = "end time reached"
    error = None

    profiles = {"t": [], "h": [], "surface_velocity": [], "static_layer": []}
    if resumed_from is not None and (out / "profiles.npz").exists():
        with np.load(out / "profiles.npz") as z:
            keep = z["t"] <= stepper.t + 1e-9
            profiles = {k: list(z[k][keep]) for k in profiles}

    def observe(st):
        cols = column_profiles_of(prob, st)
        snap = tracker.observe(st, cols)
        profiles["t"].append(st.t)
        for k in ("h", "surface_velocity", "static_layer"):
            profiles[k].append(np.asarray(cols[k], float))
        return cols, snap

    def save_profiles():
        with atomic_path(out / "profiles.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, x=prob.ref.x_col, **{k: np.asarray(v) for k, v in profiles.items()})

    if resumed_from is None:
        cols, snap = observe(stepper.state)
        vtu.write(prob, stepper.state, cols)
        n_out = 0
    steps_wall = time.perf_counter()
    nsteps0 = stepper.nstep
    last_dt = stepper.dt
    try:
        while stepper.t < t_end - 1e-9:
            t_next = min((n_out + 1) * interval, t_end)
            for si in stepper.advance(t_next):
                last_dt = si.dt
                if progress:
                    rate = (stepper.nstep - nsteps0) / max(time.perf_counter() - steps_wall, 1e-9)
                    progress(float(stepper.t), float(t_end),
                             f"dt={si.dt:.3g} steps/s={rate:.2f} newton={si.iterations}")
            n_out += 1
            cols, snap = observe(stepper.state)
            final = stepper.t >= t_end - 1e-9
            stationary = tracker.stationary()
            if (o["vtu_every"] and n_out % o["vtu_every"] == 0) or final or (
                    stationary and w["stop_when_stationary"]):
                vtu.write(prob, stepper.state, cols)
            write_timeseries(out / "timeseries.csv", tracker.rows())
            save_profiles()
            if n_out % case.section("checkpoint")["every"] == 0 or final:
                stepper.invalidate_jacobian()  # so that a resumed run is identical
                ck.save(stepper, {"case_hash": h, "tracker": tracker.state_dict(),
                                  "vtu": vtu.entries, "n_out": n_out, "log": log_lines,
                                  "t": stepper.t})
            if not snap.exists and len(tracker.snapshots) > 2 and \
                    not tracker.snapshots[-2].exists:
                status = "arrested: no moving layer left"
                break
            if stationary and w["stop_when_stationary"]:
                status = stationary_status(snap, prob.ref.L, info["h_bed"], w["threshold"])
                break
    except SolverStop as e:
        status = "stopped by the solver"
        error = e
        log(str(e))
    wall = time.perf_counter() - wall0
    with open(logfile, "w") as fh:
        fh.write("\n".join(log_lines) + ("\n" if log_lines else ""))
    final_state = stepper.state
    np.savez(out / "final_state.npz", t=final_state.t, rho=final_state.rho, h=final_state.h)
    save_profiles()
    files = [vtu.pvd, out / "timeseries.csv", out / "profiles.npz", out / "final_state.npz",
             logfile]
    summary = _summary(case, prob, tracker, stepper, info, status, wall, last_dt, resumed_from)
    from ..drivers import write_csv

    files.append(write_csv(out / "summary.csv", list(summary), [list(summary.values())]))
    if o["plots"]:
        from .plots import plot_spacetime, plot_timeseries, plot_wave, plot_wave_history, render_rho

        cols = column_profiles_of(prob, final_state)
        files.append(plot_wave(prob, final_state, cols, tracker, out / "wave.png",
                               title=case.data.get("name", "")))
        files.append(plot_timeseries(tracker, out / "timeseries.png"))
        files.append(plot_spacetime(out / "profiles.npz", out / "spacetime.png",
                                    title=case.data.get("name", "")))
        files.append(plot_wave_history(out / "profiles.npz", out / "wave_history.png",
                                       tracker.h_stop, title=case.data.get("name", "")))
        try:
            files.append(render_rho(prob, final_state, out / "rho.png", tracker))
        except Exception as e:  # no rendering back end: say so, keep the run
            log(f"pyvista rendering skipped: {e}")
    lines = _summary_lines(summary)
    if error is not None:
        lines.append(f"  ERROR: {error}")
        lines.append(f"  the last checkpoint ({ck.path}) and outputs up to t = "
                     f"{tracker.snapshots[-1].t:.6g} are valid")
    res = RunResult("avalanche", out, files, lines, summary, (prob, final_state, tracker))
    if error is not None:
        res.summary["error"] = str(error)
        raise _RunFailed(str(error), res, error.time, error.place) from None
    return res


class _RunFailed(SolverStop):
    """A run stopped by the solver; ``result`` holds what was written."""

    def __init__(self, message, result, time=math.nan, place=None):
        super().__init__(message, time, place)
        self.result = result


def _summary(case, prob, tracker, stepper, info, status, wall, last_dt, resumed_from):
    last = tracker.snapshots[-1]
    mass = tracker.series("mass")
    rates = tracker.rates()
    st = stepper.stats
    ncalls = max(st["newton_iterations"], 1)
    s = {
        "status": status,
        "t": float(stepper.t),
        "slope": info["slope"],
        "angle_deg": angle_from_slope(info["slope"]),
        "mu0": prob.material.mu0,
        "h_stop": info["h_stop"],
        "h_bed": info["h_bed"],
        "mesh": prob.ref.describe(),
        "wave_exists": bool(last.exists),
        "front_speed": rates.get("front_speed", math.nan),
        "tail_speed": rates.get("tail_speed", math.nan),
        "h_max": last.h_max,
        "width": last.width,
        "width_no_tail": last.width_no_tail,
        "deposit": last.deposit,
        "deposit_minus_bed": last.deposit - info["h_bed"],
        "excess_mass": last.excess_mass,
        "fluidized_fraction": last.fluidized_fraction,
        "surface_velocity_max": last.surface_velocity_max,
        "max_relative_mass_error": float(np.max(np.abs(mass - mass[0])) / mass[0]),
        "front_acceleration": rates.get("front_acceleration", math.nan),
        "dh_max_dt": rates.get("dh_max_dt", math.nan),
        "dwidth_dt": rates.get("dwidth_dt", math.nan),
        "dexcess_mass_dt": rates.get("dexcess_mass_dt", math.nan),
        "steps": stepper.nstep,
        "newton_iterations": st["newton_iterations"],
        "jacobians": st["jacobians"],
        "rejected_steps": st["rejected"],
        "step_cuts": st["cuts"],
        "travelling_starts": st["travelling_starts"],
        "last_dt": last_dt,
        "wall_seconds": wall,
        "seconds_per_newton_iteration": wall / ncalls,
        "resumed_from": resumed_from if resumed_from is not None else math.nan,
    }
    return s


def _summary_lines(s):
    f = lambda k, fmt=".4g": format(s[k], fmt) if isinstance(s[k], float) else str(s[k])  # noqa
    lines = [
        f"avalanche: slope {f('slope')} ({s['angle_deg']:.2f} deg), mu0 = {f('mu0')}, "
        f"h_stop = {f('h_stop', '.5g')}, bed {f('h_bed', '.5g')}; {s['mesh']}",
        f"  status at t = {s['t']:.6g}: {s['status']}",
        f"  front speed {f('front_speed')}, tail speed {f('tail_speed')}, h_max {f('h_max')}, "
        f"width {f('width')} (without the thin tail {f('width_no_tail')})",
        f"  deposit behind {f('deposit')} (bed + {f('deposit_minus_bed')}), excess mass "
        f"{f('excess_mass')}, fluidized fraction {f('fluidized_fraction')}",
        f"  drift: d(speed)/dt {f('front_acceleration')}, dh_max/dt {f('dh_max_dt')}, "
        f"dwidth/dt {f('dwidth_dt')}, d(excess mass)/dt {f('dexcess_mass_dt')}",
        f"  mass conserved to {s['max_relative_mass_error']:.2e} (relative)",
        f"  {s['steps']} steps, {s['newton_iterations']} Newton iterations, {s['jacobians']} "
        f"Jacobians, {s['rejected_steps']} rejected, {s['step_cuts']} cuts, "
        f"{s['travelling_starts']} travelling starts; wall {s['wall_seconds']:.1f} s",
    ]
    return lines
