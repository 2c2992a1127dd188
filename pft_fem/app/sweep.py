"""Parameter sweeps: a base case plus axes, run in parallel, cached and resumable.

A ``sweep`` case names a base case file (any kind) and axes of case
parameters (``section.key``), combined as a grid (every combination) or a
list (one point per index).  Every point is a complete case: its resolved
parameters are hashed and it runs in ``points/<hash>/``; when it finishes,
``result.json`` is written there (whole), so a re-run skips finished points and
a killed sweep resumes where it stopped (an avalanche point also resumes from
its own checkpoint).  A point that fails records its error in its row and the
sweep goes on.  The rows are aggregated into ``sweep.csv`` and the chosen
outputs are plotted against an axis.

The row of a point has ``status`` ``ok`` or ``failed`` (with ``error``); a
run's own status (an avalanche's "stationary", "end time reached", ...) is
the output ``run_status``.

Points run on the local cores (a process pool, ``workers`` processes, default
all cores), or on a Dask distributed cluster with ``--scheduler ADDRESS`` (or
the ``scheduler`` key).

.. code-block:: toml

    kind = "sweep"
    [sweep]
    base = "../solitary_32deg.toml"
    mode = "grid"
    axes = { "avalanche.angle_deg" = [31.5, 32.3, 33.0], "material.mu0" = [0.5, 2.0] }
    outputs = ["front_speed", "width", "h_max"]
    plot_x = "avalanche.angle_deg"
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from .folder import clear
from .inputs import file_digests
from .results import RunContext, RunResult, write_csv
from .schema import Case, CaseError, read_toml, suggest

__all__ = ["sweep_points", "run_sweep", "point_hash", "flatten_summary"]

def _set(d, dotted, value):
    parts = dotted.split(".")
    for p in parts[:-1]:
        d = d.setdefault(p, {})
        if not isinstance(d, dict):
            raise CaseError(f"sweep axis {dotted!r}: {p!r} is not a section")
    d[parts[-1]] = value


def sweep_points(case: Case):
    """``[(axis values dict, raw base-case dict with the values set)]``."""
    sec = case.section("sweep")
    base_path = Path(sec["base"])
    base = read_toml(base_path)
    if base.get("kind") == "sweep":
        raise CaseError(f"{case.path}: [sweep] base {base_path} is itself a sweep; the base of "
                        "a sweep is a case of another kind")
    names = list(sec["axes"])
    if sec["mode"] == "grid":
        combos = list(itertools.product(*[sec["axes"][k] for k in names]))
    else:
        combos = list(zip(*[sec["axes"][k] for k in names], strict=True))
    out = []
    for c in combos:
        raw = copy.deepcopy(base)
        vals = dict(zip(names, c, strict=True))
        for k, v in vals.items():
            _set(raw, k, v)
        out.append((vals, raw))
    return out


def point_hash(raw, base_dir=None) -> str:
    """Hash of a point's resolved case (output-only settings excluded) and of the
    contents of every file it names (data, meshes, start files; paths relative to
    ``base_dir``), so that a changed data file makes a new point."""
    d = copy.deepcopy(raw)
    for k in ("name", "output_dir", "description"):
        d.pop(k, None)
    digests = file_digests(d, Path(base_dir) if base_dir is not None else None)
    text = json.dumps([d, digests], sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def flatten_summary(summary, prefix=""):
    out = {}
    for k, v in summary.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_summary(v, key + "."))
        elif isinstance(v, (bool, np.bool_)):
            out[key] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[key] = float(v)
        elif isinstance(v, str):
            out[key] = v
    return out


def _upgrade_row(row: dict) -> dict:
    """Read a cached row written by an earlier version: there ``status`` was the
    run's own status (e.g. "end time reached"); now it is ``ok`` or ``failed`` and
    the run's status is ``run_status``."""
    if row.get("status") not in ("ok", "failed"):
        row = dict(row)
        row["run_status"] = row.pop("status", "")
        row["status"] = "failed" if row.get("error") else "ok"
    return row


def _execute(jobs, base_path, scheduler, workers, run_point):
    """Run ``jobs`` and yield ``(index, axis values, hash, row)`` as they finish: on a
    Dask scheduler, in local worker processes, or in this process (one worker)."""
    if not jobs:
        return
    if scheduler:
        yield from _on_dask(jobs, base_path, scheduler, run_point)
        return
    if workers <= 1:
        for i, vals, raw, h, folder in jobs:
            yield i, vals, h, run_point(raw, base_path, folder)
        return
    for (i, vals, _, h, _), row in local_pool(jobs, base_path, workers, run_point):
        yield i, vals, h, row


def _on_dask(jobs, base_path, scheduler, run_point):
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise CaseError("--scheduler needs dask.distributed: pip install 'pft_fem[dask]'") \
            from None
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        msg = str(e).split("\n")[0][:200]
        raise CaseError(f"cannot reach the Dask scheduler at {scheduler!r}: {msg}") from None
    with client:
        futs = {client.submit(run_point, raw, base_path, folder, pure=False): (i, vals, h)
                for i, vals, raw, h, folder in jobs}
        for fut in as_completed(futs):
            i, vals, h = futs[fut]
            try:
                row = fut.result()
            except Exception as e:  # the worker died or lost the task: the point failed
                row = {"status": "failed", "error": f"{type(e).__name__}: {e}"}
            yield i, vals, h, row


def _die_with_parent(parent: int):
    """End this worker process when the sweep's process ends (even by SIGKILL)."""
    import signal
    import sys
    import threading

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PDEATHSIG
        except (OSError, AttributeError):
            pass

    def watch():
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True).start()
    if os.getppid() != parent:
        os._exit(1)


def _worker(conn, run_point, parent):
    """A local worker process: runs the points it is sent until told to stop."""
    _die_with_parent(parent)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        key, args = msg
        try:
            row = run_point(*args)
        except BaseException as e:  # noqa: BLE001 - the row says what happened
            row = {"status": "failed", "error": f"{type(e).__name__}: {e}"}
        conn.send((key, row))


def local_pool(jobs, base_path, workers, run_point):
    """Yield ``(job, row)`` from ``workers`` processes; a point whose process dies
    (killed, out of memory) is a failed point and a new process takes the next one."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    ctx = mp.get_context("spawn")
    pending = list(enumerate(jobs))
    busy = {}  # connection -> (process, (key, job))

    def start():
        a, b = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(b, run_point, os.getpid()), daemon=True)
        proc.start()
        b.close()
        return proc, a

    def give(proc, conn):
        key, job = pending.pop(0)
        _, _, raw, _, folder = job
        conn.send((key, (raw, base_path, folder)))
        busy[conn] = (proc, (key, job))

    try:
        for _ in range(min(workers, len(pending))):
            give(*start())
        while busy:
            ready = wait(list(busy) + [p.sentinel for p, _ in busy.values()])
            for conn in list(busy):
                proc, (key, job) = busy[conn]
                got = None
                if conn in ready or proc.sentinel in ready:
                    try:
                        got = conn.recv() if conn.poll() else None
                    except (EOFError, OSError):
                        got = None
                    if got is None and proc.is_alive():
                        continue
                else:
                    continue
                del busy[conn]
                if got is not None:
                    yield job, got[1]
                    if pending:
                        give(proc, conn)
                    else:
                        conn.send(None)
                        conn.close()
                    continue
                proc.join()
                conn.close()
                yield job, {"status": "failed", "error": "the worker process running this "
                            f"point died (exit code {proc.exitcode}: killed, or out of memory)"}
                if pending:
                    give(*start())
    finally:
        for conn, (proc, _) in busy.items():
            proc.kill()
            conn.close()


def _read_cached(res_file: Path):
    """The cached row of a finished point, or None (missing, unreadable or not a row:
    the point is computed again)."""
    try:
        row = json.loads(res_file.read_text())
    except (OSError, ValueError):
        return None
    return _upgrade_row(row) if isinstance(row, dict) else None


def _points_folder(out: Path, h: str | None = None) -> Path:
    """The sweep's ``points/`` (made) or, with ``h``, its point's ``points/<hash>``; a
    :class:`CaseError` naming it when something other than a folder of its own (a file,
    a symbolic link) is there."""
    folder = out / "points" if h is None else out / "points" / h
    if os.path.islink(folder) or os.path.lexists(folder) and not os.path.isdir(folder):
        what = "a symbolic link" if os.path.islink(folder) else "a file"
        held = "its points" if h is None else f"the point {h}"
        raise CaseError(f"sweep folder {out}: {folder} is {what}, but the sweep keeps {held} "
                        "in a folder of that name: remove it, or choose another --out")
    if h is None:
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise CaseError(f"sweep folder {out}: cannot make {folder}: "
                            f"{e.strerror or e}") from None
    elif os.path.exists(folder / "result.json") and not os.path.isfile(folder / "result.json"):
        raise CaseError(f"sweep folder {out}: {folder / 'result.json'}, the point's result, "
                        "is not a regular file (a folder, a pipe or a device; reading a pipe "
                        "would block): remove it, or choose another --out")
    return folder


def _jobs(case, points, out, retry_failed):
    base_dir = Path(case.section("sweep")["base"]).parent
    jobs, rows = [], [None] * len(points)
    for i, (vals, raw) in enumerate(points):
        h = point_hash(raw, base_dir)
        folder = _points_folder(out, h)
        row = _read_cached(folder / "result.json")
        if row is not None and (row.get("status") == "ok" or not retry_failed):
            rows[i] = (vals, h, row)
            continue
        jobs.append((i, vals, raw, h, str(folder)))
    return jobs, rows


def _write_table(path, sec, rows):
    """``sweep.csv``: one row per finished point (rewritten whole as points finish)."""
    done = [(i, r) for i, r in enumerate(rows) if r is not None]
    axes = list(sec["axes"])
    outputs = sec["outputs"] or sorted({k for _, (_, _, r) in done for k, v in r.items()
                                        if isinstance(v, float)})
    header = ["point", "hash", *axes, "status", *outputs, "error"]
    table = [[i, h, *[vals[a] for a in axes], row.get("status", "?"),
              *[row.get(o, math.nan) for o in outputs], row.get("error", "")]
             for i, (vals, h, row) in done]
    return write_csv(path, header, table), outputs


def _check_outputs(case: Case, sec, row):
    """Every name in ``[sweep] outputs`` and ``plot_y`` must be in a finished point's
    summary: a name that is not would fill its column with NaN, or leave its plot out.
    Checked on the first point that ran (it stays cached: the corrected sweep does not
    run it again)."""
    if row.get("status") != "ok":
        return
    for key in ("outputs", "plot_y"):
        missing = [o for o in sec[key] if o not in row]
        if missing:
            name = missing[0]
            given = sorted(k for k, v in row.items() if isinstance(v, (int, float))
                           and not isinstance(v, bool))
            raise CaseError(f"{case.path}: [sweep] {key}: {name!r} is not in the summary "
                            f"of the base case's runs{suggest(name, given)}; they give: "
                            f"{', '.join(given)}")


def _not_kept(folder: Path, row) -> dict:
    """The row of a point during whose run a file it reads changed: its result may mix
    the two files, so its folder is cleared (a later sweep computes it again) and the
    row says why."""
    clear(folder)
    return {**{k: v for k, v in row.items() if k in ("wall_seconds_point",)},
            "status": "failed", "error": "a file this point reads changed while it ran: "
            "its result is not kept; run the sweep again (with --resume) to compute it"}


def run_sweep(case: Case, out: Path, context: RunContext) -> RunResult:
    """Run (or resume) a sweep case; ``context.run_point`` runs one point."""
    progress = context.progress
    sec = case.section("sweep")
    out = Path(out)
    _points_folder(out)
    points = sweep_points(case)
    jobs, rows = _jobs(case, points, out, sec["retry_failed"])
    total, cached = len(points), len(points) - len(jobs)
    done = cached
    failed = sum(1 for r in rows if r is not None and r[2].get("status") != "ok")
    t0 = time.perf_counter()

    def tick():
        if progress:
            el = time.perf_counter() - t0
            ran = done - cached
            eta = el / ran * (total - done) if ran else math.nan
            progress(done, total, f"failed={failed} eta={eta:.0f}s" if ran else f"failed={failed}")

    tick()
    scheduler = context.scheduler or sec["scheduler"] or None
    nw = min(context.workers or sec["workers"] or os.cpu_count() or 1, max(len(jobs), 1))
    _write_table(out / "sweep.csv", sec, rows)
    raws = {job[0]: job[2] for job in jobs}
    base_dir = Path(sec["base"]).parent
    for i, vals, h, row in _execute(jobs, str(Path(sec["base"])), scheduler, nw,
                                    context.run_point):
        if point_hash(raws[i], base_dir) != h:  # a file it reads changed while it ran
            row = _not_kept(out / "points" / h, row)
        rows[i] = (vals, h, row)
        done += 1
        failed += row.get("status") != "ok"
        _write_table(out / "sweep.csv", sec, rows)
        tick()
        _check_outputs(case, sec, row)
    wall = time.perf_counter() - t0
    return _result(case, out, sec, rows, cached, len(jobs), wall, scheduler)


def _result(case, out, sec, rows, cached, ran, wall, scheduler):
    csv_path, outputs = _write_table(out / "sweep.csv", sec, rows)
    files = [csv_path]
    axes = list(sec["axes"])
    px = sec["plot_x"] or axes[0]
    py = sec["plot_y"] or outputs
    png = _plot(out / "sweep.png", axes, px, py, rows, case.data.get("name", ""),
                group=sec["plot_group"] or None)
    if png:
        files.append(png)
    map_note = None
    if sec["map_y"]:
        png = plot_map(out / "map.png", axes, px, sec["map_y"], sec["map_of"], rows,
                       case.data.get("name", ""))
        if png:
            files.append(png)
        else:
            map_note = (f"  no map.png: no point has the output {sec['map_of']!r} "
                        "([sweep] map_of)")
    total = len(rows)
    nf = sum(1 for _, _, r in rows if r.get("status") != "ok")
    lines = [f"sweep: {total} points ({cached} cached, {ran} run, {nf} failed) in "
             f"{wall:.1f} s on {'Dask at ' + scheduler if scheduler else 'local processes'}"]
    for _, _, r in rows:
        if r.get("status") != "ok":
            lines.append(f"  failed: {str(r.get('error', ''))[:200]}")
    if map_note:
        lines.append(map_note)
    summary = {"points": total, "cached": cached, "run": ran, "failed": nf,
               "wall_seconds": wall}
    return RunResult("sweep", out, files, lines, summary, rows)


LABELS = {  # axis labels, with units, of the outputs and parameters a sweep plots
    "width": "width of the moving layer (grains)",
    "width_no_tail": "width without the thin tail (grains)",
    "front_speed": r"front speed ($\sqrt{gd}$)", "tail_speed": r"tail speed ($\sqrt{gd}$)",
    "h_max": "height $h_{max}$ (grains)", "h_stop": "$h_{stop}$ (grains)",
    "deposit": "deposit behind the tail (grains)",
    "deposit_minus_bed": "deposit - bed (grains)", "excess_mass": r"excess mass (grains$^2$)",
    "excess_mass_initial": r"excess mass of the moving layer at the start (grains$^2$)",
    "pieces": "separate moving bodies", "pieces_max": "most separate moving bodies",
    "dexcess_mass_dt": r"d(excess mass)/dt (grains$^2/\sqrt{d/g}$)",
    "front_acceleration": r"d(front speed)/dt ($g$)", "t": r"time ($\sqrt{d/g}$)",
    "froude": r"Froude number Fr", "velocity_ratio": r"velocity ratio $r = U_f/V_s$",
    "static_layer": "static layer $z_{stat}$ (grains)",
    "froude_slope": r"flow-rule slope $a$: Fr $\approx a\,(h/h_{stop} - 1)$",
    "r_min": "smallest velocity ratio r", "r_max": "largest velocity ratio r",
    "mean_velocity": r"mean velocity $U_f$ ($\sqrt{gd}$)",
    "surface_velocity": r"surface velocity $V_s$ ($\sqrt{gd}$)",
    "slope": r"chute slope $\tan\varphi$", "slopes": r"chute slope $\tan\varphi$",
    "angle_deg": "chute angle (degrees)", "angles_deg": "chute angle (degrees)",
    "mu0": r"fluid friction $\mu_0$", "u": "exponent u of q", "rho_star": r"$\rho_*$",
    "A": "A", "delta0": r"$\delta_0$", "L": "domain length L (grains)",
    "height": "bump height (grains)", "thickness": "bed thickness (grains)",
    "thickness_over_h_stop": r"bed thickness / $h_{stop}$", "h_over_h_stop": r"$h/h_{stop}$",
}


def label(key: str) -> str:
    """A readable axis label of a sweep axis (``section.key``) or output (``key``, or
    ``variant.key`` of a flow rule's summary)."""
    if key in LABELS:
        return LABELS[key]
    head, _, tail = key.rpartition(".")
    if tail in LABELS:
        return f"{LABELS[tail]}, {head}" if head and " " in head else LABELS[tail]
    return key.replace("_", " ")


def _why_undefined(rows, output):
    """The reason the points give for ``output`` having no value (their summaries'
    ``undefined`` notes), or a generic one."""
    for _, _, r in rows:
        for part in str(r.get("undefined", "")).split("; "):
            name, _, why = part.partition(": ")
            if name == output and why:
                return why
    return "no value at any point"


def curve_axes(axes, px, rows, group=None):
    """The axes whose values separate the curves of a plot against ``px``: those of
    ``group`` (default: every axis) other than ``px`` whose value varies over ``rows``."""
    return [a for a in (group if group is not None else axes)
            if a != px and len({vals[a] for vals, _, _ in rows}) > 1]


def _plot(path, axes, px, py, rows, title, group=None):
    """``sweep.png``: ``py`` against the axis ``px``, a curve per value of the ``group``
    axes (default: every other axis whose value varies)."""
    from ..plots.sweep import plot_sweep

    return plot_sweep(path, px, py, rows, curve_axes(axes, px, rows, group), title,
                      label=label, lines=REFERENCE_LINES, why_undefined=_why_undefined)


#: measured values drawn over an output of the same name: the front speed of the
#: experiment's avalanche (the paper: 1.9 ± 0.1 sqrt(gd))
REFERENCE_LINES = {"front_speed": [(1.9, r"experiment: 1.9 $\sqrt{gd}$")]}

# colours of the categories of a map (the fates of an avalanche), the rest in turn
MAP_COLOURS = {"arrested": "#4d4d4d", "decays": "#6baed6", "steady": "#31a354",
               "grows": "#fd8d3c", "whole layer flows": "#de2d26", "undecided": "#bcbddc",
               "failed": "#ffffff"}


def plot_map(path, axes, px, py, of, rows, title):
    """``map.png``: every point at (``px``, ``py``) coloured by its output ``of`` (a
    category, e.g. the fate of an avalanche, in :data:`MAP_COLOURS`, or a number), one
    panel per value of the other axes (:func:`pft_fem.plots.sweep.plot_map`)."""
    from ..plots.sweep import plot_map as draw

    return draw(path, axes, px, py, of, rows, title, label=label, colours=MAP_COLOURS)
