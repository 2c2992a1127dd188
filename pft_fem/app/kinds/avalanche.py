"""The ``avalanche`` case kind: build, run (with checkpoints and resume), report.

Case sections (all keys have defaults except the slope):

``[avalanche]``  ``slope`` or ``angle_deg``; ``L``, ``Nx``, ``Nz``, ``cells``
(``"tri"``/``"quad"``), ``degree`` (1/2), ``mesh`` (reference-mesh file in
``meshes/``, replaces the structured mesh), ``grading`` (``s`` levels
``s = (k/Nz)^grading``, 1 = uniform; > 1 refines towards the bed).

``[bed]`` ``thickness`` (default ``h_stop`` of the slope).

``[bump]`` ``shape``, ``height``, ``width``, ``center`` (default ``L/4``);
``[initial]`` ``rho = "profile" | "bump" | "jammed"``.

``[time]`` ``t_end`` and the fields of :class:`~pft_fem.params.StepperOptions`:
``dt``, ``scheme``, ``adaptive``, ``rtol``, ``atol``,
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
import re
import time
from pathlib import Path

import numpy as np

from ...avalanche.diagnostics import WaveOptions, WaveTracker, column_profiles_of, fate
from ...avalanche.frame import FrameController, FrameOptions
from ...avalanche.initial import Bump, initial_state
from ...avalanche.mesh import (
    MeshError,
    front_graded_vertices,
    load_reference_mesh,
    structured_mesh,
)
from ...avalanche.observers import (
    Checkpoint,
    Checkpointer,
    FinalState,
    LogWriter,
    ProfileRecorder,
    TimeSeriesWriter,
    VTUSeries,
    vertical_exaggeration,
)
from ...avalanche.problem import SURFACE_CONDITIONS, AvalancheProblem, AvalancheState
from ...avalanche.run import AvalancheRun
from ...avalanche.stepper import SolverStop, TimeStepper
from ...io import atomic_write
from ...params import ParameterError, StepperOptions, angle_from_slope
from ...steady.thresholds import first_integral
from ..flowing import check_flowing_slope
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key, one_of, section_from, slope_of

__all__ = ["run", "build_problem", "case_hash", "unused_keys", "KIND", "SECTIONS"]

INF = math.inf
KIND = "avalanche"
RESUMABLE = True
#: what a resumed run may change: its end time (to extend it), whether it stops when
#: stationary, and the plots drawn at its end
RESUME_MAY_CHANGE = ("time.t_end", "wave.stop_when_stationary", "output.plots")


def _k(t, default, low=-INF, high=INF, lo_open=False, hi_open=False, doc="", choices=()):
    return Key(t, default, low, high, lo_open, hi_open, choices, doc)


TEMPLATE = {
    "name": "solitary avalanche",
    "avalanche": {"slope": 0.633},
    "notes": ["The defaults are the paper's run (L = 400, 800 x 50 cells, to t = 1000: minutes).",
              "For a first look in seconds: [avalanche] L = 60, Nx = 120, Nz = 12;",
              "[bump] height = 5, width = 6, center = 15; [time] t_end = 20;",
              "[output] interval = 2; [wave] window = 8."],
}
SECTIONS = {
    "avalanche": {
        "slope": _k("float", None, 0, INF, True, True, "chute slope tan(phi)"),
        "angle_deg": _k("float", None, 0, 90, True, True, "chute angle in degrees"),
        "L": _k("float", 400.0, 0, 1e7, True, False, "domain length (grains)"),
        "Nx": _k("int", 800, 2, 10**6, doc="cells along x"),
        "Nz": _k("int", 50, 1, 10**5, doc="cells across the depth"),
        "cells": _k("choice", "tri", choices=("tri", "quad"),
                    doc="cell shape: triangles or quadrilaterals"),
        "degree": _k("int", 1, 1, 2, doc="polynomial degree of rho and h (P1/Q1 or P2/Q2)"),
        "mesh": _k("path", "", doc="reference-mesh file (meshio), replaces Nx, Nz"),
        "grading": _k("float", 1.0, 0, INF, True, True, "s = (k/Nz)^grading"),
        "domain": _k("choice", "periodic", choices=("periodic", "open"),
                     doc="periodic in x, or open: the bed enters at x = L, the deposit "
                         "leaves at x = 0"),
        "surface_condition": _k("choice", "dn", choices=SURFACE_CONDITIONS,
                                doc="at z = h: dn = zero normal derivative of rho (natural), "
                                    "dz = zero vertical derivative (the paper's)"),
        "x_grading": _k("choice", "uniform", choices=("uniform", "front"),
                        doc="columns: uniform (Nx), or fine at the front's target position "
                            "([frame] target) and coarse away from it"),
        "dx_front": _k("float", 0.5, 0, INF, True, True, "front grading: spacing at the front"),
        "dx_far": _k("float", 4.0, 0, INF, True, True, "front grading: largest spacing"),
        "front_behind": _k("float", 40.0, 0, INF, False, True,
                           "front grading: fine length behind the front (grains)"),
        "front_ahead": _k("float", 10.0, 0, INF, False, True,
                          "front grading: fine length ahead of the front (grains)"),
        "growth": _k("float", 1.05, 1, 2, False, False, "front grading: spacing ratio"),
    },
    "frame": section_from(FrameOptions),
    "bed": {"thickness": _k("float", None, 0, INF, True, True, "default: h_stop"),
            "thickness_over_h_stop": _k("float", None, 0, INF, True, True,
                                        "the bed thickness as a multiple of h_stop")},
    "bump": section_from(Bump),
    "initial": {"rho": _k("choice", "profile", choices=("profile", "bump", "jammed", "wave"),
                        doc="initial rho: the steady profile of each column's depth; bump: "
                            "that profile under the bump only, the bed jammed (an "
                            "erodible bed thicker than h_stop); jammed (rho = 1); or wave: "
                            "the travelling wave of wave_file (rho and h; the bed is the "
                            "wave's; a fixed or front frame starts at its speed, a lab frame "
                            "stays at rest; no [bed]; [bump] is not used)"),
                "wave_file": _k("path", "", doc="wave: a travelling_wave run's wave.npz "
                                                "(another mesh of the same L is interpolated)"),
                "wave_scale": _k("float", 1.0, 0, INF, True, True,
                                 "wave: h - h_bed multiplied by this (a perturbation of "
                                 "the wave's excess mass)")},
    "time": section_from(StepperOptions, t_end=_k("float", 1000.0, 0, INF, True, True,
                                                  "end time")),
    "output": {
        "interval": _k("float", 10.0, 0, INF, True, True, "time between diagnostics"),
        "vtu_every": _k("int", 1, 0, 10**6, doc="a VTU every n diagnostics (0: first/last)"),
        "plots": _k("bool", True, doc="write the PNG figures at the end"),
        "log": _k("choice", "intervals", choices=("intervals", "steps"),
                  doc="run.log: one line per output interval (with step changes, cuts, "
                      "rejections, stationarity checks), or also one per step"),
    },
    "checkpoint": {"every": _k("int", 5, 1, 10**6, doc="diagnostics between checkpoints")},
    "wave": section_from(WaveOptions),
}


def _options(case: Case, cls, section, exclude=()):
    try:
        return cls(**{k: v for k, v in case.section(section).items() if k not in exclude})
    except ParameterError as e:
        raise CaseError(f"{case.path}: [{section}] {e}") from None


#: limits of what an avalanche case may ask for (more cannot finish in reasonable time)
MAX_CELLS = 2_000_000
MAX_STEPS = 10_000_000
MAX_OUTPUTS = 100_000


def refuse_soft_law(case: Case):
    """Kinds whose velocity is the rigid-grain column integral cannot apply Eq. 19."""
    if case.section("fluid_law").get("kind", "rigid") != "rigid":
        raise CaseError(f"{case.path}: [fluid_law] kind = 'soft' cannot be applied by a "
                        f"{case.kind} case: its column velocity integrates the rigid-grain law "
                        "(Eq. 26); remove the [fluid_law] section (or set kind = 'rigid')")


def _check_sizes(case: Case):
    a, t, o = case.section("avalanche"), case.section("time"), case.section("output")
    if not a["mesh"]:
        cells = a["Nx"] * a["Nz"] * a["degree"] ** 2
        if cells > MAX_CELLS:
            raise CaseError(f"{case.path}: [avalanche] Nx = {a['Nx']}, Nz = {a['Nz']}, degree = "
                            f"{a['degree']} give {cells:.3g} unknowns per field, more than the "
                            f"limit of {MAX_CELLS:.3g}")
    opts = _options(case, StepperOptions, "time", exclude=("t_end",))
    if opts.dt > opts.dt_max:
        raise CaseError(f"{case.path}: [time] dt = {opts.dt:g} exceeds dt_max = "
                        f"{opts.dt_max:g}: need dt_min <= dt <= dt_max")
    if t["t_end"] / opts.dt_max > MAX_STEPS:
        raise CaseError(f"{case.path}: [time] t_end = {t['t_end']:g} with dt_max = "
                        f"{opts.dt_max:g} needs more than {MAX_STEPS:.3g} steps")
    if t["t_end"] / o["interval"] > MAX_OUTPUTS:
        raise CaseError(f"{case.path}: [output] interval = {o['interval']:g} gives "
                        f"{t['t_end'] / o['interval']:.3g} outputs to t_end = {t['t_end']:g}, "
                        f"more than the limit of {MAX_OUTPUTS}")


def _check_depth(case: Case, slope):
    """The deepest column (bed plus bump) must have a steady profile of bounded size."""
    from ...steady.problem import MAX_ELEMENTS, default_elements

    b, bump = case.section("bed"), case.section("bump")
    if b["thickness"] is None and b["thickness_over_h_stop"] is None:
        return
    sc = case.scales()
    hs, _ = first_integral(slope, case.material(), sc).fold()
    key, h_bed = (("thickness", b["thickness"]) if b["thickness"] is not None
                  else ("thickness_over_h_stop", b["thickness_over_h_stop"] * hs))
    deepest = h_bed + bump["height"]
    if math.isfinite(deepest) and default_elements(deepest, 2, sc.l_over_d) > MAX_ELEMENTS:
        raise CaseError(f"{case.path}: [bed] {key} = {b[key]:g} gives columns {deepest:.4g} "
                        f"grains deep (with the bump), too deep for the initial steady profiles "
                        f"(about {MAX_ELEMENTS * 0.06 * sc.l_over_d:.4g} at most)")


def _check_wave_start(case: Case):
    """``[initial] rho = "wave"``: a wave file, an open domain, no bed of its own; the
    wave keys only with it."""
    ini, b = case.section("initial"), case.section("bed")
    if ini["rho"] != "wave":
        for key, default in (("wave_file", ""), ("wave_scale", 1.0)):
            if ini[key] != default:
                raise CaseError(f"{case.path}: [initial] {key} is used only with "
                                f"rho = 'wave' (rho is {ini['rho']!r})")
        return
    if not ini["wave_file"]:
        raise CaseError(f"{case.path}: [initial] rho = 'wave' needs wave_file (a "
                        "travelling_wave run's wave.npz)")
    if case.section("avalanche")["domain"] != "open":
        raise CaseError(f"{case.path}: [initial] rho = 'wave' needs [avalanche] domain = "
                        "'open' (a travelling wave lives on the open co-moving domain)")
    for key in ("thickness", "thickness_over_h_stop"):
        if b[key] is not None:
            raise CaseError(f"{case.path}: [bed] {key} cannot be set with [initial] rho = "
                            "'wave': the bed is the wave's")


def read_state_file(path, where: str, ref, log=None, default_speed=None):
    """``(rho, h, speed, h_bed)`` of a ``wave.npz`` or ``final_state.npz`` (``speed``
    ``default_speed`` and ``h_bed`` None where the file holds none), checked; a state on
    another mesh is interpolated onto ``ref`` if the file names its columns and levels
    (from an open domain of another length with the inflow ends aligned, see
    :func:`~pft_fem.travelling.wave.place_on`).
    ``where`` names the key in the messages (a :class:`CaseError`)."""
    import zipfile

    from ...travelling.wave import place_on, transfer

    try:
        with np.load(path, allow_pickle=False) as z:
            rho, h = np.asarray(z["rho"], float), np.asarray(z["h"], float)
            speed = float(z["speed"]) if "speed" in z.files else default_speed
            hb = float(z["h_bed"]) if "h_bed" in z.files else None
            grid = (z["x_col"], z["s_lev"]) if "x_col" in z.files else None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError, TypeError) as e:
        raise CaseError(f"{where} {path} is unreadable ({type(e).__name__}: {e}); it must "
                        "be a wave.npz or a final_state.npz written by pft run") from None
    if not (np.all(np.isfinite(rho)) and np.all(np.isfinite(h))
            and (speed is None or math.isfinite(speed))):
        raise CaseError(f"{where} {path} holds NaN or infinite values")
    other = grid is not None and not (
        len(grid[0]) == ref.ncol and len(grid[1]) == ref.nlev
        and np.allclose(grid[0], ref.x_col, rtol=0, atol=1e-9 * ref.L)
        and np.allclose(grid[1], ref.s_lev, rtol=0, atol=1e-12))  # the file's own mesh
    if rho.shape != (ref.N,) or h.shape != (ref.ncol,) or other:
        if grid is None or rho.size != grid[0].size * grid[1].size or h.size != grid[0].size:
            raise CaseError(f"{where} {path} holds a state of {rho.size} values and {h.size} "
                            f"columns; this mesh has {ref.N} and {ref.ncol} (a wave.npz of "
                            "another mesh is interpolated)")
        x0 = np.asarray(grid[0], float)
        longer = not ref.periodic and abs(x0[-1] - x0[0] - ref.L) > 1e-9 * ref.L
        try:  # open: the inflow ends aligned (the same length: plain interpolation)
            rho, h = (transfer(rho, h, x0, grid[1], ref) if ref.periodic else
                      place_on(ref, rho, h, x0, grid[1]))
        except (ParameterError, ValueError) as e:
            raise CaseError(f"{where} {path}: {e}") from None
        if log is not None:
            log(f"start: {path} interpolated from {grid[0].size} x {grid[1].size} onto "
                f"{ref.ncol} x {ref.nlev} nodes"
                + (f" (its domain [0, {x0[-1]:g}] put on [0, {ref.L:g}] with the inflow "
                   "ends aligned, the deposit extended or cut)" if longer else ""))
    return rho, h, speed, hb


def _wave_start(case: Case, prob_ref):
    """``(rho, h, speed, h_bed)`` of ``[initial] wave_file``, its ``h - h_bed`` scaled by
    ``wave_scale``."""
    ini = case.section("initial")
    where = f"{case.path}: [initial] wave_file"
    rho, h, speed, hb = read_state_file(ini["wave_file"], where, prob_ref)
    if speed is None or hb is None:
        raise CaseError(f"{where} {ini['wave_file']} holds no wave speed or bed thickness: "
                        "it must be a travelling_wave run's wave.npz")
    return rho, hb + ini["wave_scale"] * (h - hb), speed, hb


def check(case: Case):
    refuse_soft_law(case)
    slope = slope_of(case, "avalanche")
    one_of(case, "bed", "thickness", "thickness_over_h_stop", required=False)
    _check_sizes(case)
    _options(case, Bump, "bump")
    _options(case, WaveOptions, "wave")
    _options(case, FrameOptions, "frame")
    _check_depth(case, slope)
    _check_wave_start(case)
    if case.section("initial")["rho"] in ("profile", "bump"):
        a = case.section("avalanche")
        key = "slope" if a.get("slope") is not None else "angle_deg"
        check_flowing_slope(case, f"[avalanche] {key}", slope)


def _mesh(case: Case):
    a = case.section("avalanche")
    periodic = a["domain"] == "periodic"
    if a["mesh"]:
        return load_reference_mesh(a["mesh"], a["L"], a["degree"], periodic=periodic)
    levels = np.linspace(0, 1, a["Nz"] + 1) ** a["grading"]
    xv = _front_vertices(case) if a["x_grading"] == "front" else None
    return structured_mesh(a["L"], a["Nx"], a["Nz"], a["cells"], a["degree"], levels,
                           periodic=periodic, x_vertices=xv)


def unused_keys(case: Case) -> dict:
    """``{"section.key": why}`` of the keys that have no effect on this case's mesh: Nx
    (and Nz, cells, grading, x_grading) under a mesh file, Nx under ``x_grading =
    "front"`` (which sets the columns).  ``case.toml`` writes them as comments."""
    a = case.section("avalanche")
    if a.get("mesh"):
        why = f"the mesh file {Path(a['mesh']).name} sets the cells"
        return {f"avalanche.{k}": why for k in ("Nx", "Nz", "cells", "grading", "x_grading")}
    if a.get("x_grading") == "front":
        try:
            n = f" ({len(_front_vertices(case)) - 1} here)"
        except MeshError:
            n = ""
        return {"avalanche.Nx": f'x_grading = "front" sets the cells along x{n}'}
    return {}


def _front_vertices(case: Case):
    a = case.section("avalanche")
    return front_graded_vertices(a["L"], case.section("frame")["target"] * a["L"], a["dx_front"],
                                 a["dx_far"], a["front_behind"], a["front_ahead"], a["growth"])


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
    slope = slope_of(case, "avalanche")
    m, sc = case.material(), case.scales()
    try:
        ref = _mesh(case)
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    hs, _ = first_integral(slope, m, sc).fold()
    if not math.isfinite(hs):
        raise CaseError(f"{case.path}: slope {slope:g} is below delta_stop: no flow, h_stop = inf")
    b = case.section("bed")
    bump = _options(case, Bump, "bump")
    h_bed = (b["thickness"] if b["thickness"] is not None else
             hs * b["thickness_over_h_stop"] if b["thickness_over_h_stop"] is not None else hs)
    info = {"slope": slope, "h_stop": hs, "h_bed": h_bed}
    if case.section("initial")["rho"] == "wave":
        rho, h, info["wave_speed"], h_bed = _wave_start(case, ref)
        info["h_bed"] = h_bed
        state = AvalancheState(0.0, rho, h)
    prob = AvalancheProblem(ref, slope, m, sc, surface_condition=a["surface_condition"],
                            inflow_thickness=None if ref.periodic else h_bed)
    if case.section("initial")["rho"] != "wave":
        state = initial_state(prob, h_bed, bump.height, bump.width, bump.center, bump.shape,
                              case.section("initial")["rho"])
    return prob, state, info


def vtu_parameters(case: Case, prob, info) -> dict:
    """The run's parameters for the VTU field data (names carry the units)."""
    return {"slope tan(phi)": info["slope"], "angle [deg]": angle_from_slope(info["slope"]),
            **prob.material.as_dict(), "l/d": case.scales().l_over_d,
            "tau [sqrt(d/g)]": case.scales().tau, "L [d]": prob.ref.L,
            "h_stop [d]": info["h_stop"], "h_bed [d]": info["h_bed"],
            "element degree": prob.ref.degree}


def _assemble_run(case: Case, out: Path, context: RunContext):
    """The run (stepper, tracker, observers) of a case, resumed if asked."""
    prob, state0, info = build_problem(case)
    w, o = case.section("wave"), case.section("output")
    wave = _options(case, WaveOptions, "wave")
    tracker = WaveTracker(prob, info["h_bed"], info["h_stop"], wave)
    fo = _options(case, FrameOptions, "frame")
    if "wave_speed" in info:  # a wave start: the frame starts at the wave's speed
        fo = fo.replace(speed=info["wave_speed"])
    frame = (FrameController(fo, prob.ref.x_col, prob.ref.L, info["h_bed"])
             if fo.mode != "lab" else None)
    stepper = TimeStepper(prob, state0, options=_options(case, StepperOptions, "time",
                                                         exclude=("t_end",)), frame=frame)
    h = case_hash(case)
    # one vertical exaggeration for open_in_paraview.py and rho.png (from the first state)
    info["exaggeration"] = vertical_exaggeration(prob.ref.L, float(np.max(state0.h)))
    observers = [VTUSeries(out, every=o["vtu_every"], parameters=vtu_parameters(case, prob, info),
                           paraview_script=True, exaggeration=info["exaggeration"]),
                 TimeSeriesWriter(out / "timeseries.csv"),
                 ProfileRecorder(out / "profiles.npz"), FinalState(out / "final_state.npz"),
                 Checkpointer(out / "checkpoint.npz", case.section("checkpoint")["every"],
                              {"case_hash": h}), LogWriter(out / "run.log")]
    run = _Run(prob, stepper, tracker, case.section("time")["t_end"], o["interval"],
               observers, context.progress, w["stop_when_stationary"],
               log_steps=o["log"] == "steps")
    run.log(f"mesh: {prob.ref.describe()}" + "".join(
        f"; [{k.split('.')[0]}] {k.split('.')[1]} not used: {why}"
        for k, why in unused_keys(case).items()))
    ck = Checkpoint(out / "checkpoint.npz")
    if context.resume and ck.exists():
        data, extra = _load_checkpoint(ck, out)
        if extra.get("case_hash") != h:
            raise CaseError(f"{ck.path}: the checkpoint belongs to a different case "
                            f"(hash {extra.get('case_hash')} != {h}); run with --overwrite to "
                            "start again")
        try:
            run.resume(data, extra)
        except (KeyError, ValueError, TypeError, IndexError) as e:
            raise _unreadable(ck.path, f"{type(e).__name__}: {e}") from None
    return run, info, ck


def _unreadable(path, why):
    return CaseError(f"the checkpoint {path} is unreadable ({why}); run with --overwrite to "
                     "start again (or without --resume into another folder)")


def _load_checkpoint(ck, out: Path):
    """The checkpoint's arrays and metadata, and a readable ``profiles.npz``; or a
    clear error naming the file."""
    import zipfile

    try:
        data, extra = ck.load()
        if not isinstance(extra, dict) or "tracker" not in extra or "nhist" not in data:
            raise KeyError("its metadata are incomplete")
        state = re.compile(r"(rho|h|t|budget)\d+$")  # the kept states must be finite
        bad = [k for k, v in data.items() if np.issubdtype(v.dtype, np.number)
               and (np.any(np.isnan(v)) or state.match(k) and not np.all(np.isfinite(v)))]
        if bad:
            raise ValueError(f"{bad[0]} holds NaN or infinite values")
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError, TypeError) as e:
        raise _unreadable(ck.path, f"{type(e).__name__}: {e}") from None
    prof = out / "profiles.npz"
    if prof.exists():
        try:
            with np.load(prof) as z:
                for k in z.files:
                    z[k]
        except (OSError, EOFError, zipfile.BadZipFile, ValueError) as e:
            raise CaseError(f"{prof} is unreadable ({type(e).__name__}: {e}); run with "
                            "--overwrite to start again") from None
    return data, extra


class _Run(AvalancheRun):
    """An avalanche run whose checkpoints also keep the last step taken, so that a run
    resumed from its last checkpoint reports the ``last_dt`` of the uninterrupted one."""

    _saved_dt = None

    def checkpoint_state(self):
        return {**super().checkpoint_state(), "last_dt": self.outcome.last_dt}

    def resume(self, data, extra):
        super().resume(data, extra)
        self._saved_dt = extra.get("last_dt")

    def run(self):
        n0 = self.stepper.nstep
        outcome = super().run()
        if self._saved_dt is not None and self.stepper.nstep == n0:
            outcome.last_dt = float(self._saved_dt)
        return outcome


def _plots(case, run, out, files, zscale=None):
    from ...plots.avalanche import (
        plot_spacetime,
        plot_timeseries,
        plot_wave,
        plot_wave_history,
        render_rho,
    )

    prob, tracker, final_state = run.problem, run.tracker, run.stepper.state
    title = case.data.get("name", "")
    cols = column_profiles_of(prob, final_state)
    files.append(plot_wave(prob, final_state, cols, tracker, out / "wave.png", title=title))
    files.append(plot_timeseries(tracker, out / "timeseries.png", title=title))
    files.append(plot_spacetime(out / "profiles.npz", out / "spacetime.png", title=title))
    files.append(plot_wave_history(out / "profiles.npz", out / "wave_history.png",
                                   tracker.h_stop, title=title))
    try:
        files.append(render_rho(prob, final_state, out / "rho.png", tracker, zscale))
    except Exception as e:  # no rendering back end: say so, keep the run
        run.log(f"pyvista rendering skipped: {e}")


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    run_, info, ck = _assemble_run(case, out, context)
    outcome = run_.run()
    wall = time.perf_counter() - wall0
    files = [out / "avalanche.pvd", out / "avalanche_surface.pvd", out / "open_in_paraview.py",
             out / "timeseries.csv", out / "profiles.npz", out / "final_state.npz",
             out / "run.log"]
    summary = _summary(case, run_.problem, run_.tracker, run_.stepper, info, outcome.status,
                       wall, outcome.last_dt, outcome.resumed_from)
    row = {k: v for k, v in summary.items() if k != "_notes"}
    files.append(write_csv(out / "summary.csv", list(row), [list(row.values())]))
    if case.section("output")["plots"]:
        try:
            _plots(case, run_, out, files, info.get("exaggeration"))
        except Exception as e:
            if outcome.error is None:
                raise
            outcome.log.append(f"plots skipped after the solver stopped: {e}")
    with atomic_write(out / "run.log", "w") as fh:
        fh.write("\n".join(outcome.log) + ("\n" if outcome.log else ""))
    lines = _summary_lines(summary)
    summary.pop("_notes", None)
    error = outcome.error
    res = RunResult("avalanche", out, files, lines, summary,
                    (run_.problem, run_.stepper.state, run_.tracker))
    if error is not None:
        lines.append(f"  ERROR: {error}")
        valid = (f"the last checkpoint ({ck.path}) and outputs up to t = "
                 f"{run_.tracker.snapshots[-1].t:.6g} are valid" if ck.exists() else
                 f"no checkpoint was written yet; outputs up to t = "
                 f"{run_.tracker.snapshots[-1].t:.6g} are valid")
        lines.append(f"  {valid}")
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
    wave_fate = fate(tracker, tracker.window)
    if last.lapped:
        status += (" (measured after the front reached ground the wave had passed over, "
                   "at t = " + format(next(x.t for x in tracker.snapshots if x.lapped), ".4g")
                   + ": a wave of the periodic domain)")
    rates = tracker.rates()
    st = stepper.stats
    ncalls = max(st["newton_iterations"], 1)
    s = {
        "status": status,
        "t": float(stepper.t),
        "slope": info["slope"],
        "angle_deg": angle_from_slope(info["slope"]),
        **_parameters(case, prob),
        "h_stop": info["h_stop"],
        "h_bed": info["h_bed"],
        "mesh": prob.ref.describe(),
        "h_bed_over_h_stop": info["h_bed"] / info["h_stop"],
        "wave_exists": bool(last.exists),
        "fate": wave_fate[0],
        "excess_mass_rate": wave_fate[1],
        "decay_time": wave_fate[2],
        "lapped": bool(last.lapped),
        "lapped_at": next((x.t for x in tracker.snapshots if x.lapped), math.nan),
        "frame": f"{stepper.frame.options.mode}" if stepper.frame is not None else "lab",
        "frame_position": stepper.frame_position,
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
        "vmax_behind_front": _vmax_behind_front(prob, stepper.state, last),
        "max_relative_mass_error": float(np.nanmax(np.abs(tracker.series("mass_drift")))),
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
    notes = _undefined(s, tracker)
    for k in notes:
        s[k] = math.nan
    if notes.get("front_speed", "").startswith("not measured yet"):
        s.update(fate="not decided yet", excess_mass_rate=math.nan, decay_time=math.nan)
    s["undefined"] = "; ".join(f"{k}: {v}" for k, v in notes.items())
    s["_notes"] = notes
    return s


def _vmax_behind_front(prob, state, last) -> float:
    """How far behind the front the surface velocity of ``state`` is largest (grains;
    NaN without a wave): the surface-velocity peak of Fig. 10."""
    if not last.exists:
        return math.nan
    x = prob.ref.x_col
    xv = float(x[int(np.argmax(column_profiles_of(prob, state)["surface_velocity"]))])
    if prob.ref.periodic:
        return float((last.x_front - xv) % prob.ref.L)
    return float(last.x_front - last.frame_position - xv)


def _parameters(case, prob) -> dict:
    """The material, the scales and the fluid law of the run (for summary.csv)."""
    law = case.section("fluid_law")
    out = {**prob.material.as_dict(), **case.scales().as_dict(), "fluid_law": law["kind"]}
    if law["kind"] != "rigid":
        out.update({f"fluid_law_{k}": law[k] for k in ("alpha", "beta", "xi")})
    return out


_RATES = ("front_speed", "tail_speed", "front_acceleration", "dh_max_dt", "dwidth_dt",
          "dexcess_mass_dt")


def _undefined(s, tracker) -> dict:
    """``{summary key: why it has no value}`` for the diagnostics that are undefined at
    the end of the run: no wave, a moving layer over the whole domain (no front, no
    tail, no deposit), a run shorter than the measuring window, no ground behind the
    moving layer."""
    notes = {}
    t = tracker.series("t")
    if not s["wave_exists"]:
        why = ("no wave (no bump above the bed: the layer flows uniformly)"
               if s["fate"] == "whole layer flows" else "no wave (no moving layer)")
        for k in ("width", "width_no_tail", "deposit", "deposit_minus_bed", *_RATES):
            notes[k] = why
        return notes
    if s["fate"] == "whole layer flows":
        why = "the whole layer flows (no front, tail or deposit)"
        for k in ("width_no_tail", "deposit", "deposit_minus_bed", *_RATES):
            notes[k] = why
        return notes
    span = float(t[-1] - t[0]) if len(t) else 0.0
    n = int(np.count_nonzero(t >= t[-1] - tracker.window)) if len(t) else 0
    if span < tracker.window or n < 4:
        why = (f"not measured yet (the run covers {span:.4g} of the {tracker.window:g} time "
               "units of [wave] window)" if span < tracker.window else
               f"not measured ({n} outputs in [wave] window, 4 needed)")
        notes.update({k: why for k in _RATES})
    if not math.isfinite(s["deposit"]):
        why = "none yet (no ground behind the moving layer in the domain)"
        notes.update(deposit=why, deposit_minus_bed=why)
    for k in _RATES:
        if k not in notes and not math.isfinite(s[k]):
            notes[k] = "not measured (the front or tail was not found in the whole window)"
    return notes


_LABELS = {"front_speed": "front speed", "tail_speed": "tail speed", "h_max": "h_max",
           "width": "width", "width_no_tail": "width without the thin tail",
           "deposit": "deposit behind", "deposit_minus_bed": "deposit - bed",
           "excess_mass": "excess mass", "fluidized_fraction": "fluidized fraction",
           "front_acceleration": "d(speed)/dt", "dh_max_dt": "dh_max/dt",
           "dwidth_dt": "dwidth/dt", "dexcess_mass_dt": "d(excess mass)/dt"}


def _values(s, notes, keys, prefix="  "):
    """``"  label value, ..."`` of the keys that have a value ("" if none has)."""
    given = [f"{_LABELS[k]} {s[k]:.4g}" for k in keys if k not in notes]
    return prefix + ", ".join(given) if given else ""


def _summary_lines(s):
    notes = s.get("_notes", {})
    lines = [
        f"avalanche: slope {s['slope']:.4g} ({s['angle_deg']:.2f} deg), mu0 = {s['mu0']:.4g}, "
        f"h_stop = {s['h_stop']:.5g}, bed {s['h_bed']:.5g}; {s['mesh']}",
        f"  status at t = {s['t']:.6g}: {s['status']}; fate of the wave: {s['fate']}"
        + (f" (decay time {s['decay_time']:.3g})" if s["fate"] == "decays" else ""),
        _values(s, notes, ("front_speed", "tail_speed", "h_max", "width", "width_no_tail")),
        _values(s, notes, ("deposit", "deposit_minus_bed", "excess_mass", "fluidized_fraction")),
        _values(s, notes, ("front_acceleration", "dh_max_dt", "dwidth_dt", "dexcess_mass_dt"),
                "  drift: "),
    ]
    why = {}
    for k, note in notes.items():
        why.setdefault(note, []).append(_LABELS.get(k, k))
    lines += [f"  {', '.join(labels)}: {note}" for note, labels in why.items()]
    lines += [
        f"  mass conserved to {s['max_relative_mass_error']:.2e} (relative)",
        f"  {s['steps']} steps, {s['newton_iterations']} Newton iterations, {s['jacobians']} "
        f"Jacobians, {s['rejected_steps']} rejected, {s['step_cuts']} cuts, "
        f"{s['travelling_starts']} travelling starts; wall {s['wall_seconds']:.1f} s",
    ]
    return [x for x in lines if x]
