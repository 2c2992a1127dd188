"""The ``travelling_wave`` kind: a solitary avalanche computed directly, its
stability, and (with a ``[continuation]`` section) its family.

The case holds an avalanche case's sections (mesh, material, slope, bed, bump,
frame, time; usually by ``include``): the domain must be open.  The start:

* ``start = "run"`` (default): the co-moving time-dependent run of those sections to
  ``start_time``; its state (slowly changing: the waves are nearly steady along
  their family) starts Newton with the bed thickness free at the state's excess
  mass, which lands on the family; the wave is then continued in the bed
  thickness to ``h_bed_over_h_stop`` (or ``[bed]``) unless ``fixed = "excess_mass"``.
* ``start = "file"``: ``start_file``, a ``wave.npz`` of an earlier run (or an
  avalanche run's ``final_state.npz`` with ``start_speed``).

Outputs: ``summary.csv`` (speed, bed, excess mass, height, widths, deposit, static
layer under the peak, the spectrum's stability and growth rate, and the mass mode:
``dh_bed_dM``, ``dspeed_dM``, ``mass_mode_rate`` = -c dh_bed/dM and
``mass_mode_stable``, whether a wave of another mass on this wave's bed returns to it;
see :class:`~pft_fem.travelling.spectrum.MassMode`; and ``tangency_speed``,
``tangency_h``: the speed the wave's bed selects through the steady flux,
:func:`~pft_fem.travelling.tangency.tangency`), ``wave.npz`` (a restart),
``spectrum.csv``, ``wave.pvd`` (the wave; and its leading mode if unstable),
``wave.png`` (Fig. 10b style), ``spectrum.png``; with continuation
``family.csv`` and ``family.png``, written point by point (``points/``), and a killed
continuation resumes from its last point (rows of a family written without the
tangency columns get them when it resumes); with ``[continuation] transverse_every``,
the transverse stability of every n-th point as ``[transverse]`` says
(:mod:`pft_fem.travelling.transverse`: the ``transverse_*`` and
``bending_coefficient`` columns, ``transverse_family.png``).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

import numpy as np

from ...avalanche.diagnostics import WaveTracker
from ...avalanche.frame import FrameController
from ...avalanche.run import AvalancheRun
from ...avalanche.stepper import TimeStepper
from ...io import atomic_write, save_npz
from ...nonlinear import ConvergenceError
from ...params import Material, Scales
from ...travelling.continuation import CORRECTORS, Family, continue_family, family_at
from ...travelling.spectrum import EigenvalueError, mass_mode, spectrum
from ...travelling.tangency import tangency
from ...travelling.transverse import K_MAX, ROW_NAN, analyse
from ...travelling.wave import PARAMETERS, TravellingWaveProblem, vanishes
from ...travelling.wavefile import WaveFileError, load_wave, save_wave
from .. import builder
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key
from . import avalanche as aval

INF = math.inf
KIND = "travelling_wave"
RESUMABLE = True  # a killed family resumes from its last point
# a resumed family may be made longer or bounded differently
RESUME_MAY_CHANGE = ("continuation.steps", "continuation.min", "continuation.max",
                     "continuation.corrector",
                     "output.plots")
TEMPLATE = {
    "name": "travelling wave",
    "avalanche": {"slope": 0.633, "L": 700.0, "domain": "open", "surface_condition": "dz",
                  "x_grading": "front", "dx_front": 0.5, "dx_far": 2.0, "front_behind": 60.0,
                  "front_ahead": 15.0},
    "frame": {"mode": "front", "speed": 1.0, "target": 0.85},
    "bump": {"center": 540.0},
    "time": {"rtol": 3e-3, "atol": 3e-3},
    "notes": ["The avalanche sections set the start run (cases/solitary_32deg_open.toml)."],
}
SECTIONS = {
    **aval.SECTIONS,  # the start run's sections ([output]: its diagnostics interval)
    "travelling_wave": {
        "start": Key("choice", "run", choices=("run", "file"),
                     doc="start from a co-moving run of the avalanche sections, or a file"),
        "start_time": Key("float", 600.0, 0, INF, True, True, doc="run: time of the start"),
        "start_file": Key("path", "", doc="file: wave.npz, or final_state.npz with start_speed"),
        "start_speed": Key("float", None, 0, INF, True, True,
                           doc="file: the speed of a final_state.npz"),
        "fixed": Key("choice", "h_bed", choices=("h_bed", "excess_mass"),
                     doc="what is given: the bed thickness, or the excess mass (bed free)"),
        "excess_mass": Key("float", None, 0, INF, True, True,
                           doc="fixed excess_mass: its value (default: the start's)"),
        "phase": Key("float", 0.85, 0, 1, True, True,
                     doc="front position held, fraction of L, if the start has no front "
                         "(a start with one keeps it: the phase condition is put at its "
                         "column)"),
        "threshold": Key("float", 0.1, 0, INF, True, True, doc="front: h = h_bed + threshold"),
        "eigenvalues": Key("int", 10, 0, 100, doc="leading eigenvalues computed (0: none)"),
        "shift": Key("float", 0.01, -INF, INF, doc="shift of the eigenvalue search"),
        "scan_to": Key("float", 1.0, 0, INF, False, True,
                       doc="eigenvalues searched along the real axis up to this growth rate "
                           "(1/time): passes shifted to it and stepping back to the first "
                           "one's disc (0: the first pass only, the eigenvalues nearest "
                           "shift)"),
    },
    "continuation": {
        "parameter": Key("choice", "", choices=("",) + PARAMETERS,
                         doc="continue the wave in this parameter (empty: no continuation)"),
        "ds": Key("float", 0.05, 0, INF, True, True, doc="arclength step"),
        "steps": Key("int", 20, 1, 100_000, doc="points of the family"),
        "direction": Key("choice", 1, choices=(1, -1), doc="+1: increasing parameter first"),
        "min": Key("float", -INF, doc="stop below"),
        "max": Key("float", INF, doc="stop above"),
        "stability_every": Key("int", 1, 0, 100_000,
                               doc="spectrum of every n-th point (0: none)"),
        "values": Key("any", [], doc="the family at these parameter values only, in order "
                      "(natural continuation with a tangent predictor; ds, steps, direction, "
                      "min and max are then not used; empty: arclength)"),
        "transverse_every": Key("int", 0, 0, 100_000,
                                doc="transverse spectrum ([transverse]) of every n-th point "
                                    "(0: none)"),
        "corrector": Key("choice", "chord", choices=CORRECTORS,
                         doc="chord = iterate with a kept LU (Anderson-accelerated, Newton "
                         "if it fails), newton = a fresh Jacobian every iteration"),
        "flux_balance": Key("bool", False,
                            doc="family.csv also holds each point's flux_fraction (the "
                                "share of the steady flux of their depth its columns above "
                                "h_stop carry, weighted by their excess mass) and "
                                "flux_fraction_peak (at its highest column)"),
    },
    "transverse": {
        "k_min": Key("float", 0.0, 0.0, K_MAX, doc="smallest transverse wavenumber (1/grain)"),
        "k_max": Key("float", 1.0, 0.0, K_MAX, True, doc="largest transverse wavenumber "
                     "(1/grain)"),
        "num": Key("int", 30, 2, 1000, doc="wavenumbers, evenly spaced"),
        "eigenvalues": Key("int", 10, 2, 100, doc="eigenvalues per wavenumber (nearest shift)"),
        "shift": Key("float", 0.01, -INF, INF, doc="shift of the eigenvalue search"),
        "scan_to": Key("float", 0.0, 0.0, INF, False, True,
                       doc="also every real eigenvalue up to this growth rate (1/time; "
                           "0: the eigenvalues nearest shift only)"),
    },
}


def inert_keys(case: Case) -> dict:
    """The avalanche keys a travelling wave cannot use, the start keys of the other
    start and the arclength keys of a natural continuation (see
    :func:`pft_fem.app.runner.inert_keys`)."""
    out = wave_inert(case)
    out.update(_continuation_inert(case))
    cont = case.section("continuation")
    if not (cont["parameter"] and cont["transverse_every"]):
        out.update({f"transverse.{k}": "it sets the transverse spectrum of a family's points, "
                    "and [continuation] transverse_every (with a parameter) asks for none"
                    for k in SECTIONS["transverse"]})
    return out


def wave_inert(case: Case) -> dict:
    """The inert keys of the sections that set the wave (all but ``[continuation]``)."""
    from ...avalanche.diagnostics import WaveOptions

    out = {"time.t_end": "the start run ends at [travelling_wave] start_time",
           "checkpoint.every": "a travelling wave keeps no checkpoints (a family resumes "
                               "from the points it wrote)",
           "output.vtu_every": "the wave (and its unstable mode) is written as one VTU",
           "output.log": "run.log holds the solves of the wave, not the start run's steps"}
    out.update({f"wave.{k}": "the start run's diagnostics use the default [wave] options "
                "(the wave's front is [travelling_wave] threshold)"
                for k in WaveOptions.specs()})
    if case.section("travelling_wave")["start"] == "run":
        out.update({f"travelling_wave.{k}": "it is read only with start = 'file' (start is "
                    "'run')" for k in ("start_file", "start_speed")})
        mode = case.section("frame")["mode"]
        # (the start run's frame: a lab frame becomes one that follows the front)
        out.update(builder.frame_inert(case, "front" if mode == "lab" else mode))
        out.update(aval.bump_inert(case))
    else:
        out.update({k: "there is no start run with start = 'file'"
                    for k in ("travelling_wave.start_time", "output.interval")})
    out.update(builder.mesh_inert(case))
    out.update(builder.time_inert(case))
    return out


def _continuation_inert(case: Case) -> dict:
    """The arclength keys of ``[continuation]`` when ``values`` gives the family's
    parameter values (natural continuation, :func:`family_at`)."""
    cont = case.section("continuation")
    if not (cont["parameter"] and isinstance(cont["values"], list) and cont["values"]):
        return {}
    why = ("values gives the family's parameter values (natural continuation); the "
           "arclength keys act only with values = []")
    return {f"continuation.{k}": why for k in ("ds", "steps", "direction", "min", "max")}


def check_resume(case: Case, out: Path):
    """A resumed family goes on from the points it wrote: ``steps`` fewer than them, or
    ``min``/``max`` that leave some of them outside, cannot be given (``family.csv``
    would keep them while ``case.toml`` says otherwise).  Refused before the folder is
    touched; a family of another parameter is left to the folder's check."""
    cont = case.section("continuation")
    name, path = cont["parameter"], Path(out) / "family.csv"
    if not name or not path.is_file():
        return
    try:
        with open(path, newline="") as fh:
            got = [float(r[name]) for r in csv.DictReader(fh)]
    except (OSError, KeyError, TypeError, ValueError, csv.Error):
        return
    if not got:
        return
    if not cont["values"] and cont["steps"] < len(got):
        raise CaseError(f"{case.path}: --resume: the family in {out} has {len(got)} points; "
                        f"[continuation] steps = {cont['steps']} is fewer, and a resumed "
                        f"family only goes on: give steps >= {len(got)}, or --overwrite to "
                        "compute it again")
    # (the point that left the bounds ends the family and is kept: the last one)
    out_of = [p for p in got[:-1] if not cont["min"] <= p <= cont["max"]]
    if not cont["values"] and out_of:
        raise CaseError(f"{case.path}: --resume: the family in {out} has points at {name} = "
                        f"{out_of[0]:.6g}, outside [continuation] min = {cont['min']:g}, max "
                        f"= {cont['max']:g}, and a resumed family only goes on: widen them, "
                        "or --overwrite to compute it again")


def check(case: Case):
    check_wave(case)
    _check_continuation(case)
    check_transverse(case)


def check_wave(case: Case):
    """The checks of the sections that set the wave (all but ``[continuation]``)."""
    aval.check(case)
    if case.section("avalanche")["domain"] != "open":
        raise CaseError(f"{case.path}: a travelling wave needs [avalanche] domain = 'open'")
    tw = case.section("travelling_wave")
    if tw["start"] == "file" and not tw["start_file"]:
        raise CaseError(f"{case.path}: [travelling_wave] start = 'file' needs start_file")
    if case.section("initial")["rho"] == "wave":
        raise CaseError(f"{case.path}: [initial] rho = 'wave' is for avalanche runs; a "
                        "travelling wave starts from a wave with [travelling_wave] start = "
                        "'file' and start_file")


def check_transverse(case: Case):
    """``[transverse]``: a range of wavenumbers."""
    t = case.section("transverse")
    if t["k_min"] >= t["k_max"]:
        raise CaseError(f"{case.path}: [transverse] k_min = {t['k_min']:g} must be below "
                        f"k_max = {t['k_max']:g}")


def wavenumbers(case: Case) -> np.ndarray:
    """The wavenumbers of ``[transverse]``."""
    t = case.section("transverse")
    return np.linspace(t["k_min"], t["k_max"], t["num"])


def transverse_of(case: Case, twp, wave, progress=None):
    """:func:`~pft_fem.travelling.transverse.analyse` of a wave as ``[transverse]`` says."""
    t = case.section("transverse")
    return analyse(twp, wave, wavenumbers(case), t["eigenvalues"], t["shift"], t["scan_to"],
                   progress)


def _check_continuation(case: Case):
    tw, cont = case.section("travelling_wave"), case.section("continuation")
    fixed = tw["fixed"]
    m = case.material()
    if cont["parameter"] in m.unused():
        raise CaseError(f"{case.path}: [continuation] parameter = {cont['parameter']!r}: "
                        f"[material] mixing = {m.mixing!r} does not use it (nothing would "
                        "change along the family)")
    if (fixed, cont["parameter"]) in (("excess_mass", "h_bed"), ("h_bed", "excess_mass")):
        raise CaseError(f"{case.path}: [continuation] parameter = {cont['parameter']!r} is an "
                        f"unknown when [travelling_wave] fixed = {fixed!r}; continue in "
                        f"{fixed!r} instead")
    vals = cont["values"]
    if not isinstance(vals, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in vals):
        raise CaseError(f"{case.path}: [continuation] values must be a list of numbers, got "
                        f"{vals!r}")
    if vals and not cont["parameter"]:
        raise CaseError(f"{case.path}: [continuation] values need a parameter")
    name = cont["parameter"]
    spec = {**Material.specs(), **Scales.specs()}.get(name, (None,))[0]
    lo, hi, lo_open, hi_open = ((spec.low, spec.high, spec.low_open, spec.high_open) if spec
                                else (0.0, INF, True, True))  # slope, h_bed, excess_mass > 0
    for v in vals:
        if v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
            raise CaseError(f"{case.path}: [continuation] values: {name} = {v!r} is out of "
                            f"range {'(' if lo_open else '['}{lo:g}, {hi:g}"
                            f"{')' if hi_open else ']'}")


def start_state(case: Case, prob, state0, info, resumed: Path | None, log):
    """``(rho, h, speed, h_bed)`` to start Newton from (``h_bed`` None: the case's);
    ``resumed``: the ``wave.npz`` of the run being resumed."""
    tw = case.section("travelling_wave")
    if tw["start"] == "file" or resumed:
        return _start_file(case, prob, tw, resumed or tw["start_file"], log,
                           "the resumed wave" if resumed else "[travelling_wave] start_file")
    opts = builder.stepper_options(case)
    fo = builder.frame_options(case)
    if fo.mode == "lab":
        fo = fo.replace(mode="front", speed=max(fo.speed, 1.0))
    frame = FrameController(fo, prob.ref.x_col, prob.ref.L, info["h_bed"])
    stepper = TimeStepper(prob, state0, options=opts, frame=frame)
    tracker = WaveTracker(prob, info["h_bed"], info["h_stop"])
    run = AvalancheRun(prob, stepper, tracker, tw["start_time"],
                       case.section("output")["interval"], (), None, False)
    outcome = run.run()
    if outcome.error is not None:
        raise outcome.error
    snap = tracker.snapshots[-1]
    if not snap.exists:
        raise CaseError(f"{case.path}: the start run has no wave left at t = {stepper.t:g} "
                        f"({outcome.status}): no travelling wave to start from")
    log(f"start: co-moving run to t = {stepper.t:g}, front speed {snap.front_speed:.5g}, "
        f"excess mass {snap.excess_mass:.5g}")
    c = snap.front_speed if math.isfinite(snap.front_speed) else stepper.frame_speed
    return stepper.state.rho, stepper.state.h, float(c), None


def _start_file(case: Case, prob, tw, path, log, role="[travelling_wave] start_file"):
    """``(rho, h, speed, h_bed)`` of a ``wave.npz`` (``h_bed`` None for a
    ``final_state.npz``, whose speed is ``start_speed``), checked; a state on another
    mesh is interpolated if the file names its columns and levels."""
    rho, h, speed, hb = builder.read_state_file(
        path, f"{case.path}: [travelling_wave] start_file", prob.ref, log,
        default_speed=tw["start_speed"])
    if speed is None:
        raise CaseError(f"{case.path}: {path} holds no speed; give [travelling_wave] "
                        "start_speed")
    _check_front_resolved(case, prob, h, prob.inflow_thickness if hb is None else hb, path,
                          role)
    return rho, h, float(speed), hb


#: a start's front must sit on columns at most this many times the front grading's
#: dx_front wide (the grading's own growth puts wider ones a few cells away)
FRONT_SPACING_LIMIT = 2.0


def _check_front_resolved(case: Case, prob, h, h_bed, path, role):
    """A wave started from a file keeps its front where the file puts it (on a longer
    domain: as far from the inflow end as in the file).  With front-graded columns the
    fine ones are at ``[frame] target``: refuse a start whose front falls on cells
    wider than :data:`FRONT_SPACING_LIMIT` x dx_front, naming the target that puts them
    under it.  (Columns of a mesh file are not graded by the case: not checked.)"""
    a = case.section("avalanche")
    if a["x_grading"] != "front" or a.get("mesh") or h_bed is None:
        return
    from ...avalanche.frame import front_position

    x = np.asarray(prob.ref.x_col, float)
    xf = front_position(x, h, float(h_bed), case.section("travelling_wave")["threshold"])
    if not (math.isfinite(xf) and x[0] < xf < x[-1]):
        return  # no front inside the domain: nothing to place
    xv = np.asarray(prob.ref.x_vertices, float)  # cells, not nodes (P2 has mid-cell ones)
    i = int(np.clip(np.searchsorted(xv, xf), 1, len(xv) - 1))
    dx = float(xv[i] - xv[i - 1])
    if dx <= FRONT_SPACING_LIMIT * a["dx_front"] * (1 + 1e-9):
        return
    L, target = prob.ref.L, case.section("frame")["target"]
    raise CaseError(
        f"{case.path}: {role} {path}: its front lands at x = {xf:.6g} (the file's "
        f"distance from the inflow end kept), in cells {dx:.3g} grains wide, but the "
        f"[avalanche] dx_front = {a['dx_front']:g} cells are at [frame] target * L = "
        f"{target * L:.6g}: set [frame] target = {xf / L:.6g} so that the front is "
        "resolved")


def _on_family(case: Case, prob, info, start, log):
    """The travelling-wave problem and its first wave: Newton with the bed thickness
    free at the start's excess mass (or the given one), then, with ``fixed = "h_bed"``,
    continued in the bed thickness to the case's bed."""
    tw = case.section("travelling_wave")
    rho, h, c, hb = start
    hb = info["h_bed"] if hb is None else hb
    w = prob.ref.column_weights()
    mass = tw["excess_mass"] if tw["excess_mass"] is not None else float(w @ (h - hb))
    twp = TravellingWaveProblem(prob, tw["phase"] * prob.ref.L, tw["threshold"],
                                "excess_mass", mass)
    wave = twp.solve(twp.start_from(rho, h, c, hb))
    log(f"on the family: excess mass {mass:.6g}, h_bed = {wave.h_bed:.6g} "
        f"({wave.h_bed / info['h_stop']:.5f} h_stop), speed {wave.speed:.6g} "
        f"({wave.newton.iterations} Newton iterations)")
    if tw["fixed"] == "excess_mass":
        return twp, wave
    target = info["h_bed"]
    twh = TravellingWaveProblem(wave.problem, None, tw["threshold"], "h_bed")
    twh.phase_col = twp.phase_col
    if abs(wave.h_bed - target) > 1e-9 * target:
        wave = _continue_to(twh, wave, target, log)
    return twh, wave


def _continue_to(twh, wave, target, log):
    """Continue in the bed thickness until it passes ``target``; Newton there."""
    direction = 1.0 if target > wave.h_bed else -1.0
    hit = {}

    def passes(w):
        if (w.h_bed - target) * direction >= 0:
            hit["wave"] = w
            return "reached the target bed thickness"
        return None

    last = {"wave": wave}
    fam = continue_family(twh, wave, "h_bed", ds=0.02, steps=400, direction=direction,
                          leaves=passes, on_point=lambda pt: last.update(wave=pt.wave))
    if "wave" not in hit:
        raise ConvergenceError(
            f"no travelling wave at h_bed = {target:.6g} on this family: continuing in h_bed "
            f"from {wave.h_bed:.6g} {fam.stopped} (last wave at h_bed = "
            f"{last['wave'].h_bed:.6g})")
    w0 = last["wave"]
    twh.set_parameter("h_bed", target)
    out = twh.solve(twh.pack(w0.rho, w0.h, w0.speed))
    log(f"continued to h_bed = {target:.6g}: speed {out.speed:.6g}")
    return out


NOT_COMPUTED = {"stable": "not computed", "growth_rate": math.nan, "searched_to": math.nan}


def _spectrum_row(twp, wave, k, shift, scan_to=0.0):
    if k == 0:
        return dict(NOT_COMPUTED), None
    sp = spectrum(twp, wave, k=k, shift=shift, scan_to=scan_to)
    return {"stable": bool(sp.stable), "growth_rate": sp.growth_rate,
            "searched_to": sp.scanned_to}, sp


def _mass_row(twp, wave, lu=None, log=None):
    """The mass mode's columns (:class:`~pft_fem.travelling.spectrum.MassMode`); NaN
    and "not computed" where its linear solve fails (e.g. at a fold in the mass), the
    reason in the log."""
    try:
        mm = mass_mode(twp, wave, lu=lu)
    except ConvergenceError as e:
        if log:
            log(f"mass mode not computed: {e}")
        return {"dh_bed_dM": math.nan, "dspeed_dM": math.nan, "mass_mode_rate": math.nan,
                "mass_mode_stable": "not computed"}
    return {"dh_bed_dM": mm.dh_bed_dM, "dspeed_dM": mm.dspeed_dM,
            "mass_mode_rate": mm.rate, "mass_mode_stable": mm.stable}


TANGENCY = ("tangency_speed", "tangency_h")


def _tangency_row(slope, h_bed, material, scales):
    """The tangency speed of the steady flux from the bed and its depth
    (:func:`~pft_fem.travelling.tangency.tangency`; NaN where there is none)."""
    return dict(zip(TANGENCY, tangency(slope, h_bed, material, scales), strict=True))


def _wave_tangency(wave):
    p = wave.problem
    return _tangency_row(p.slope, wave.h_bed, p.material, p.scales)


def _fill_tangency(rows, name, problem, skip=()):
    """The tangency columns of the family rows that lack them (rows resumed from a
    ``family.csv`` written without them, or NaN there), the row's own slope or
    material parameter taken from the row; True if any row was filled."""
    filled = False
    for i, r in enumerate(rows):
        if i in skip or all(isinstance(r.get(k), float) and math.isfinite(r[k])
                            for k in TANGENCY):
            continue
        material, scales, slope = problem.material, problem.scales, float(r["slope"])
        if name in material.as_dict():
            material = material.replace(**{name: float(r[name])})
        elif name in scales.as_dict():
            scales = scales.replace(**{name: float(r[name])})
        r.update(_tangency_row(slope, float(r["h_bed"]), material, scales))
        filled = True
    return filled


def _write_wave(out: Path, wave, sp, name="wave", parameters=None):
    """``wave.npz`` (a restart) and the wave (and its leading mode) as VTU/PVD."""
    from ...avalanche.observers import VTUSeries

    save_wave(out / f"{name}.npz", wave)
    vtu = VTUSeries(out, prefix=name, parameters=parameters, paraview_script=True)
    vtu.write(wave.problem, wave.state())
    files = [out / f"{name}.npz", vtu.pvd]
    if sp is not None and not sp.stable:
        files += write_mode(out, wave, *sp.leading_mode(), f"{name}_unstable_mode", parameters)
    return files


def write_mode(out: Path, wave, lam, v, prefix: str, parameters=None, **extra):
    """An eigenvector ``v`` (``[rho; h]``, eigenvalue ``lam``) of the wave's
    linearization as ``PREFIX.pvd`` (the wave plus 5 % of the mode, its phase turned so
    that its largest entry is real, scaled to 1: the mode's shape) and ``PREFIX.npz``
    (the mode, its eigenvalue and ``extra`` arrays); the files written."""
    from ...avalanche.observers import VTUSeries

    v = np.real(v * np.exp(-1j * np.angle(v[np.argmax(np.abs(v))])))
    v = v / np.max(np.abs(v))
    p = wave.problem
    mode = VTUSeries(out, prefix=prefix, parameters=parameters)
    st = wave.state()
    st.rho = wave.rho + 0.05 * v[: p.ref.N]
    st.h = wave.h + 0.05 * v[p.ref.N: p.ref.N + p.ref.ncol]
    mode.write(p, st)
    save_npz(out / f"{prefix}.npz", mode=v, eigenvalue=np.array(lam), **extra)
    return [mode.pvd, out / f"{prefix}.npz"]


def _family(case, twp, wave, out: Path, log, k, shift, resume=False, scan_to=0.0):
    """The continuation of ``[continuation]``, written point by point; with ``resume``
    it goes on from the last point written."""
    cont = case.section("continuation")
    name = cont["parameter"]
    rows, every, t_every = [], cont["stability_every"], cont["transverse_every"]
    (out / "points").mkdir(exist_ok=True)
    direction, steps, ds = float(cont["direction"]), cont["steps"], cont["ds"]
    pscale = max(abs(twp.parameter(name)), 1e-3)
    if resume:
        rows, wave, direction, ds, pscale = _resumed_family(twp, name, out, wave, direction,
                                                            ds, pscale, log)
        steps -= len(rows)

    clock = [time.perf_counter()]
    computed = set()  # rows whose tangency this run computed (NaN there: none)

    def on_point(pt):
        m = pt.wave.measures(twp.threshold)
        st, _ = (_spectrum_row(twp, pt.wave, k, shift, scan_to)
                 if every and len(rows) % every == 0
                 else (dict(NOT_COMPUTED), None))
        tr = dict(ROW_NAN)
        if t_every and len(rows) % t_every == 0:
            try:
                tr = transverse_of(case, twp, pt.wave).row()
            except EigenvalueError as e:  # the point stays, its transverse columns empty
                log(f"family point {len(rows) + 1}: transverse stability not computed: {e}")
        took, clock[0] = time.perf_counter() - clock[0], time.perf_counter()  # with its spectra
        row = {name: pt.parameter, **m, **st, **_mass_row(twp, pt.wave, log=log),
               **_wave_tangency(pt.wave), **(tr if t_every else {}),
               **(_flux_balance_row(twp, pt.wave) if cont["flux_balance"] else {}),
               "fold_before": pt.fold_before}
        computed.add(len(rows))
        rows.append(row)
        save_wave(out / "points" / f"{len(rows):04d}.npz", pt.wave,
                  parameter=pt.parameter, dp_ds=pt.dp_ds, ds_next=pt.ds_next, pscale=pscale)
        write_csv(out / "family.csv", list(row),  # (rows resumed from an older release
                  [[r.get(col, math.nan) for col in row] for r in rows])  # lack columns)
        log(f"family point {len(rows)}: {name} = {pt.parameter:.6g}, speed {m['speed']:.6g}, "
            f"h_bed/h_stop {m['h_bed_over_h_stop']:.5f}, width {m['width']:.4g}, stable "
            f"{st['stable']}" + (f", transverse: D_b {tr['bending_coefficient']:.4g} "
                                 f"(-sigma_b/k^2 {tr['bending_fit']:.4g} at k = "
                                 f"{tr['bending_fit_k']:.3g}), largest rate "
                                 f"{tr['transverse_max_growth_rate']:.3g} at k = "
                                 f"{tr['transverse_most_unstable_k']:.3g}" if t_every and
                                 math.isfinite(tr["bending_fit"]) else "")
            + f" ({took:.1f} s)")

    left = len(cont["values"]) - len(rows) if cont["values"] else steps
    if left <= 0:
        fam = Family(name, stopped=f"{len(rows)} points (resumed: nothing left)")
    elif cont["values"]:  # the given values left after the points already written
        fam = family_at(twp, wave, name, cont["values"][len(rows):], on_point=on_point,
                        leaves=_leaves, corrector=cont["corrector"])
    else:
        fam = continue_family(twp, wave, name, ds, steps, (cont["min"], cont["max"]),
                              direction, ds_max=8.0 * cont["ds"], on_point=on_point,
                              leaves=_leaves, pscale=pscale, corrector=cont["corrector"])
    if rows and _fill_tangency(rows, name, twp.problem, skip=computed):
        cols = list(rows[-1]) + [k for k in TANGENCY if k not in rows[-1]]
        write_csv(out / "family.csv", cols, [[r.get(c, math.nan) for c in cols] for r in rows])
        log("family.csv: the tangency columns of the resumed rows filled")
    log(f"continuation: {fam.stopped}; folds after points {fam.folds}")
    return rows, fam


def _flux_balance_row(twp, wave) -> dict:
    """The wave's mass balance against the steady flux
    (:func:`~pft_fem.travelling.balance.flux_balance`)."""
    from ...travelling.balance import flux_balance

    p = twp.problem
    b = flux_balance(wave.h, p.ref.x_col, wave.speed, wave.h_bed, p.slope, p.material,
                     p.scales, twp.threshold)
    return {"flux_fraction": b["flux_fraction"], "flux_fraction_peak": b["flux_fraction_peak"]}


def _resumed_family(twp, name, out: Path, wave, direction, ds, pscale, log):
    """The rows of ``family.csv`` and the wave of its last point (solved again), with
    the branch direction and the step there: the start of a resumed continuation."""
    path = out / "family.csv"
    if not path.exists():
        return [], wave, direction, ds, pscale
    with open(path, newline="") as fh:
        rows = [{k: _number(v) for k, v in r.items()} for r in csv.DictReader(fh)]
    last = out / "points" / f"{len(rows):04d}.npz"
    if not rows or not last.exists():
        return [], wave, direction, ds, pscale
    try:
        w = load_wave(last, need=("speed", "h_bed"), kind="wave")
        z = w.extra
        twp.set_parameter(name, float(z["parameter"]))
        direction = float(np.sign(z["dp_ds"])) or direction
        ds = float(z["ds_next"]) if "ds_next" in z else ds
        pscale = float(z["pscale"]) if "pscale" in z else pscale
    except (WaveFileError, KeyError, TypeError, ValueError) as e:
        raise CaseError(f"{last}, the family's last point, is unusable ({e}); run with "
                        "--overwrite to start the family again") from None
    x0 = twp.pack(w.rho, w.h, w.speed, w.h_bed)
    if twp.fixed == "excess_mass":
        twp.problem.inflow_thickness = float(x0[-1])
    wave = twp.solve(x0)
    log(f"resumed the family after point {len(rows)} ({name} = {twp.parameter(name):.6g})")
    return rows, wave, direction, ds, pscale


def _number(v):
    try:
        return float(v)
    except ValueError:
        return {"True": True, "False": False}.get(v, v)


def _leaves(wave):
    """A wave whose tail reaches the outflow no longer fits the domain."""
    m = wave.measures()
    if m["x_front"] - m["width"] <= float(wave.problem.ref.x_col[0]) + 2.0:
        return "the wave no longer fits the domain (its tail reaches the outflow)"
    why = vanishes(m["h_max"], wave.h_bed)
    return None if why is None else f"the wave {why}"


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log_lines: list[str] = []
    log = log_lines.append
    prob, state0, info = builder.build_problem(case)
    resume = context.resume and (out / "wave.npz").exists()
    if resume:
        log(f"resumed: the wave of {out / 'wave.npz'}")
    start = start_state(case, prob, state0, info, out / "wave.npz" if resume else None, log)
    t_start = time.perf_counter() - t0
    tw = case.section("travelling_wave")
    twp, wave = _on_family(case, prob, info, start, log)
    t_newton = time.perf_counter() - t0 - t_start
    st, sp = _spectrum_row(twp, wave, tw["eigenvalues"], tw["shift"], tw["scan_to"])
    if sp is not None:
        log("spectrum: " + "; ".join(f"pass at {a:.4g}: radius {r:.3g}" for a, r in sp.searched)
            + f"; every real eigenvalue up to {sp.scanned_to:.4g} found; growth rate "
            f"{sp.growth_rate:.4g}")
    m = wave.measures(twp.threshold)
    mm = _mass_row(twp, wave, twp.last_lu if twp.fixed == "excess_mass" else None, log)
    summary = {**m, **st, **mm, **_wave_tangency(wave), "fixed": tw["fixed"],
               "mesh": prob.ref.describe(), "surface_condition": prob.surface_condition,
               "newton_iterations": wave.newton.iterations if wave.newton else 0,
               "start_seconds": t_start, "newton_seconds": t_newton}
    params = {**builder.vtu_parameters(case, prob, info), "speed [sqrt(g d)]": wave.speed}
    files = _write_wave(out, wave, sp, parameters=params)
    if sp is not None:
        files.append(write_csv(out / "spectrum.csv", ["re", "im", "translation", "mass_change"],
                               [[float(z.real), float(z.imag), i == sp.translation,
                                 float(dm)] for i, (z, dm) in
                                enumerate(zip(sp.eigenvalues, sp.mass_change, strict=True))]))
    rows = []
    if case.section("continuation")["parameter"]:
        rows, fam = _family(case, twp, wave, out, log, tw["eigenvalues"], tw["shift"],
                            resume, tw["scan_to"])
        files.append(out / "family.csv")
        summary["family_points"] = len(rows)
        summary["family_stopped"] = fam.stopped
    summary["wall_seconds"] = time.perf_counter() - t0
    files.append(write_csv(out / "summary.csv", list(summary), [list(summary.values())]))
    files += _plots(case, wave, sp, rows, out)
    with atomic_write(out / "run.log", "w") as fh:
        fh.write("\n".join(log_lines) + "\n")
    files.append(out / "run.log")
    return RunResult(KIND, out, files, _lines(summary, log_lines), summary, (twp, wave, sp))


def _verdict(flag):
    return {True: "stable", False: "UNSTABLE"}.get(flag, "not computed")


def _lines(s, log_lines):
    stab = ("not computed" if s["stable"] == "not computed" else
            "stable" if s["stable"] else f"UNSTABLE, growth rate {s['growth_rate']:.3g}")
    lines = [f"travelling wave: slope {s['slope']:.6g}, mu0 = {s['mu0']:g}; {s['mesh']}",
             f"  speed {s['speed']:.6g}, bed {s['h_bed']:.6g} = {s['h_bed_over_h_stop']:.5f} "
             f"h_stop, excess mass {s['excess_mass']:.5g}",
             f"  h_max {s['h_max']:.5g}, width {s['width']:.5g} (without the thin tail "
             f"{s['width_no_tail']:.4g}), deposit - bed {s['deposit_minus_bed']:.2e}, static "
             f"layer under the peak {s['static_layer_peak']:.4g}, fluidized fraction "
             f"{s['fluidized_fraction']:.3f}",
             f"  stability (spectrum): {stab}",
             f"  stability on its bed through its mass: "
             f"{_verdict(s['mass_mode_stable'])}, rate -c dh_bed/dM = "
             f"{s['mass_mode_rate']:+.3g} (dh_bed/dM {s['dh_bed_dM']:.4g}, dc/dM "
             f"{s['dspeed_dM']:.4g})"]
    lines += [f"  {x}" for x in log_lines]
    return lines


def _plots(case, wave, sp, rows, out):
    from ...plots.travelling import (
        plot_family,
        plot_spectrum,
        plot_transverse_family,
        plot_travelling_wave,
    )

    files = [plot_travelling_wave(wave, out / "wave.png", case.data.get("name", ""))]
    if sp is not None:
        files.append(plot_spectrum(sp, out / "spectrum.png"))
    if rows:
        name = case.section("continuation")["parameter"]
        files.append(plot_family(rows, name, out / "family.png"))
        if case.section("continuation")["transverse_every"]:
            files.append(plot_transverse_family(rows, name, out / "transverse_family.png"))
    return files
