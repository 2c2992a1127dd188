"""Figures of an avalanche run: Fig. 10b-style profiles, time series, and an
off-screen pyvista rendering of rho on the deformed domain."""

from __future__ import annotations

import os

import numpy as np

from ..io import atomic_path
from .common import caption, new_figure, save

EXPERIMENT_SPEED = 1.9  # the experiment's avalanche speed, sqrt(g d) (the paper, Sec. V)
TIME = r"time $t$ ($\sqrt{d/g}$)"

__all__ = ["plot_wave", "plot_wave_history", "plot_timeseries", "plot_spacetime", "render_rho",
           "wave_frame"]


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


def _moving_only(z_stat, v_surface, fraction=0.01):
    """z_stat where the column moves (surface velocity above ``fraction`` of the
    largest), NaN elsewhere: in a jammed column v = 0.1 V_s has no meaning."""
    z = np.array(z_stat, float)
    v = np.asarray(v_surface, float)
    z[~(v > fraction * max(float(np.nanmax(v)), 1e-300))] = np.nan
    return z


def _draw_wave(a, x, h, z_stat, v_surface, h_stop, top):
    """h, z_stat (under moving columns), h_stop on ``a`` and the surface velocity on
    a twin axis, which is returned."""
    a.plot(x, h, "k-", label="h(x)")
    a.plot(x, _moving_only(z_stat, v_surface), "C0--", label=r"$z_{stat}(x)$")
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
    a.set_title(fr"the wave at t = {state.t:.5g}: thickness h, static layer $z_{{stat}}$, "
                "surface velocity", fontsize=10)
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
    """Off-screen pyvista rendering of rho on the deformed mesh (PNG)."""
    os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
    import pyvista as pv

    try:  # no display here: VTK warns once about the X server, then renders with EGL
        from vtkmodules.vtkCommonCore import vtkLogger

        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    except ImportError:  # pragma: no cover
        pass

    from ..avalanche.observers import grid_fields

    pts, (kind, conn), data, *_ = grid_fields(prob, state)
    vtk_type = {"triangle": pv.CellType.TRIANGLE, "triangle6": pv.CellType.QUADRATIC_TRIANGLE,
                "quad": pv.CellType.QUAD, "quad9": pv.CellType.BIQUADRATIC_QUAD}[kind]
    cells = np.hstack([np.full((len(conn), 1), conn.shape[1]), conn]).ravel()
    grid = pv.UnstructuredGrid(cells, np.full(len(conn), vtk_type), pts)
    grid.point_data["rho"] = data["rho"]
    L = prob.ref.L
    hmax = float(np.max(state.h))
    zscale = zscale or max(1.0, 0.15 * L / hmax)
    pl = pv.Plotter(off_screen=True, window_size=(1600, 500))
    pl.add_mesh(grid, scalars="rho", cmap="viridis", clim=(0.0, 1.0),
                scalar_bar_args={"title": "", "n_labels": 5, "fmt": "%.2f"})
    pl.set_scale(zscale=1.0, yscale=zscale)
    pl.enable_parallel_projection()
    pl.view_xy()
    # fit the domain's width to the window (the scalar bar sits below it)
    w, hgt = pl.window_size
    pl.camera.parallel_scale = 0.5 * L / (w / hgt) * 1.08
    pl.camera.focal_point = (0.5 * L, 0.5 * zscale * hmax - 0.1 * L / (w / hgt), 0.0)
    pl.camera.position = (0.5 * L, 0.5 * zscale * hmax - 0.1 * L / (w / hgt), 10.0 * L)
    pl.add_text(f"order parameter rho (colour bar: 0 fluidized .. 1 jammed), t = {state.t:.5g};"
                f" z exaggerated x{zscale:.3g}, lengths in grains", font_size=10)
    with atomic_path(path) as tmp:
        pl.screenshot(str(tmp) if str(tmp).endswith(".png") else str(tmp) + ".png")
        if not str(tmp).endswith(".png"):
            os.replace(str(tmp) + ".png", tmp)
    pl.close()
    return path
