"""The ``avalanche3d`` case kind: an avalanche on an inclined plane of finite width, the
order parameter in ``(x, y, z)`` and the thickness ``h(x, y)``
(:mod:`pft_fem.avalanche.problem3d`), with checkpoints and resume.

The sections are the ``avalanche`` kind's that describe the problem
(:mod:`pft_fem.app.builder`: ``[avalanche]`` without ``cells`` and ``mesh``: its columns
and levels, on quadrilaterals, are extruded across the slope into hexahedra;
``[frame]``, ``[bed]``, ``[bump]``, ``[time]`` with ``t_end``), ``[initial] rho``, and

``[width]`` ``W`` (the plane's width across the slope, grains), ``Ny`` (cells across
it), ``y_boundary`` (``periodic``, ``symmetry``: planes at ``y = 0`` and ``y = W``,
the half of an avalanche symmetric about its centreline ``y = 0``, or ``wall``: the
same conditions, without friction), ``half_width`` (the bump's height times
``exp(-(y / half_width)^2)``; ``inf``: uniform across the slope), ``preconditioner``.

``[output]`` ``interval`` (time between outputs), ``vtu_every``, ``plots``;
``[checkpoint]`` ``every``.

Outputs: ``timeseries.csv`` (``t, x_front`` -- the centreline's front, lab frame --
``h_max, h_max_centreline, mass, excess_mass, half_width, frame_position,
frame_speed``: :func:`~pft_fem.avalanche.layer3d.layer_snapshot`; ``mass_drift``, the
mass's relative departure from its budget of inflow and outflow), ``maps.npz`` (``h``
at every output, the front line ``x_f(y)``, the frame's position), ``layer.pvd`` and
``layer_surface.pvd`` with their VTU files (the layer's hexahedra and its surface, lab
``x``), ``open_in_paraview.py``, ``summary.csv``, ``run.log``, ``checkpoint.npz``,
``final_state.npz``, and the figures ``h_maps.png``, ``front_lines.png``,
``timeseries.png``; with ``[output] twin`` (the default) the run's 2-D twin, the
centreline's bump uniform across the slope on the same columns, levels and frame, run
to the same times after it: ``twin.npz`` (its ``h`` and lab front at every output),
``centreline.png`` (the centreline against it) and ``twin_front_speed``,
``twin_h_max`` in ``summary.csv``.
"""

from __future__ import annotations

import math
import os
import re
import time
from pathlib import Path

import numpy as np

from ...avalanche.frame import FrameController
from ...avalanche.layer3d import (
    SNAPSHOT_COLUMNS,
    initial_state3d,
    layer_snapshot,
    twin_run,
    write_layer_paraview_script,
    write_layer_vtu,
)
from ...avalanche.mesh import MeshError
from ...avalanche.mesh3d import MAX_UNKNOWNS_3D, Y_BOUNDARIES, extruded_mesh
from ...avalanche.observers import Checkpoint, write_pvd
from ...avalanche.problem3d import PRECONDITIONERS, AvalancheProblem3D
from ...avalanche.stepper import SolverStop, TimeStepper
from ...io import atomic_write, save_npz
from ...params import ParameterError
from .. import builder
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key
from .avalanche import RunFailed

__all__ = ["run", "check", "check_resume", "inert_keys", "KIND", "SECTIONS", "writes",
           "memory_estimate_gb"]

INF = math.inf
KIND = "avalanche3d"
#: the columns of ``timeseries.csv``
COLUMNS = (*SNAPSHOT_COLUMNS, "mass_drift")
RESUMABLE = True
RESUME_MAY_CHANGE = ("time.t_end", "output.plots", "output.twin")
#: peak memory per unknown of a run, measured with ``benchmarks/run.py newton3d`` (3.7 GB
#: at 161 040 unknowns: the Jacobian, the preconditioner's LU of the rows of columns,
#: GMRES's 60 vectors and the operators, the assembly's scatter matrices)
BYTES_PER_UNKNOWN = 23_000
#: the share of the machine's memory a run may plan to use
MEMORY_SHARE = 0.75
MAX_OUTPUTS = 100_000


def _k(t, default, low=-INF, high=INF, lo_open=False, hi_open=False, doc="", choices=()):
    return Key(t, default, low, high, lo_open, hi_open, choices, doc)


SECTIONS = {
    "avalanche": {k: v for k, v in builder.SECTIONS["avalanche"].items()
                  if k not in ("cells", "mesh")},
    "width": {
        "W": _k("float", 40.0, 0, 1e5, True, False, "the plane's width across the slope "
                                                      "(grains)"),
        "Ny": _k("int", 10, 1, 10**4, doc="cells across the slope"),
        "y_boundary": _k("choice", "symmetry", choices=Y_BOUNDARIES,
                         doc="across the slope: periodic, symmetry (planes at y = 0 and y = "
                             "W: half of an avalanche symmetric about y = 0) or wall (the "
                             "same conditions: no flux through the sides, no friction)"),
        "half_width": _k("float", None, 0, INF, True, True,
                         "the bump's height times exp(-(y / half_width)^2), y from the "
                         "centreline y = 0 (not set: uniform across the slope)"),
        "preconditioner": _k("choice", "rows", choices=PRECONDITIONERS,
                             doc="the blocks GMRES's preconditioner solves exactly, each "
                                 "followed by the exact solve of the thickness plane: each "
                                 "row of columns along the slope, each column alone, or the "
                                 "rows and then the lines of columns across the slope"),
    },
    "frame": builder.SECTIONS["frame"],
    "bed": builder.SECTIONS["bed"],
    "bump": builder.SECTIONS["bump"],
    "initial": {"rho": _k("choice", "profile", choices=("profile", "bump", "jammed"),
                          doc="initial rho: the steady profile of each column's depth; "
                              "bump: that profile under the bump only, the bed jammed; or "
                              "jammed (rho = 1)")},
    "time": {**builder.SECTIONS["time"],
             "t_end": _k("float", 200.0, 0, INF, True, True, "end time")},
    "output": {
        "interval": _k("float", 10.0, 0, INF, True, True, "time between outputs"),
        "vtu_every": _k("int", 1, 0, 10**6, doc="a VTU every n outputs (0: first/last)"),
        "plots": _k("bool", True, doc="write the PNG figures at the end"),
        "twin": _k("bool", True, doc="after the run, run its 2-D twin (the centreline's "
                                     "bump uniform across the slope, the same columns, "
                                     "levels and frame) to the same times: twin.npz, "
                                     "centreline.png and the twin's front speed and "
                                     "height in summary.csv"),
    },
    "checkpoint": {"every": _k("int", 5, 1, 10**6, doc="outputs between checkpoints")},
}

TEMPLATE = {
    "name": "an avalanche finite across the slope",
    "avalanche": {"slope": 0.633, "L": 120.0, "Nx": 60, "Nz": 10},
    "width": {"W": 30.0, "Ny": 10, "half_width": 10.0},
    "bump": {"height": 5.0, "width": 10.0, "center": 40.0},
    "time": {"t_end": 20.0},
    "notes": ["A bump on the paper's bed at h_stop, half of it (a symmetry plane at y = 0), "
              "periodic along the slope: seconds. cases/solitary_3d_32deg.toml runs the "
              "paper's bump on the open bed."],
}


def _counts(case: Case):
    """``(columns along x, rows across, levels, unknowns)`` of the case's 3-D mesh,
    from the counts (nothing built)."""
    a, w = case.section("avalanche"), case.section("width")
    try:
        nx = (len(builder.front_vertices(case)) - 1 if a["x_grading"] == "front" else a["Nx"])
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    deg = a["degree"]
    ncx = nx * deg + (0 if a["domain"] == "periodic" else 1)
    ncy = w["Ny"] * deg + (0 if w["y_boundary"] == "periodic" else 1)
    nlev = a["Nz"] * deg + 1
    return ncx, ncy, nlev, ncx * ncy * nlev


def memory_estimate_gb(unknowns: int) -> float:
    """The peak memory of a run of this many unknowns of rho (:data:`BYTES_PER_UNKNOWN`)."""
    return unknowns * BYTES_PER_UNKNOWN / 1e9


def _machine_memory_gb() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError, AttributeError):
        return math.inf


def check(case: Case):
    """The avalanche kind's checks of the problem, the width, and the size and memory
    of the mesh before anything is built."""
    builder.check_problem(case)
    w, t, o = case.section("width"), case.section("time"), case.section("output")
    if w["W"] / w["Ny"] < 1e-3:
        raise CaseError(f"{case.path}: [width] W / Ny = {w['W'] / w['Ny']:.3g} grains: the "
                        "cells across the slope must be at least 0.001 grain wide")
    if w["y_boundary"] == "periodic" and w["Ny"] < 2:
        raise CaseError(f"{case.path}: [width] y_boundary = 'periodic' needs Ny >= 2 (got "
                        f"{w['Ny']})")
    dy = w["W"] / w["Ny"]
    if w["half_width"] is not None and w["half_width"] < 2 * dy:
        raise CaseError(f"{case.path}: [width] half_width = {w['half_width']:g} is narrower "
                        f"than two cells across the slope (W / Ny = {dy:.3g}): refine Ny or "
                        "widen the bump")
    ncx, ncy, nlev, n = _counts(case)
    if n > MAX_UNKNOWNS_3D:
        raise CaseError(f"{case.path}: the 3-D mesh would have {n:,} unknowns of rho ({ncx} x "
                        f"{ncy} columns x {nlev} levels); at most {MAX_UNKNOWNS_3D:,}")
    need, have = memory_estimate_gb(n), _machine_memory_gb()
    if need > MEMORY_SHARE * have:
        raise CaseError(f"{case.path}: the 3-D mesh ({n:,} unknowns of rho: {ncx} x {ncy} "
                        f"columns x {nlev} levels) needs about {need:.1f} GB; this machine "
                        f"has {have:.1f} GB ({MEMORY_SHARE:.0%} of it may be planned): "
                        "coarsen the mesh")
    if t["t_end"] / o["interval"] > MAX_OUTPUTS:
        raise CaseError(f"{case.path}: [time] t_end / [output] interval = "
                        f"{t['t_end'] / o['interval']:.3g} outputs, more than {MAX_OUTPUTS:,}")


def inert_keys(case: Case) -> dict:
    """The mesh's, the frame's and the stepper's keys that cannot act (as in the
    avalanche kind), and ``half_width`` under a bump of height 0."""
    out = {**builder.mesh_inert(case), **builder.frame_inert(case, case.section("frame")["mode"]),
           **builder.time_inert(case)}
    out.update({f"time.{k}": "the 3-D run starts every step from the extrapolation and "
                             "refactorizes in place (one row of columns along x is needed "
                             "to measure the wave's translation)"
                for k in ("front_cfl", "translate_lu", "newton_start")})
    if case.section("bump")["height"] == 0:
        out["width.half_width"] = "the bump has height 0"
    return out


def check_resume(case: Case, out: Path):
    ck = Checkpoint(Path(out) / "checkpoint.npz")
    if ck.exists():
        try:
            data, extra = ck.load()
            t = float(data["t0"])
        except Exception:  # the run reports an unreadable checkpoint itself
            return
        if extra.get("case_hash") != builder.case_hash(case):
            return  # the run refuses a checkpoint of another case, naming both hashes
        if case.section("time")["t_end"] < t - 1e-9:
            raise CaseError(f"{case.path}: [time] t_end = {case.section('time')['t_end']:g} "
                            f"is before the checkpoint's time {t:.6g}")


OUTPUT_FILES = frozenset({"layer.pvd", "layer_surface.pvd", "open_in_paraview.py",
                          "timeseries.csv", "maps.npz", "final_state.npz", "checkpoint.npz",
                          "run.log", "summary.csv"})
PLOT_FILES = frozenset({"h_maps.png", "front_lines.png", "timeseries.png"})
#: the 2-D twin's (written with output.twin, removed without it or when the twin stops)
TWIN_FILES = frozenset({"twin.npz", "centreline.png"})
VTU_FILE = re.compile(r"layer_\d{5,}(_surface)?\.vtu")


def writes(case: Case):
    """Whether a run of ``case`` writes or removes a file of the given name."""
    names = (OUTPUT_FILES | TWIN_FILES
             | (PLOT_FILES if case.section("output")["plots"] else frozenset()))
    return lambda name: name in names or VTU_FILE.fullmatch(name) is not None


def _build(case: Case):
    """``(problem, initial state, info)``: the 2-D columns and levels extruded across
    the slope."""
    a, w, b = case.section("avalanche"), case.section("width"), case.section("bump")
    try:
        ref2 = builder.mesh_of(case)
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    prob2, _, info = builder.build_problem(case, ref=ref2)
    try:
        ref = extruded_mesh(ref2, np.linspace(0.0, w["W"], w["Ny"] + 1), w["y_boundary"])
    except MeshError as e:
        raise CaseError(f"{case.path}: {e}") from None
    prob = AvalancheProblem3D(ref, info["slope"], prob2.material, prob2.scales,
                              surface_condition=a["surface_condition"],
                              inflow_thickness=None if ref.periodic_x else info["h_bed"],
                              preconditioner=w["preconditioner"])
    try:
        state = initial_state3d(prob, info["h_bed"], b["height"], b["width"], b["center"],
                                b["shape"], INF if w["half_width"] is None else w["half_width"],
                                case.section("initial")["rho"])
    except ParameterError as e:
        raise CaseError(f"{case.path}: {e}") from None
    return prob, state, info


class _Run:
    """The output loop of a 3-D run: snapshots, VTU, maps, checkpoints, the log."""

    def __init__(self, case: Case, out: Path, context: RunContext):
        self.case, self.out, self.context = case, out, context
        self.prob, state0, self.info = _build(case)
        fo = builder.frame_options(case)
        ref = self.prob.ref
        self.frame = (FrameController(fo, ref.x_col, ref.L, self.info["h_bed"],
                                      profile=ref.centreline) if fo.mode != "lab" else None)
        self.stepper = TimeStepper(self.prob, state0, options=builder.stepper_options(case),
                                   frame=self.frame)
        self.stepper.log = self.log
        self.rows, self.maps, self.lines, self.positions, self.entries = [], [], [], [], []
        self.n_out, self.lines_log, self.resumed_from = 0, [], None
        self.hash = builder.case_hash(case)
        self.ck = Checkpoint(out / "checkpoint.npz")
        self.fields = {**builder.vtu_parameters(case, self.prob, self.info),
                       "W [d]": ref.Ly}

    def log(self, msg):
        self.lines_log.append(msg)

    # -- outputs ----------------------------------------------------------------------
    def _snapshot(self):
        st = self.stepper
        last = None if not self.lines else {"front_line": self.lines[-1]}
        snap = layer_snapshot(self.prob, st.state, self.info["h_bed"],
                              self.case.section("frame")["threshold"], st.frame_position,
                              st.frame_speed, last)
        row = {k: snap[k] for k in SNAPSHOT_COLUMNS}
        mass0 = self.rows[0]["mass"] if self.rows else row["mass"]
        row["mass_drift"] = (row["mass"] - st.budget[0]) / mass0  # against its budget
        self.rows.append(row)
        self.maps.append(np.asarray(st.state.h).reshape(self.prob.ref.ncx, self.prob.ref.ncy))
        self.lines.append(snap["front_line"])
        self.positions.append(st.frame_position)

    def _vtu(self):
        st = self.stepper
        stem = f"layer_{len(self.entries):05d}"  # (a solver stop's state gets its own)
        names = write_layer_vtu(self.out, stem, self.prob, st.state, st.frame_position,
                                {"TimeValue": st.t, **self.fields})
        self.entries.append((st.t, *names))
        write_pvd(self.out / "layer.pvd", [(t, a) for t, a, _ in self.entries])
        write_pvd(self.out / "layer_surface.pvd", [(t, b) for t, _, b in self.entries])

    def _write_tables(self):
        write_csv(self.out / "timeseries.csv", list(COLUMNS),
                  [[r.get(k, math.nan) for k in COLUMNS] for r in self.rows])
        ref = self.prob.ref
        save_npz(self.out / "maps.npz", t=np.array([r["t"] for r in self.rows]),
                 h=np.array(self.maps), front_line=np.array(self.lines),
                 frame_position=np.array(self.positions), x_col=ref.x_col, y_col=ref.y_col,
                 h_bed=self.info["h_bed"])
        self.write_log()

    def write_log(self):
        with atomic_write(self.out / "run.log", "w") as fh:
            fh.write("\n".join(self.lines_log) + "\n")

    def _checkpoint(self):
        extra = {"case_hash": self.hash, "n_out": self.n_out, "rows": self.rows,
                 "entries": [list(e) for e in self.entries], "log": self.lines_log,
                 "lines": [list(map(float, x)) for x in self.lines],
                 "positions": self.positions}
        self.ck.save(self.stepper, extra)

    def resume(self):
        try:
            data, extra = self.ck.load()
        except Exception as e:
            raise CaseError(f"the checkpoint {self.ck.path} is unreadable ({type(e).__name__}: "
                            f"{e}); run with --overwrite to start again") from None
        if extra.get("case_hash") != self.hash:
            raise CaseError(f"{self.ck.path}: the checkpoint belongs to a different case "
                            f"(hash {extra.get('case_hash')} != {self.hash}); run with "
                            "--overwrite to start again")
        try:
            self.stepper.restore(data)
            with np.load(self.out / "maps.npz") as z:
                n = len(extra["rows"])
                self.maps = list(z["h"][:n])
        except (OSError, KeyError, ValueError, IndexError) as e:
            raise CaseError(f"{self.out}: cannot resume ({type(e).__name__}: {e}); run with "
                            "--overwrite to start again") from None
        self.n_out, self.rows = int(extra["n_out"]), list(extra["rows"])
        self.entries = [tuple(e) for e in extra["entries"]]
        self.lines = [np.array(x, float) for x in extra["lines"]]
        self.positions = list(extra["positions"])
        self.lines_log = list(extra["log"])
        self.resumed_from = self.stepper.t
        for f in self.out.glob("layer_*.vtu"):  # files written after the checkpoint
            if not any(f.name in e[1:] for e in self.entries):
                f.unlink()
        write_pvd(self.out / "layer.pvd", [(t, a) for t, a, _ in self.entries])
        write_pvd(self.out / "layer_surface.pvd", [(t, b) for t, _, b in self.entries])
        self.log(f"resumed from checkpoint at t = {self.stepper.t:.6g}")

    # -- the loop ---------------------------------------------------------------------
    def run(self):
        st, o = self.stepper, self.case.section("output")
        t_end = self.case.section("time")["t_end"]
        every = self.case.section("checkpoint")["every"]
        if self.resumed_from is None:
            self.log(f"mesh: {self.prob.ref.describe()}")
            self._snapshot()
            self._vtu()
            self._write_tables()
        wall0, n0, error = time.perf_counter(), st.nstep, None
        try:
            while st.t < t_end - 1e-9:
                t_next = min((self.n_out + 1) * o["interval"], t_end)
                its0 = st.stats["newton_iterations"]
                for si in st.advance(t_next):
                    if self.context.progress:
                        rate = (st.nstep - n0) / max(time.perf_counter() - wall0, 1e-9)
                        self.context.progress(float(st.t), t_end, f"dt={si.dt:.3g} "
                                              f"steps/s={rate:.2f} newton={si.iterations}")
                self.n_out += 1
                self._snapshot()
                r = self.rows[-1]
                self.log(f"t = {st.t:.6g}: {st.stats['newton_iterations'] - its0} Newton "
                         f"iterations; x_front {r['x_front']:.5g}, h_max {r['h_max']:.4g}, "
                         f"half-width {r['half_width']:.4g}, mass {r['mass']:.10g}")
                final = st.t >= t_end - 1e-9
                if final or (o["vtu_every"] and self.n_out % o["vtu_every"] == 0):
                    self._vtu()
                self._write_tables()
                if self.n_out % every == 0 or final:
                    self._checkpoint()
        except SolverStop as e:
            error = e
            self.log(str(e))
            if self.entries and self.entries[-1][0] != st.t:
                self._vtu()
        st.close()
        self.log(f"t = {st.t:.6g}: " + ("stopped by the solver" if error else "end time reached"))
        self._write_tables()
        save_npz(self.out / "final_state.npz", t=st.t, rho=st.state.rho, h=st.state.h,
                 x_col=self.prob.ref.x_col, y_col=self.prob.ref.y_col,
                 s_lev=self.prob.ref.s_lev, frame_position=st.frame_position)
        return error, time.perf_counter() - wall0


def _front_speed(rows):
    """The centreline front's lab speed over the last half of the run (least squares),
    NaN with fewer than three finite positions."""
    t = np.array([r["t"] for r in rows])
    x = np.array([r["x_front"] for r in rows])
    keep = np.isfinite(x) & (t >= 0.5 * t[-1])
    if keep.sum() < 3:
        return math.nan
    return float(np.polyfit(t[keep], x[keep], 1)[0])


def _twin(run):
    """The 2-D twin of the run (:func:`~pft_fem.avalanche.layer3d.twin_run`) through the
    run's output times, and its figures for ``summary.csv``."""
    case, info = run.case, run.info
    prob2, state2, _ = builder.build_problem(case, ref=builder.mesh_of(case))
    fo = builder.frame_options(case)
    frame = (FrameController(fo, prob2.ref.x_col, prob2.ref.L, info["h_bed"])
             if fo.mode != "lab" else None)
    stepper = TimeStepper(prob2, state2, options=builder.stepper_options(case), frame=frame)
    wall = time.perf_counter()
    try:
        rec = twin_run(stepper, run.prob.ref, [r["t"] for r in run.rows], info["h_bed"],
                       case.section("frame")["threshold"])
    except SolverStop as e:
        run.log(f"2-D twin: stopped ({e}); no comparison")
        return None, {"twin_status": f"stopped: {e}"}
    finally:
        stepper.close()
    save_npz(run.out / "twin.npz", x_col=prob2.ref.x_col, **rec)
    rows = [{"t": t, "x_front": x} for t, x in zip(rec["t"], rec["x_front"], strict=True)]
    speed = _front_speed(rows)
    figures = {"twin_status": f"t = {rec['t'][-1]:.6g} reached", "twin_front_speed": speed,
               "twin_h_max": float(rec["h"][-1].max())}
    run.log(f"2-D twin to t = {rec['t'][-1]:.6g} ({time.perf_counter() - wall:.1f} s): front "
            f"speed {speed:.4g}, h_max {figures['twin_h_max']:.4g}")
    return rec, figures


def _plots(run, files, twin=None):
    from ...plots.layer3d import plot_centreline, plot_front_lines, plot_layer_timeseries, plot_maps

    ref, out = run.prob.ref, run.out
    title = run.case.data.get("name", "")
    times = [r["t"] for r in run.rows]
    files.append(plot_maps(ref.x_col, ref.y_col, times, run.maps, run.positions,
                           run.info["h_bed"], out / "h_maps.png", title))
    files.append(plot_front_lines(ref.y_col, times, run.lines, out / "front_lines.png", title))
    files.append(plot_layer_timeseries(run.rows, out / "timeseries.png", title))
    if twin is not None:
        centre = [ref.centreline(H.ravel()) for H in run.maps]
        files.append(plot_centreline(ref.x_col, times, centre, run.positions,
                                     [r["x_front"] for r in run.rows], twin, run.info["h_bed"],
                                     out / "centreline.png", title))


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    r = _Run(case, out, context)
    if context.resume and r.ck.exists():
        r.resume()
    error, wall = r.run()
    twin, twin_figures = _twin(r) if case.section("output")["twin"] else (None, {})
    r.write_log()  # with the twin's lines
    if twin is None:  # no twin this time: none of an earlier run's left beside this one
        for name in TWIN_FILES:
            (out / name).unlink(missing_ok=True)
    st, last = r.stepper, r.rows[-1]
    mass0 = r.rows[0]["mass"]
    summary = {"status": "stopped by the solver" if error else "end time reached",
               "t": st.t, "slope": r.info["slope"], "h_stop": r.info["h_stop"],
               "h_bed": r.info["h_bed"], "mesh": r.prob.ref.describe(),
               "unknowns": r.prob.ref.N + r.prob.ref.ncol, "front_speed": _front_speed(r.rows),
               "x_front": last["x_front"], "h_max": last["h_max"],
               "h_max_centreline": last["h_max_centreline"], "half_width": last["half_width"],
               "mass": last["mass"], "excess_mass": last["excess_mass"],
               "max_relative_mass_error": max(abs(st.budget[0] - r.prob.mass(st.state.h))
                                              / mass0,
                                              *(abs(x.get("mass_drift", 0.0)) for x in r.rows)),
               "steps": st.nstep, "newton_iterations": st.stats["newton_iterations"],
               "jacobians": st.stats["jacobians"], "rejected_steps": st.stats["rejected"],
               "step_cuts": st.stats["cuts"], "wall_seconds": wall,
               "resumed_from": math.nan if r.resumed_from is None else r.resumed_from,
               **twin_figures}
    files = [out / n for n in ("layer.pvd", "layer_surface.pvd", "timeseries.csv",
                               "maps.npz", "final_state.npz", "run.log")]
    files.append(write_csv(out / "summary.csv", list(summary), [list(summary.values())]))
    files.append(write_layer_paraview_script(out, r.prob.ref.L, r.prob.ref.Ly,
                                             float(np.max(st.state.h)),
                                             max(x["h_max"] for x in r.rows) - r.info["h_bed"]))
    if twin is not None:
        files.append(out / "twin.npz")
    if case.section("output")["plots"]:
        _plots(r, files, twin)
    lines = [f"  t = {st.t:.6g} ({summary['status']}), {st.nstep} steps, "
             f"{summary['newton_iterations']} Newton iterations, {wall:.1f} s",
             f"  mesh: {summary['mesh']}",
             f"  centreline front at x = {last['x_front']:.5g}, speed {summary['front_speed']:.4g}"
             f" sqrt(gd); h_max {last['h_max']:.4g}; half-width {last['half_width']:.4g} d",
             f"  mass {last['mass']:.10g} (relative budget error "
             f"{summary['max_relative_mass_error']:.2g})"]
    if twin is not None:
        lines.append(f"  2-D twin: front speed {twin_figures['twin_front_speed']:.4g} "
                     f"sqrt(gd), h_max {twin_figures['twin_h_max']:.4g} (centreline.png)")
    elif twin_figures:
        lines.append(f"  2-D twin {twin_figures['twin_status']}: no comparison")
    res = RunResult(KIND, out, files, lines, summary, (r.prob, st.state))
    if error is not None:
        lines.append(f"  ERROR: {error}")
        res.summary["error"] = str(error)
        raise RunFailed(str(error), res, error.time, error.place) from None
    return res
