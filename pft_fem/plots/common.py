"""Matplotlib figures of the steady results (no pyplot state, Agg canvas).

Every function takes plain arrays or result objects and a path, and writes
one PNG whole (temporary file, then rename).
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io import atomic_path

__all__ = ["save", "plot_profile", "plot_stability", "plot_flow_rule", "plot_ratio",
           "plot_static_layer", "plot_velocity_profiles", "new_figure"]


def new_figure(ncols=1, nrows=1, size=(5.5, 4.0)):
    fig = Figure(figsize=(size[0] * ncols, size[1] * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def save(fig, path, dpi=130):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def plot_profile(profile, path, title=""):
    """rho(z) and v(z) of one steady profile, with z_stat marked."""
    fig, ax = new_figure(2)
    a, b = ax[0]
    a.plot(profile.rho, profile.z, "C0-")
    a.set_xlabel(r"order parameter $\rho$")
    a.set_ylabel("z / d")
    a.set_xlim(0, 1.02)
    b.plot(profile.velocity, profile.z, "C1-")
    b.axhline(profile.static_layer, color="k", ls=":", lw=1,
              label=fr"$z_{{stat}}$ = {profile.static_layer:.3g}")
    b.set_xlabel(r"velocity $v/\sqrt{gd}$")
    b.legend(loc="lower right")
    for x in (a, b):
        x.set_ylim(0, profile.h)
        x.grid(alpha=0.3)
    fig.suptitle(title or fr"steady profile: $\varphi$ = {profile.angle:.2f}°, h = {profile.h:.4g}")
    return save(fig, path)


def plot_stability(angles, hstop, hstart, path, data=None, title="", extra=None):
    """Fig. 6: h_stop (solid) and h_start (dashed) vs angle."""
    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    a.plot(angles, hstop, "C0-", label=r"$h_{stop}$ (Eq. 24)")
    a.plot(angles, hstart, "C3--", label=r"$h_{start}$ (Eq. 22)")
    if extra is not None:
        a.plot(extra[0], extra[1], "ko", mfc="none", label=r"$h_{stop}$, FEM fold")
    if data is not None:
        for col, mk, lab in (("h_stop", "s", r"$h_{stop}$ data"),
                             ("h_start", "o", r"$h_{start}$ data")):
            if col in data:
                m = np.isfinite(data[col])
                a.plot(data["angle_deg"][m], data[col][m], "k" + mk, ms=5, label=lab)
    finite = np.concatenate([np.asarray(hstop)[np.isfinite(hstop)],
                             np.asarray(hstart)[np.isfinite(hstart)]])
    if finite.size:
        a.set_ylim(0, min(float(np.max(finite)) * 1.05, 40))
    a.set_xlabel(r"$\varphi$ (degrees)")
    a.set_ylabel("h / d")
    a.legend()
    a.grid(alpha=0.3)
    a.set_title(title or "stability diagram")
    return save(fig, path)


def _colors(n):
    """n colours along viridis (distinct for up to ~20 curves)."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, max(n, 1))]


def _family(ax, tables, ykey, label_fn):
    """Curves of ``ykey`` vs h/h_stop, one colour per slope, one style per table."""
    styles = ["-", "--", ":", "-."]
    for k, (label, table) in enumerate(tables):
        slopes = np.unique(table["slope"])
        colors = _colors(len(slopes))
        for i, s in enumerate(slopes):
            m = table.for_slope(s)
            ax.plot(table["h_over_h_stop"][m], table[ykey][m], styles[k % 4], color=colors[i],
                    label=label_fn(k, label, table["angle_deg"][m][0], len(slopes)))
        if len(tables) > 1 and label_fn(k, label, 0.0, 0) is None:
            ax.plot([], [], styles[k % 4], color="k", label=label)
    ax.set_xlabel(r"$h/h_{stop}$")
    ax.grid(alpha=0.3)


def plot_flow_rule(tables, path, reference=0.8, title=""):
    """Fig. 7: Fr vs h/h_stop for every slope, and the line Fr = a (x - 1)."""
    fig, ax = new_figure(size=(6.5, 4.8))
    a = ax[0, 0]
    _family(a, tables, "froude",
            lambda k, lab, ang, n: f"{ang:.1f}°" if k == 0 and 0 < n <= 16 else None)
    x = np.linspace(1, max(float(np.max(t["h_over_h_stop"])) for _, t in tables), 50)
    if reference:
        a.plot(x, reference * (x - 1), "k--", lw=1.2, label=f"{reference:g} (h/h_stop - 1)")
    a.set_ylabel(r"Fr = $U_f/\sqrt{g h \cos\varphi}$")
    a.legend(fontsize=7, ncol=2)
    a.set_title(title or "flow rule")
    return save(fig, path)


def plot_ratio(tables, path, title=""):
    """Fig. 9: r = U_f/V_s vs h/h_stop."""
    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    _family(a, tables, "velocity_ratio", lambda k, lab, ang, n: f"{lab}, {ang:.1f}°" if n else "")
    a.set_ylabel(r"$r = U_f/V_s$")
    a.legend(fontsize=7)
    a.set_title(title or "velocity ratio")
    return save(fig, path)


def plot_static_layer(tables, path, title=""):
    """Fig. 8 inset: z_stat vs h_stop (range over the depths of each slope) and
    the experimental fit z_stat = -1.1 + 0.7 h_stop."""
    fig, ax = new_figure(size=(5.5, 4.2))
    a = ax[0, 0]
    hmax = 0.0
    for k, (label, table) in enumerate(tables):
        slopes = np.unique(table["slope"])
        hs, lo, hi, mid = [], [], [], []
        for s in slopes:
            m = table.for_slope(s)
            z = table["static_layer"][m]
            hs.append(table["h_stop"][m][0])
            lo.append(np.min(z))
            hi.append(np.max(z))
            mid.append(np.median(z))
        hs, lo, hi, mid = map(np.asarray, (hs, lo, hi, mid))
        a.fill_between(hs, lo, hi, color=f"C{k}", alpha=0.25)
        a.plot(hs, mid, "-", color=f"C{k}", label=f"PFT {label} (median, range over h)")
        hmax = max(hmax, float(np.max(hs)))
    x = np.linspace(0, hmax * 1.05, 20)
    a.plot(x, -1.1 + 0.7 * x, "k--", label=r"experiment fit $-1.1 + 0.7 h_{stop}$")
    a.set_xlabel(r"$h_{stop}/d$")
    a.set_ylabel(r"$z_{stat}/d$")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(title or "static layer")
    return save(fig, path)


def plot_velocity_profiles(sets, path, title=""):
    """Fig. 8: v(z) for several depths at one slope; ``sets`` is a list of
    ``(label, profiles)`` drawn with one line style each."""
    fig, ax = new_figure(size=(5.5, 4.5))
    a = ax[0, 0]
    styles = ["-", "--", ":", "-."]
    angle = None
    for k, (label, profiles) in enumerate(sets):
        for i, p in enumerate(profiles):
            a.plot(p.velocity, p.z, styles[k % 4], color=f"C{i % 10}",
                   label=f"h = {p.h:.3g}" if k == 0 else None)
            a.plot([0, p.surface_velocity], [p.static_layer] * 2, ":", color=f"C{i % 10}",
                   lw=0.6)
            angle = p.angle
        if len(sets) > 1:
            a.plot([], [], styles[k % 4], color="k", label=label)
    a.set_xlabel(r"$v_x/\sqrt{gd}$")
    a.set_ylabel("z / d")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    if angle is not None:
        a.set_title(title or fr"velocity profiles, $\varphi$ = {angle:.2f}°")
    return save(fig, path)
