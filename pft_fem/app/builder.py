"""The case -> problem builder of the moving-mesh kinds (``avalanche``,
``travelling_wave``): the sections that describe the problem, their consistency
checks, the mesh, the initial state (a steady profile, a bump, a jammed layer or a
wave file), the stepper's and the frame's options, the hash that checkpoints compare.

Case sections (all keys have defaults except the slope):

``[avalanche]``  ``slope`` or ``angle_deg``; ``L``, ``Nx``, ``Nz``, ``cells``
(``"tri"``/``"quad"``), ``degree`` (1/2), ``mesh`` (reference-mesh file in
``meshes/``, replaces the structured mesh), ``grading`` (``s`` levels
``s = (k/Nz)^grading``, 1 = uniform; > 1 refines towards the bed), ``domain``,
``surface_condition``, the front grading ``x_grading``, ``dx_front``, ``dx_far``,
``front_behind``, ``front_ahead``, ``growth``.

``[frame]`` the fields of :class:`~pft_fem.avalanche.frame.FrameOptions`.

``[bed]`` ``thickness`` or ``thickness_over_h_stop`` (default ``h_stop`` of the slope).

``[bump]`` the fields of :class:`~pft_fem.avalanche.initial.Bump`;
``[initial]`` ``rho = "profile" | "bump" | "jammed" | "wave"``, ``wave_file``,
``wave_scale``.

``[time]`` the fields of :class:`~pft_fem.params.StepperOptions`: ``dt``, ``scheme``,
``adaptive``, ``rtol``, ``atol``, ``error_norm``, ``dt_min``, ``dt_max``,
``newton_tol``, ``newton_max``, ``jacobian_age``, ``anderson``, ``newton_start``,
``front_cfl`` (the avalanche kind adds ``t_end``).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ..avalanche.frame import FrameOptions
from ..avalanche.initial import Bump, initial_state
from ..avalanche.mesh import MeshError, front_graded_vertices, load_reference_mesh, structured_mesh
from ..avalanche.problem import (
    SURFACE_CONDITION,
    SURFACE_CONDITIONS,
    AvalancheProblem,
    AvalancheState,
)
from ..params import ParameterError, StepperOptions, angle_from_slope
from ..steady.thresholds import first_integral
from ..travelling.wavefile import WaveFileError, load_wave
from .flowing import check_flowing_slope
from .inputs import input_digests
from .schema import SLOPE_KEYS, Case, CaseError, Key, one_of, section_from, slope_of

__all__ = ["SECTIONS", "MAX_CELLS", "MAX_ELEMENTS", "build_problem", "case_hash", "check_problem",
           "front_vertices", "frame_options", "mesh_of", "options", "read_state_file",
           "refuse_soft_law", "stepper_options", "unused_keys", "vtu_parameters"]

INF = math.inf
#: the most unknowns per field a case may ask for (more cannot finish in reasonable time)
#: the most elements (triangles or quads) of a moving mesh, as the case-file guide says
MAX_ELEMENTS = 200_000
MAX_CELLS = 2_000_000  # unknowns per field (P2 has four per cell)


def _k(t, default, low=-INF, high=INF, lo_open=False, hi_open=False, doc="", choices=()):
    return Key(t, default, low, high, lo_open, hi_open, choices, doc)



#: the sections that describe the problem
SECTIONS = {
    "avalanche": {
        **SLOPE_KEYS,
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
        "surface_condition": _k("choice", SURFACE_CONDITION, choices=SURFACE_CONDITIONS,
                                doc="at z = h: dz = zero vertical derivative of rho (the "
                                    "paper's), dn = zero normal derivative (natural)"),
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
    "time": section_from(StepperOptions),
}


def options(case: Case, cls, section, exclude=()):
    try:
        return cls(**{k: v for k, v in case.section(section).items() if k not in exclude})
    except ParameterError as e:
        raise CaseError(f"{case.path}: [{section}] {e}") from None


def stepper_options(case: Case) -> StepperOptions:
    """The stepper's options of ``[time]`` (without the run's end time).  With fixed
    steps (``adaptive = false``) the largest step is ``dt`` itself: the stepper never
    lengthens a fixed step, so ``dt_max`` cannot act (:func:`time_inert`)."""
    opts = options(case, StepperOptions, "time", exclude=("t_end",))
    return opts if opts.adaptive else opts.replace(dt_max=opts.dt)


def frame_options(case: Case) -> FrameOptions:
    return options(case, FrameOptions, "frame")


def refuse_soft_law(case: Case):
    """Kinds whose velocity is the rigid-grain column integral cannot apply Eq. 19."""
    if case.section("fluid_law").get("kind", "rigid") != "rigid":
        raise CaseError(f"{case.path}: [fluid_law] kind = 'soft' cannot be applied by a "
                        f"{case.kind} case: its column velocity integrates the rigid-grain law "
                        "(Eq. 26); remove the [fluid_law] section (or set kind = 'rigid')")


def _columns(case: Case) -> tuple[int, str]:
    """The number of cells along x the structured mesh will have, and what sets it."""
    a = case.section("avalanche")
    if a["x_grading"] != "front":
        return a["Nx"], f"Nx = {a['Nx']}"
    L = a["L"]
    fine = a["front_behind"] + a["front_ahead"]
    # the front-graded columns: the fine stretch, and geometric growth to dx_far
    # (an upper bound computed before the vertices are: a tiny dx_front is refused
    # without building millions of them)
    n_fine = min(fine, L) / a["dx_front"]
    if n_fine > MAX_CELLS:
        return int(n_fine), f"dx_front = {a['dx_front']:g} over {min(fine, L):g} grains"
    try:
        n = len(front_vertices(case)) - 1
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    return n, f"x_grading = 'front' (dx_front = {a['dx_front']:g}, dx_far = {a['dx_far']:g})"


def _check_cells(case: Case):
    a = case.section("avalanche")
    if not a.get("mesh"):  # (a 3-D case's section has neither mesh nor cells: quads)
        ncol, what = _columns(case)
        cells = ncol * a["Nz"] * a["degree"] ** 2
        kind = a.get("cells", "quad")
        elements = ncol * a["Nz"] * (2 if kind == "tri" else 1)
        if elements > MAX_ELEMENTS:
            raise CaseError(f"{case.path}: [avalanche] {what}, Nz = {a['Nz']}, cells = "
                            f"{kind!r} give {elements:,} elements ({ncol} columns), "
                            f"more than the limit of {MAX_ELEMENTS:,}")
        if cells > MAX_CELLS:
            raise CaseError(f"{case.path}: [avalanche] {what}, Nz = {a['Nz']}, degree = "
                            f"{a['degree']} give {cells:.3g} unknowns per field ({ncol} "
                            f"columns), more than the limit of {MAX_CELLS:.3g}")
    opts = stepper_options(case)
    if opts.adaptive and opts.dt > opts.dt_max:
        raise CaseError(f"{case.path}: [time] dt = {opts.dt:g} exceeds dt_max = "
                        f"{opts.dt_max:g}: need dt_min <= dt <= dt_max")


def _check_depth(case: Case, slope):
    """The deepest column (bed plus bump) must have a steady profile of bounded size."""
    from ..steady.problem import MAX_ELEMENTS, default_elements

    b, bump = case.section("bed"), case.section("bump")
    sc = case.scales()
    hs, _ = first_integral(slope, case.material(), sc).fold()
    if not math.isfinite(hs):
        return  # refused by build_problem: no flow on this slope
    if b["thickness"] is not None:
        said, h_bed = f"[bed] thickness = {b['thickness']:g}", b["thickness"]
    elif b["thickness_over_h_stop"] is not None:
        said = f"[bed] thickness_over_h_stop = {b['thickness_over_h_stop']:g}"
        h_bed = b["thickness_over_h_stop"] * hs
    else:
        said, h_bed = "a bed of h_stop", hs
    height = bump["height"] if case.section("initial")["rho"] != "wave" else 0.0
    if height:
        said += f" and [bump] height = {height:g}"
    with np.errstate(over="ignore"):
        deepest = float(h_bed) + max(float(height), 0.0)
    limit = MAX_ELEMENTS * 0.06 * sc.l_over_d
    if not deepest <= limit or default_elements(deepest, 2, sc.l_over_d) > MAX_ELEMENTS:
        raise CaseError(f"{case.path}: {said} give columns {deepest:.4g} grains deep, too "
                        f"deep for the initial steady profiles (about {limit:.4g} at most)")


def _check_wave_start(case: Case):
    """``[initial] rho = "wave"``: a wave file, an open domain, no bed of its own; the
    wave keys only with it."""
    ini, b = case.section("initial"), case.section("bed")
    if ini["rho"] != "wave":
        for key, default in (("wave_file", ""), ("wave_scale", 1.0)):
            if ini.get(key, default) != default:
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


def check_problem(case: Case):
    """The problem's consistency beyond the schema: the rigid law, one bed thickness,
    the size of the mesh, the options of the bump and the frame, the depth of the
    initial columns, a wave start, and a slope that flows where the start flows."""
    refuse_soft_law(case)
    slope = slope_of(case, "avalanche")
    one_of(case, "bed", "thickness", "thickness_over_h_stop", required=False)
    _check_cells(case)
    options(case, Bump, "bump")
    frame_options(case)
    _check_depth(case, slope)
    _check_wave_start(case)
    if case.section("initial")["rho"] in ("profile", "bump"):
        a = case.section("avalanche")
        key = "slope" if a.get("slope") is not None else "angle_deg"
        check_flowing_slope(case, f"[avalanche] {key}", slope)


def mesh_of(case: Case):
    """The reference mesh of ``[avalanche]``: a mesh file, or the structured mesh
    (uniform or front-graded columns, graded levels; quadrilaterals where the section has
    no ``cells``, as a 3-D case's, whose columns and levels it extrudes)."""
    a = case.section("avalanche")
    periodic = a["domain"] == "periodic"
    if a.get("mesh"):
        return load_reference_mesh(a["mesh"], a["L"], a["degree"], periodic=periodic,
                                   max_cells=MAX_ELEMENTS)
    levels = np.linspace(0, 1, a["Nz"] + 1) ** a["grading"]
    xv = front_vertices(case) if a["x_grading"] == "front" else None
    return structured_mesh(a["L"], a["Nx"], a["Nz"], a.get("cells", "quad"), a["degree"],
                           levels, periodic=periodic, x_vertices=xv)


def front_vertices(case: Case):
    """The column vertices of ``x_grading = "front"``."""
    a = case.section("avalanche")
    return front_graded_vertices(a["L"], case.section("frame")["target"] * a["L"], a["dx_front"],
                                 a["dx_far"], a["front_behind"], a["front_ahead"], a["growth"])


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
            n = f" ({len(front_vertices(case)) - 1} here)"
        except MeshError:
            n = ""
        return {"avalanche.Nx": f'x_grading = "front" sets the cells along x{n}'}
    return {}


#: the keys of the front grading of the columns (``x_grading = "front"``)
FRONT_GRADING = ("dx_front", "dx_far", "front_behind", "front_ahead", "growth")


def mesh_inert(case: Case) -> dict:
    """``{"avalanche.key": why}`` of the mesh keys that cannot act: the structured
    mesh's under a mesh file, the front grading's under uniform columns (see
    :func:`pft_fem.app.runner.inert_keys`).  (``Nx`` under the front grading stays a
    key without effect that ``case.toml`` comments, :func:`unused_keys`.)"""
    a = case.section("avalanche")
    if a.get("mesh"):
        why = (f"the mesh file {Path(a['mesh']).name} ([avalanche] mesh) sets the cells; the "
               "structured mesh's keys act only without one")
        return {f"avalanche.{k}": why
                for k in ("Nx", "Nz", "cells", "grading", "x_grading", *FRONT_GRADING)}
    if a["x_grading"] == "front":
        return {}
    why = ("x_grading = 'uniform' makes Nx equal columns; the front grading's keys act only "
           "with x_grading = 'front'")
    return {f"avalanche.{k}": why for k in FRONT_GRADING}


def frame_inert(case: Case, mode: str) -> dict:
    """``{"frame.key": why}`` of the frame keys that cannot act on a run whose frame
    has ``mode`` (:class:`~pft_fem.avalanche.frame.FrameController`: only ``front``
    reads target, gain, window and threshold, ``lab`` not even speed; target also
    places the fine columns of ``x_grading = "front"``).  (A wave start's moving frame
    starts at the wave's speed, not at ``speed``: not refused here, as the tests of
    that start set it to show it is not used.)"""
    a = case.section("avalanche")
    out = {}
    if mode != "front":
        why = (f"only a frame that follows the front (mode = 'front') reads it; the frame "
               f"here is {'the lab' if mode == 'lab' else 'fixed'} (mode = {mode!r})")
        out.update({f"frame.{k}": why for k in ("gain", "window", "threshold")})
        if a.get("mesh") or a["x_grading"] != "front":
            out["frame.target"] = (why + ", and no front grading of the columns "
                                   "(x_grading = 'front') is placed by it")
    if mode == "lab":
        out["frame.speed"] = ("the lab frame does not move (mode = 'lab'); speed acts with "
                              "mode = 'fixed' or 'front'")
    return out


def time_inert(case: Case) -> dict:
    """``{"time.key": why}`` of the stepper's keys that cannot act
    (:class:`~pft_fem.avalanche.stepper.TimeStepper`): the error control's with fixed
    steps; on an open domain the keys of the wave's measured translation (it needs
    periodic, equally spaced columns), on a periodic one ``max_undershoot``."""
    t, a = case.section("time"), case.section("avalanche")
    out = {}
    if not t["adaptive"]:
        why = ("adaptive = false: every step is dt (cut only when Newton fails, down to "
               "dt_min); the error control's keys act only with adaptive = true")
        out.update({f"time.{k}": why for k in ("rtol", "atol", "error_norm", "dt_max")})
    if a["domain"] == "open":
        why = ("the wave's translation, which it uses, is measured only on a periodic domain "
               "of equally spaced columns (domain here: 'open')")
        out.update({f"time.{k}": why for k in ("front_cfl", "translate_lu", "newton_start")})
    else:
        out["time.max_undershoot"] = ("it stops a front falling below the bed that enters an "
                                      "open domain; the domain here is periodic")
    return out


def case_hash(case: Case) -> str:
    """Hash of the resolved case (without output settings) and of the contents of the
    files it reads, for checkpoints."""
    d = case.resolved()
    for k in ("output", "output_dir", "name", "description", "checkpoint"):
        d.pop(k, None)
    d.get("time", {}).pop("t_end", None)  # a resumed run may be extended
    d.get("wave", {}).pop("stop_when_stationary", None)
    d["input_files"] = input_digests(case)  # a mesh or wave file replaced by another
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def read_state_file(path, where: str, ref, log=None, default_speed=None):
    """``(rho, h, speed, h_bed)`` of a ``wave.npz`` or ``final_state.npz`` (``speed``
    ``default_speed`` and ``h_bed`` None where the file holds none), checked
    (:func:`~pft_fem.travelling.wavefile.load_wave`); a state on another mesh is
    interpolated onto ``ref`` if the file names its columns and levels (from an open
    domain of another length with the inflow ends aligned, see
    :func:`~pft_fem.travelling.wave.place_on`).
    ``where`` names the key in the messages (a :class:`CaseError`)."""
    from ..travelling.wave import place_on, transfer

    try:
        w = load_wave(path)
    except WaveFileError as e:
        raise CaseError(f"{where} {e}") from None
    rho, h, grid = w.rho, w.h, w.grid
    speed = w.speed if w.speed is not None else default_speed
    other = grid is not None and not (
        len(grid[0]) == ref.ncol and len(grid[1]) == ref.nlev
        and np.allclose(grid[0], ref.x_col, rtol=0, atol=1e-9 * ref.L)
        and np.allclose(grid[1], ref.s_lev, rtol=0, atol=1e-12))  # the file's own mesh
    if rho.shape != (ref.N,) or h.shape != (ref.ncol,) or other:
        if grid is None:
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
    return rho, h, speed, w.h_bed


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


def _check_bump(case: Case, ref, bump):
    """The bump must lie in the domain and be resolved by the columns there."""
    if case.section("initial")["rho"] == "wave" or bump.height == 0:
        return
    c = ref.L / 4 if bump.center is None else bump.center
    if not 0 <= c <= ref.L:
        raise CaseError(f"{case.path}: [bump] center = {c:g} is outside the domain [0, "
                        f"{ref.L:g}]")
    x = np.asarray(ref.x_col, float)
    i = int(np.argmin(np.abs(x - c)))
    near = np.diff(x[max(i - 1, 0): i + 2])
    dx = float(np.max(near)) if near.size else ref.L
    if bump.width < 2 * dx:
        raise CaseError(f"{case.path}: [bump] width = {bump.width:g} is narrower than two "
                        f"column spacings at its center (dx = {dx:.3g} there): the columns "
                        "cannot represent it; widen the bump or refine the columns")


def build_problem(case: Case, ref=None):
    """``(problem, initial state, info)`` of a case: the mesh (``ref``, default
    :func:`mesh_of`), the :class:`~pft_fem.avalanche.problem.AvalancheProblem` and its
    first state; ``info`` holds the slope, ``h_stop``, ``h_bed`` and, for a wave start,
    ``wave_speed``."""
    a = case.section("avalanche")
    slope = slope_of(case, "avalanche")
    m, sc = case.material(), case.scales()
    try:
        ref = mesh_of(case) if ref is None else ref
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    hs, _ = first_integral(slope, m, sc).fold()
    if not math.isfinite(hs):
        raise CaseError(f"{case.path}: slope {slope:g} is below delta_stop: no flow, h_stop = inf")
    b = case.section("bed")
    bump = options(case, Bump, "bump")
    h_bed = (b["thickness"] if b["thickness"] is not None else
             hs * b["thickness_over_h_stop"] if b["thickness_over_h_stop"] is not None else hs)
    _check_bump(case, ref, bump)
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
            **prob.material.numbers(), "l/d": case.scales().l_over_d,
            "tau [sqrt(d/g)]": case.scales().tau, "L [d]": prob.ref.L,
            "h_stop [d]": info["h_stop"], "h_bed [d]": info["h_bed"],
            "element degree": prob.ref.degree}
