"""The summary of an avalanche run: ``summary.csv``'s row (status, fate, the wave's
measures and drifts, the solver's counts) with a reason for every value that is
undefined at the end of the run, and the lines the command line prints."""

from __future__ import annotations

import math

import numpy as np

from ...avalanche.diagnostics import column_profiles_of, fate
from ...params import angle_from_slope

__all__ = ["summary", "summary_lines", "vmax_behind_front"]


def summary(case, prob, tracker, stepper, info, status, wall, last_dt, resumed_from):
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
        "excess_mass_initial": tracker.snapshots[0].excess_mass,
        "pieces": last.pieces,
        "pieces_max": max(x.pieces for x in tracker.snapshots),  # (-1 rows: not counted)
        "fluidized_fraction": last.fluidized_fraction,
        "surface_velocity_max": last.surface_velocity_max,
        "vmax_behind_front": vmax_behind_front(prob, stepper.state, last),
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


def vmax_behind_front(prob, state, last) -> float:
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
    if tracker.snapshots and not tracker.snapshots[0].exists:
        notes["excess_mass_initial"] = ("no moving layer at the start (the excess mass is that "
                                        "of the moving layer, between its tail and front)")
    if s["pieces_max"] < 0:
        notes["pieces_max"] = "not counted (resumed from a checkpoint written before it was)"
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
           "excess_mass_initial": "excess mass at the start", "pieces": "moving bodies",
           "front_acceleration": "d(speed)/dt", "dh_max_dt": "dh_max/dt",
           "dwidth_dt": "dwidth/dt", "dexcess_mass_dt": "d(excess mass)/dt"}


def _values(s, notes, keys, prefix="  "):
    """``"  label value, ..."`` of the keys that have a value ("" if none has)."""
    given = [f"{_LABELS[k]} {s[k]:.4g}" for k in keys if k not in notes]
    return prefix + ", ".join(given) if given else ""


def summary_lines(s):
    notes = s.get("_notes", {})
    lines = [
        f"avalanche: slope {s['slope']:.4g} ({s['angle_deg']:.2f} deg), mu0 = {s['mu0']:.4g}, "
        f"h_stop = {s['h_stop']:.5g}, bed {s['h_bed']:.5g}; {s['mesh']}",
        f"  status at t = {s['t']:.6g}: {s['status']}; fate of the wave: {s['fate']}"
        + (f" (decay time {s['decay_time']:.3g})" if s["fate"] == "decays" else ""),
        _values(s, notes, ("front_speed", "tail_speed", "h_max", "width", "width_no_tail")),
        _values(s, notes, ("deposit", "deposit_minus_bed", "excess_mass", "fluidized_fraction")),
        _values(s, notes, ("excess_mass_initial", "pieces")),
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
