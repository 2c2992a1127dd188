"""Figures of a 3-D avalanche run (``avalanche3d`` kind): maps of ``h(x, y)``, the front
line across the slope, the time series of the centreline front, heights and width, and
the centreline against the 2-D twin."""

from __future__ import annotations

import math

import numpy as np

from .common import new_figure, save

__all__ = ["plot_maps", "plot_front_lines", "plot_layer_timeseries", "plot_centreline"]


def plot_maps(x_col, y_col, times, maps, positions, h_bed, path, title=""):
    """``h - h_bed`` over the bed (lab ``x``, ``y``) at up to four of the output
    ``times`` (first, last and two between), one panel each, one colour scale."""
    n = len(times)
    pick = sorted({0, n - 1, n // 3, (2 * n) // 3}) if n > 1 else [0]
    fig, axes = new_figure(1, len(pick), size=(6.5, 1.8))
    axes = axes[:, 0]
    vmax = max(float(np.max(np.asarray(maps)[pick] - h_bed)), 1e-9)
    for ax, i in zip(axes, pick, strict=True):
        H = np.asarray(maps[i]) - h_bed
        im = ax.pcolormesh(np.asarray(x_col) + positions[i], y_col, H.T, shading="nearest",
                           vmin=0.0, vmax=vmax, cmap="viridis")
        ax.set_ylabel("y (d)")
        ax.set_title(f"t = {times[i]:.4g}", fontsize=8, loc="left")
    axes[-1].set_xlabel("x, lab frame (d)")
    fig.colorbar(im, ax=list(axes), label="h - h_bed (d)", shrink=0.9)
    if title:
        fig.suptitle(title, fontsize=9)
    return save(fig, path)


def plot_front_lines(y_col, times, lines, path, title=""):
    """The front ``x_f(y)`` at each output time (lab frame): a straight front is a
    vertical line; curvature and fingers show as its bending."""
    fig, axes = new_figure(size=(5.5, 4.0))
    ax = axes[0, 0]
    cmap = __import__("matplotlib").colormaps["plasma"]
    n = len(times)
    for i, (t, line) in enumerate(zip(times, lines, strict=True)):
        line = np.asarray(line, float)
        if np.any(np.isfinite(line)):
            ax.plot(line, y_col, color=cmap(i / max(n - 1, 1)), lw=1.0,
                    label=f"t = {t:.4g}" if i in (0, n - 1) else None)
    ax.set_xlabel("front position x_f (d), lab frame")
    ax.set_ylabel("y (d)")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    return save(fig, path)


def plot_layer_timeseries(rows, path, title=""):
    """The centreline front, the heights and the lateral half-width against time."""
    t = np.array([r["t"] for r in rows])
    fig, axes = new_figure(1, 3, size=(5.5, 2.3))
    axes = axes[:, 0]
    axes[0].plot(t, [r["x_front"] for r in rows], "k-")
    axes[0].set_ylabel("x_front (d)")
    axes[1].plot(t, [r["h_max"] for r in rows], "b-", label="h_max")
    axes[1].plot(t, [r["h_max_centreline"] for r in rows], "c--", label="centreline")
    axes[1].set_ylabel("h (d)")
    axes[1].legend(fontsize=8)
    hw = [r["half_width"] for r in rows]
    axes[2].plot(t, [v if math.isfinite(v) else np.nan for v in hw], "g-")
    axes[2].set_ylabel("half-width (d)")
    axes[2].set_xlabel("t (sqrt(d/g))")
    if title:
        fig.suptitle(title, fontsize=9)
    return save(fig, path)


def plot_centreline(x_col, times, centre, positions, fronts, twin, h_bed, path, title=""):
    """The centreline ``h(x)`` of the 3-D run (solid) against its 2-D twin (dashed) at up
    to four output ``times`` (lab ``x``), and both fronts against time.  ``centre``: the
    centreline's ``h`` per output; ``fronts``: its front positions; ``twin``: the
    :func:`~pft_fem.avalanche.layer3d.twin_run` record at the same times."""
    n = len(times)
    pick = sorted({0, n - 1, n // 3, (2 * n) // 3}) if n > 1 else [0]
    fig, axes = new_figure(2, 1, size=(5.0, 3.6))
    ax, bx = axes[0, 0], axes[0, 1]
    cmap = __import__("matplotlib").colormaps["viridis"]
    x = np.asarray(x_col, float)
    for k, i in enumerate(pick):
        c = cmap(k / max(len(pick) - 1, 1))
        ax.plot(x + positions[i], centre[i], color=c, lw=1.2, label=f"t = {times[i]:.4g}")
        ax.plot(x + twin["frame_position"][i], twin["h"][i], color=c, lw=1.0, ls="--")
    ax.axhline(h_bed, color="0.6", lw=0.6)
    ax.set_xlabel("x, lab frame (d)")
    ax.set_ylabel("h on the centreline (d)")
    ax.legend(fontsize=7, title="solid 3-D, dashed 2-D twin", title_fontsize=7)
    bx.plot(times, fronts, color="C0", lw=1.2, label="3-D centreline")
    bx.plot(twin["t"], twin["x_front"], color="C1", lw=1.0, ls="--", label="2-D twin")
    bx.set_xlabel("t (sqrt(d/g))")
    bx.set_ylabel("front position x_f (d), lab frame")
    bx.legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return save(fig, path)
