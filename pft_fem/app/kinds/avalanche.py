"""The ``avalanche`` case kind: build, run (with checkpoints and resume), report.

The sections that describe the problem (``[avalanche]``, ``[frame]``, ``[bed]``,
``[bump]``, ``[initial]``, ``[time]``) and the problem's construction are
:mod:`pft_fem.app.builder`'s; this kind adds

``[time]`` ``t_end``.

``[output]`` ``interval`` (time between diagnostics), ``vtu_every`` (a VTU
every so many diagnostics, 0 = initial and final only), ``plots``, ``log``.

``[checkpoint]`` ``every`` (diagnostics between checkpoints).

``[wave]`` ``threshold``, ``velocity_fraction``, ``deposit_window``, ``window``,
``tolerance``, ``stop_when_stationary``.

The summary of a run is :mod:`pft_fem.app.kinds.avalanche_summary`'s.
"""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path

import numpy as np

from ...avalanche.diagnostics import WaveOptions, WaveTracker, column_profiles_of
from ...avalanche.frame import FrameController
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
from ...avalanche.run import AvalancheRun
from ...avalanche.stepper import SolverStop, TimeStepper
from ...io import atomic_write, regular_file
from .. import builder
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key, section_from
from . import avalanche_summary

__all__ = ["run", "check", "check_resume", "inert_keys", "unused_keys", "KIND", "SECTIONS"]

INF = math.inf
KIND = "avalanche"
RESUMABLE = True
#: what a resumed run may change: its end time (to extend it), whether it stops when
#: stationary, and the plots drawn at its end
RESUME_MAY_CHANGE = ("time.t_end", "wave.stop_when_stationary", "output.plots")
#: limits of what an avalanche run may ask for (more cannot finish in reasonable time)
MAX_STEPS = 10_000_000
MAX_OUTPUTS = 100_000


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
    **builder.SECTIONS,
    "time": {**builder.SECTIONS["time"],
             "t_end": _k("float", 1000.0, 0, INF, True, True, "end time")},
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


def _check_run_length(case: Case):
    t, o = case.section("time"), case.section("output")
    opts = builder.stepper_options(case)
    dt, what = (opts.dt_max, "dt_max") if opts.adaptive else (opts.dt, "a fixed dt")
    if t["t_end"] / dt > MAX_STEPS:
        raise CaseError(f"{case.path}: [time] t_end = {t['t_end']:g} with {what} = "
                        f"{dt:g} needs more than {MAX_STEPS:.3g} steps")
    if t["t_end"] / o["interval"] > MAX_OUTPUTS:
        raise CaseError(f"{case.path}: [output] interval = {o['interval']:g} gives "
                        f"{t['t_end'] / o['interval']:.3g} outputs to t_end = {t['t_end']:g}, "
                        f"more than the limit of {MAX_OUTPUTS}")


#: the keys without effect on the mesh (``case.toml`` writes them as comments)
unused_keys = builder.unused_keys


def inert_keys(case: Case) -> dict:
    """The keys that cannot act on this avalanche run: the mesh's, the frame's and the
    stepper's of :mod:`pft_fem.app.builder` (:func:`~pft_fem.app.builder.mesh_inert`,
    :func:`~pft_fem.app.builder.frame_inert`, :func:`~pft_fem.app.builder.time_inert`),
    ``[bump]`` under a wave start (the wave is the initial state) and the bump's shape,
    width and center when its height is 0."""
    out = {**builder.mesh_inert(case), **builder.time_inert(case),
           **builder.frame_inert(case, case.section("frame")["mode"])}
    out.update(bump_inert(case))
    return out


def bump_inert(case: Case) -> dict:
    """``[bump]`` under a wave start; its shape, width and center at height 0."""
    if case.section("initial")["rho"] == "wave":
        return {f"bump.{k}": "[initial] rho = 'wave' starts from the wave of wave_file; the "
                "bump is not used" for k in case.section("bump")}
    if case.section("bump")["height"] == 0:
        return {f"bump.{k}": "[bump] height = 0: there is no bump" for k in
                ("shape", "width", "center")}
    return {}


def check_resume(case: Case, out: Path):
    """A resumed run goes on from its last checkpoint: an end time before the time that
    checkpoint reached cannot be given (the outputs would stay at the later time while
    ``case.toml`` says the earlier one).  Refused before the folder is touched; a
    missing or unreadable checkpoint, or one of another case, is left to the run."""
    import json

    path = Path(out) / "checkpoint.npz"
    if not path.is_file():
        return
    try:
        with np.load(path, allow_pickle=False) as z:
            extra = json.loads(str(z["extra"]))
        reached = float(extra["t"])
    except Exception:  # noqa: BLE001 - the run names what is wrong with it
        return
    t_end = case.section("time")["t_end"]
    if extra.get("case_hash") != builder.case_hash(case) or not math.isfinite(reached):
        return
    if reached > t_end + 1e-9 * max(1.0, abs(t_end)):
        raise CaseError(f"{case.path}: --resume: the run in {out} has reached t = "
                        f"{reached:.6g} (its last checkpoint); [time] t_end = {t_end:g} is "
                        "earlier, and a resumed run only goes on: give t_end >= "
                        f"{reached:.6g}, or --overwrite to run again to t = {t_end:g}")


def check(case: Case):
    builder.check_problem(case)
    _check_run_length(case)
    builder.options(case, WaveOptions, "wave")


def _assemble_run(case: Case, out: Path, context: RunContext):
    """The run (stepper, tracker, observers) of a case, resumed if asked."""
    prob, state0, info = builder.build_problem(case)
    w, o = case.section("wave"), case.section("output")
    wave = builder.options(case, WaveOptions, "wave")
    tracker = WaveTracker(prob, info["h_bed"], info["h_stop"], wave)
    fo = builder.frame_options(case)
    if "wave_speed" in info:  # a wave start: the frame starts at the wave's speed
        fo = fo.replace(speed=info["wave_speed"])
    frame = (FrameController(fo, prob.ref.x_col, prob.ref.L, info["h_bed"])
             if fo.mode != "lab" else None)
    stepper = TimeStepper(prob, state0, options=builder.stepper_options(case), frame=frame)
    h = builder.case_hash(case)
    # one vertical exaggeration for open_in_paraview.py and rho.png (from the first state)
    info["exaggeration"] = vertical_exaggeration(prob.ref.L, float(np.max(state0.h)))
    params = builder.vtu_parameters(case, prob, info)
    observers = [VTUSeries(out, every=o["vtu_every"], parameters=params,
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
        for k, why in builder.unused_keys(case).items()))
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
        _keep_killed_segment(run.outcome.log, out / "run.log")
    return run, info, ck


#: the files an avalanche run writes in its folder (with ``case.toml`` and
#: ``provenance.toml``), the figures if ``[output] plots``, and its VTU series, whose
#: files a resumed run also removes after the checkpoint's (VTUSeries.restore)
OUTPUT_FILES = frozenset({"avalanche.pvd", "avalanche_surface.pvd", "open_in_paraview.py",
                          "timeseries.csv", "profiles.npz", "final_state.npz",
                          "checkpoint.npz", "run.log", "summary.csv"})
PLOT_FILES = frozenset({"wave.png", "timeseries.png", "spacetime.png", "wave_history.png",
                        "rho.png"})
VTU_FILE = re.compile(r"avalanche_(surface_)?\d{5,}\.vtu")


def writes(case: Case):
    """Whether a run of ``case`` (resumed or not) writes or removes a file of the given
    name in its folder: the run folder refuses such a file that the folder's run did
    not write before a resume writes anything (:class:`~pft_fem.app.folder.RunFolder`)."""
    names = OUTPUT_FILES | (PLOT_FILES if case.section("output")["plots"] else frozenset())
    return lambda name: name in names or VTU_FILE.fullmatch(name) is not None


def _keep_killed_segment(log: list, path: Path):
    """Put back into the restored ``log`` the lines the previous segment wrote to
    ``run.log`` after its last checkpoint (the checkpoint's log ends before them; the
    resume computes those steps again), marked as such."""
    if not path.is_file():
        return
    old = path.read_text(errors="replace").splitlines()
    kept = log[:-1]  # the checkpoint's lines; the last line is "resumed from checkpoint"
    if len(old) <= len(kept) or old[:len(kept)] != kept:
        return
    log[len(kept):len(kept)] = (
        ["--- the previous segment after its last checkpoint (the lines it wrote before "
         "it stopped; the resume below computes these steps again) ---", *old[len(kept):],
         "--- end of the previous segment ---"])


def _unreadable(path, why):
    return CaseError(f"the checkpoint {path} is unreadable ({why}); run with --overwrite to "
                     "start again (or without --resume into another folder)")


def _load_checkpoint(ck, out: Path):
    """The checkpoint's arrays and metadata, and a readable ``profiles.npz``; or a
    clear error naming the file."""
    import zipfile

    prof = out / "profiles.npz"
    for path, what in ((ck.path, "checkpoint"), (prof, "profile file")):
        if path == ck.path or os.path.lexists(path):  # a pipe would block the read
            regular_file(path, what, CaseError)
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
    """The run's figures, drawn on two cores (:func:`pft_fem.plots.parallel.draw`: the
    time series and the space-time plot in a forked child meanwhile; the pyvista
    rendering here).
    A failed pyvista rendering is logged and the run kept; another failure is raised."""
    from ...plots.avalanche import (
        plot_spacetime,
        plot_timeseries,
        plot_wave,
        plot_wave_history,
        render_rho,
    )
    from ...plots.parallel import draw

    prob, tracker, final_state = run.problem, run.tracker, run.stepper.state
    title = case.data.get("name", "")
    cols = column_profiles_of(prob, final_state)
    jobs = [(plot_wave, (prob, final_state, cols, tracker, out / "wave.png"), {"title": title}),
            (plot_timeseries, (tracker, out / "timeseries.png"), {"title": title}),
            (plot_spacetime, (out / "profiles.npz", out / "spacetime.png"), {"title": title}),
            (plot_wave_history, (out / "profiles.npz", out / "wave_history.png",
                                 tracker.h_stop), {"title": title}),
            (render_rho, (prob, final_state, out / "rho.png", tracker, zscale), {})]
    done = draw(jobs, child_share=(1, 2))
    for value, error in done[:-1]:
        if error is not None:
            raise error
        files.append(value)
    value, error = done[-1]
    if error is None:
        files.append(value)
    else:  # no rendering back end: say so, keep the run
        run.log(f"pyvista rendering skipped: {error}")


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
    summary = avalanche_summary.summary(case, run_.problem, run_.tracker, run_.stepper, info,
                                        outcome.status, wall, outcome.last_dt,
                                        outcome.resumed_from)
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
    lines = avalanche_summary.summary_lines(summary)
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
        raise RunFailed(str(error), res, error.time, error.place) from None
    return res


class RunFailed(SolverStop):
    """A run stopped by the solver; ``result`` holds what was written (the avalanche
    kinds raise it)."""

    def __init__(self, message, result, time=math.nan, place=None):
        super().__init__(message, time, place)
        self.result = result
