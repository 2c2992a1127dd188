"""Figures of an avalanche run: Fig. 10b-style profiles, time series, and an
off-screen pyvista rendering of rho on the deformed domain."""

from __future__ import annotations

import math
import os
import textwrap

import numpy as np

from ..avalanche.diagnostics import fate, static_layer_where_moving
from ..avalanche.observers import grid_fields, vertical_exaggeration
from ..io import atomic_path
from .common import caption, new_figure, save

EXPERIMENT_SPEED = 1.9  # the experiment's avalanche speed, sqrt(g d) (the paper, Sec. V)
TIME = r"time $t$ ($\sqrt{d/g}$)"

__all__ = ["plot_wave", "plot_wave_history", "plot_timeseries", "plot_spacetime", "render_rho",
           "wave_frame", "wave_state"]


def wave_state(tracker) -> str:
    """What the last state of a run is, in words, from its tracker: a wave of the
    periodic domain on its own deposit (once its front has reached ground it passed
    over), or the fate of the wave on a fresh bed over the last ``[wave] window``
    (:func:`~pft_fem.avalanche.diagnostics.fate`); "" before the first output."""
    if not tracker.snapshots:
        return ""
    last, w = tracker.snapshots[-1], tracker.window
    t = tracker.series("t")
    name, rate, _ = fate(tracker, w)
    if name in ("arrested", "whole layer flows"):
        return {"arrested": "arrested: no moving layer left",
                "whole layer flows": "the whole layer flows: no solitary wave"}[name]
    if last.lapped:
        t_lap = next(s.t for s in tracker.snapshots if s.lapped)
        dep = last.deposit - tracker.h_bed
        dep = f", deposit\u00a0−\u00a0bed = {dep:+.2g}" if math.isfinite(dep) else ""
        return (f"a wave of the periodic domain on its own deposit (reached at t = {t_lap:.4g}"
                f"{dep}), not a solitary wave on the bed")
    bed = "on a fresh bed" if not tracker.problem.ref.periodic else \
        "on the bed, before its front reaches its own deposit"
    if t[-1] - t[0] < w:
        return f"{bed}; its fate is not decided yet (the run is shorter than {w:g} time units)"
    if name == "undecided":
        return f"{bed}; fate undecided (the wave's extent jumped within the last {w:g} time units)"
    how = (f"excess mass {100 * rate:+.2g} % per time unit over the last {w:g}"
           if math.isfinite(rate) else f"over the last {w:g} time units")
    return f"{bed}: {name} ({how})"


def wave_frame(prob, tracker):
    """Shift ``x`` so that the front sits at 0 and the wave (behind it) is in view."""
    L = prob.ref.L
    last = tracker.snapshots[-1] if tracker.snapshots else None
    periodic = prob.ref.periodic
    if last is not None and last.exists:
        xf = last.x_front % L if periodic else last.x_front - last.frame_position
    else:
        xf = 0.75 * L
    x = _shifted(prob.ref.x_col, xf, L, periodic)
    return x, np.argsort(x)


def _shifted(x, x0, L, periodic=True):
    """``x`` relative to ``x0``; periodic: in ``[-0.75 L, 0.25 L)``, so that the wave,
    which lies behind ``x0``, is in view."""
    if not periodic:
        return x - x0
    return (x - x0 + 0.75 * L) % L - 0.75 * L


def _draw_wave(a, x, h, z_stat, v_surface, h_stop, top):
    """h, z_stat (under moving columns), h_stop on ``a`` and the surface velocity on
    a twin axis, which is returned."""
    a.plot(x, h, "k-", label="h(x)")
    a.plot(x, static_layer_where_moving(z_stat, v_surface), "C0--", label=r"$z_{stat}(x)$")
    a.axhline(h_stop, color="0.6", lw=0.8, ls=":", label=r"$h_{stop}$")
    a.set_ylim(0, top)
    a.grid(alpha=0.3)
    b = a.twinx()
    b.plot(x, v_surface, "C3-", lw=0.9, label="v(x) surface")
    return b


def plot_wave(prob, state, cols, tracker, path, title=""):
    """h(x), z_stat(x) and the surface velocity v(x) of a state (Fig. 10b)."""
    x, o = wave_frame(prob, tracker)
    fig, ax = new_figure(size=(8, 4.2))
    a = ax[0, 0]
    b = _draw_wave(a, x[o], cols["h"][o], cols["static_layer"][o],
                   cols["surface_velocity"][o], tracker.h_stop,
                   1.08 * float(np.nanmax(cols["h"])))
    a.set_xlabel(r"$x - x_{front}$ (grains)")
    a.set_ylabel("h, z (grains)")
    b.set_ylabel(r"surface velocity $v/\sqrt{gd}$", color="C3")
    last = tracker.snapshots[-1]
    if last.exists:
        lo = max(-(last.width * 1.6 + 20), -0.75 * prob.ref.L)
        a.set_xlim(lo, 0.15 * last.width + 10)
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    what = textwrap.fill(f"the wave at t = {state.t:.5g}: {wave_state(tracker)}", 100)
    a.set_title(what + "\n" + r"thickness h, static layer $z_{stat}$, surface velocity",
                fontsize=9)
    caption(fig, title)
    return save(fig, path)


def plot_wave_history(profiles_npz, path, h_stop, n=5, title=""):
    """Fig. 10b-style panels at ``n`` times spread over the run.

    Each panel shows h(x), z_stat(x) and the surface velocity v(x) in the frame
    of the highest point (x - x_peak), so that a wave that is still changing, or
    dies, is seen through its life and not only in its final state.
    """
    with np.load(profiles_npz) as z:
        x, t, h = z["x"], z["t"], z["h"]
        vs, zs = z["surface_velocity"], z["static_layer"]
        periodic = bool(z["periodic"]) if "periodic" in z.files else True
        L = float(z["L"]) if "L" in z.files else x[-1] + (x[1] - x[0]) - x[0]
    idx = sorted(set(np.linspace(0, len(t) - 1, min(n, len(t))).round().astype(int)))
    fig, ax = new_figure(1, len(idx), size=(8, 1.9))
    vmax = max(float(np.nanmax(vs[idx])), 1e-12)
    lo, hi = np.inf, -np.inf
    for a, i in zip(ax[:, 0], idx, strict=True):
        xs = _shifted(x, x[int(np.argmax(h[i]))], L, periodic)
        o = np.argsort(xs)
        lo, hi = min(lo, float(xs.min())), max(hi, float(xs.max()))
        b = _draw_wave(a, xs[o], h[i][o], zs[i][o], vs[i][o], h_stop,
                       1.08 * float(np.nanmax(h[idx])))
        a.set_ylabel("h, z (d)")
        b.set_ylim(0, 1.1 * vmax)
        b.set_ylabel(r"$v/\sqrt{gd}$", color="C3")
        a.text(0.01, 0.92, f"t = {t[i]:.4g}", transform=a.transAxes, va="top", fontsize=8)
    for a in ax[:, 0]:
        a.set_xlim(lo, hi)
    h1, l1 = ax[0, 0].get_legend_handles_labels()
    fig.legend(h1 + [b.get_lines()[0]], l1 + ["v(x) surface"], loc="outside lower center",
               ncol=4, fontsize=8)
    ax[-1, 0].set_xlabel(r"$x - x_{peak}$ (grains; $x_{peak}$: the highest point)")
    ax[0, 0].set_title(f"the wave at {len(idx)} times: thickness, static layer, surface velocity",
                       fontsize=10)
    caption(fig, title)
    return save(fig, path)


def _undefined_panel(a, y, why):
    """Say in the panel why a quantity has no value (instead of an empty frame)."""
    if not np.any(np.isfinite(y)):
        a.text(0.5, 0.5, why, transform=a.transAxes, ha="center", va="center", fontsize=8,
               color="0.35", wrap=True)
        return True
    return False


_PANELS = [("x_front", "front position $x_{front}$ (grains)"),
           ("front_speed", r"front speed ($\sqrt{gd}$)"),
           ("h_max", "height $h_{max}$ (grains)"), ("width", "width (grains)"),
           ("excess_mass", r"excess mass (grains$^2$)"),
           ("deposit", "deposit behind the tail (grains)")]


def plot_timeseries(tracker, path, title=""):
    """Front position and speed (with the experiment's 1.9 sqrt(gd)), height, width,
    excess mass and deposit over time."""
    t = tracker.series("t")
    fig, ax = new_figure(3, 2, size=(4.6, 2.9))
    for a, (k, lab) in zip(ax.ravel(), _PANELS, strict=True):
        y = tracker.series(k)
        a.plot(t, y, "C0-")
        if k == "front_speed":
            a.axhline(EXPERIMENT_SPEED, color="k", ls="--", lw=1,
                      label=r"experiment: 1.9 $\sqrt{gd}$")
            a.legend(fontsize=7, loc="best")
        if k == "h_max":
            a.axhline(tracker.h_stop, color="0.6", ls=":", lw=1, label=r"$h_{stop}$")
            a.legend(fontsize=7)
        if k == "width":
            a.plot(t, tracker.series("width_no_tail"), "C1--", label="without the thin tail")
            a.legend(fontsize=7)
        if k == "deposit":
            a.axhline(tracker.h_bed, color="0.6", ls=":", lw=1, label="bed")
            a.legend(fontsize=7)
        _undefined_panel(a, y, "no value yet (no wave, or no ground behind it)")
        a.set_xlabel(TIME)
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
    drift = tracker.series("mass_drift")
    ax[0, 0].set_title(f"the wave over time (mass conserved to "
                       f"{np.nanmax(np.abs(drift)):.1e}, relative)", fontsize=10, loc="left")
    caption(fig, title)
    return save(fig, path)


def _colour_limit(t, data):
    """The colour scale's top, from the data after the first 5 % of the run (an initial
    bump would saturate it), and whether values above it exist."""
    late = t >= t[0] + 0.05 * (t[-1] - t[0]) if len(t) > 2 else np.ones(len(t), bool)
    late[0] = len(t) <= 2
    top_all = float(np.nanmax(data))
    top = float(np.nanmax(data[late])) if np.any(late) else top_all
    return top, top_all > top * (1 + 1e-9)


def plot_spacetime(profiles_npz, path, title=""):
    """x-t diagram of the thickness above the bed and of the surface velocity (colours
    scaled to the run after its first 5 %, so that the initial bump does not saturate
    them; higher values are shown in the top colour, the colour bar's arrow)."""
    with np.load(profiles_npz) as z:
        x, t, h, vs = z["x"], z["t"], z["h"], z["surface_velocity"]
        moving = "frame_position" in z.files and np.any(z["frame_position"] != 0)
    fig, ax = new_figure(2, 1, size=(5.0, 4.5))
    tt = t if len(t) > 1 else np.array([t[0], t[0] + 1.0])
    for a, data, lab, cmap in ((ax[0, 0], h - h[0].min(), "h - h_bed (grains)", "magma"),
                               (ax[0, 1], vs, r"surface velocity ($\sqrt{gd}$)", "viridis")):
        top, capped = _colour_limit(t, data)
        if len(t) == 1:
            data = np.vstack([data, data])
        im = a.pcolormesh(x, tt, data, cmap=cmap, shading="nearest",
                          vmin=min(0.0, float(np.nanmin(data))), vmax=max(top, 1e-12))
        fig.colorbar(im, ax=a, label=lab + (" (capped)" if capped else ""),
                     extend="max" if capped else "neither")
        a.set_xlabel(r"$\xi = x - X(t)$ (grains, moving frame)" if moving else "x (grains)")
        a.set_ylabel(TIME)
    ax[0, 0].set_title("thickness above the bed", fontsize=10)
    ax[0, 1].set_title("surface velocity", fontsize=10)
    caption(fig, title or "space-time diagram")
    return save(fig, path)


def render_rho(prob, state, path, tracker=None, zscale=None):
    """Off-screen pyvista rendering of rho on the deformed mesh (PNG), the vertical drawn
    ``zscale`` times exaggerated (default :func:`~pft_fem.avalanche.observers.
    vertical_exaggeration`, the rule of ``open_in_paraview.py``), with rulers of x and z
    in grains (unexaggerated)."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    import pyvista as pv

    try:  # no display here: VTK warns once about the X server, then renders with EGL
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    except ImportError:  # pragma: no cover
        pass

    pts, (kind, conn), data, *_ = grid_fields(prob, state)
    L = prob.ref.L
    hmax = float(np.max(state.h))
    zscale = float(zscale or vertical_exaggeration(L, hmax))
    vtk_type = {"triangle": pv.CellType.TRIANGLE, "triangle6": pv.CellType.QUADRATIC_TRIANGLE,
                "quad": pv.CellType.QUAD, "quad9": pv.CellType.BIQUADRATIC_QUAD}[kind]
    cells = np.hstack([np.full((len(conn), 1), conn.shape[1]), conn]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(len(conn), vtk_type), pts * [1.0, zscale, 1.0])
    grid.point_data["rho"] = data["rho"]
    pl = pv.Plotter(off_screen=True, window_size=(1600, 480))
    pl.add_mesh(grid, scalars="rho", cmap="viridis", clim=(0.0, 1.0),
                scalar_bar_args={"title": "rho", "n_labels": 5, "fmt": "%.2f",
                                 "position_x": 0.3, "position_y": 0.03, "width": 0.4})
    top = _rulers(pl, L, hmax, zscale)
    pl.enable_parallel_projection()
    pl.view_xy()
    # the whole length in view, the bed at 35 % of the height (the rulers and the colour
    # bar below it), the domain in at most half the height
    w, hgt = pl.window_size
    scale = max(0.5 * 1.12 * L * hgt / w, zscale * top)  # half the view's height
    xc, yc = 0.48 * L, 0.3 * scale
    pl.camera.focal_point = (xc, yc, 0.0)
    pl.camera.position = (xc, yc, 10.0 * L)
    pl.camera.parallel_scale = scale
    px = 0.5 * w + (-0.012 * L - xc) * 0.5 * hgt / scale  # the z ruler, in pixels
    py = 0.5 * hgt + (zscale * top - yc) * 0.5 * hgt / scale
    pl.add_text("z (grains)", position=(max(px - 40, 0), py + 14), font_size=9)
    z = f"z exaggerated {zscale:g} times" if zscale != 1 else "z not exaggerated"
    pl.add_text(f"order parameter rho (0 fluidized .. 1 jammed), t = {state.t:.5g}; {z}; "
                "x and z in grains", font_size=10)
    with atomic_path(path) as tmp:
        pl.screenshot(str(tmp) if str(tmp).endswith(".png") else str(tmp) + ".png")
        if not str(tmp).endswith(".png"):
            os.replace(str(tmp) + ".png", tmp)
    pl.close()
    return path


def _nice_step(extent, n=6):
    """A step of 1, 2 or 5 times a power of ten giving about ``n`` intervals."""
    raw = max(float(extent), 1e-12) / n
    p = 10.0 ** np.floor(np.log10(raw))
    return float(min((m * p for m in (1, 2, 5, 10) if m * p >= raw), default=10 * p))


def _rulers(pl, L, hmax, zscale):
    """x along the bed and z at x = 0, both labelled in grains; returns the z ruler's
    top (grains)."""
    gap = 0.012 * L
    sx = _nice_step(L, 7)
    pl.add_ruler([0.0, -gap, 0.0], [L, -gap, 0.0], title="x (grains)", label_format="%g",
                 font_size_factor=0.5, number_labels=int(round(L / sx)) + 1
                 if abs(L / sx - round(L / sx)) < 1e-9 else None, number_minor_ticks=1)
    sz = _nice_step(hmax, 4)
    top = sz * np.ceil(hmax / sz - 1e-9)
    pl.add_ruler([-gap, zscale * top, 0.0], [-gap, 0.0, 0.0], title="", flip_range=True,
                 scale=1.0 / zscale, label_format="%g", font_size_factor=0.5,
                 number_labels=int(round(top / sz)) + 1)
    return top
