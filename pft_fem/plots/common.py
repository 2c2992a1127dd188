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
    a.set_xlim(0, 1.02)
    b.plot(profile.velocity, profile.z, "C1-")
    b.axhline(profile.static_layer, color="k", ls=":", lw=1,
              label=fr"$z_{{stat}}$ = {profile.static_layer:.3g}")
    b.set_xlabel(r"velocity $v/\sqrt{gd}$")
    a.set_ylabel("height z / d")
    b.legend(loc="lower right")
    for x in (a, b):
        x.set_ylim(0, profile.h)
        x.grid(alpha=0.3)
    a.set_title(r"order parameter $\rho(z)$", fontsize=10)
    b.set_title(r"velocity $v(z)$", fontsize=10)
    fig.suptitle(fr"steady profile at $\varphi$ = {profile.angle:.2f}°, h = {profile.h:.4g}"
                 + (f"\n{title}" if title else ""), fontsize=10)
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
    a.set_xlabel(r"chute angle $\varphi$ (degrees)")
    a.set_ylabel("thickness h / d")
    a.legend()
    a.grid(alpha=0.3)
    a.set_title(r"stability diagram: $h_{stop}$ and $h_{start}$ vs angle")
    caption(fig, title)
    return save(fig, path)


def _colors(n):
    """n colours along viridis (distinct for up to ~20 curves)."""
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(x) for x in np.linspace(0.0, 0.9, max(n, 1))]


STYLES = ["-", ":", "-.", (0, (6, 2, 1, 2))]  # one per variant ("--" is the paper's line)


def caption(fig, name):
    """The case's name, small, above the axes' own title (which says what is plotted)."""
    if name:
        fig.suptitle(name, fontsize=9, color="0.3")


def _angle_map(tables):
    """A colour per chute angle (viridis over the angles of all tables)."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    angles = np.concatenate([np.unique(t["angle_deg"]) for _, t in tables])
    lo, hi = float(np.min(angles)), float(np.max(angles))
    norm = Normalize(lo, hi if hi > lo else lo + 1.0)
    cmap = colormaps["viridis"]
    return (lambda a: cmap(0.9 * norm(a))), norm, cmap, lo == hi


def _family(fig, ax, tables, ykey):
    """Curves of ``ykey`` vs h/h_stop: a colour per angle (a colour bar), a line style
    per table (a compact legend of the variants)."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import ListedColormap

    color, norm, cmap, single = _angle_map(tables)
    drawn = []  # [(labels, table)]: a table whose curves equal a drawn one is not drawn
    for label, table in tables:
        same = next((labs for labs, t in drawn if _same_curves(t, table, ykey)), None)
        if same is not None:
            same.append(label)
            continue
        k = len(drawn)
        drawn.append(([label], table))
        for s in np.unique(table["slope"]):
            m = table.for_slope(s)
            ax.plot(table["h_over_h_stop"][m], table[ykey][m], linestyle=STYLES[k % 4],
                    color=color(table["angle_deg"][m][0]), lw=1.3)
    if len(tables) > 1:
        for k, (labels, _) in enumerate(drawn):
            text = ", ".join(labels) + (" (identical)" if len(labels) > 1 else "")
            ax.plot([], [], linestyle=STYLES[k % 4], color="k", label=text)
    ax.set_xlabel(r"depth $h/h_{stop}$")
    ax.grid(alpha=0.3)
    if single:
        a0 = float(tables[0][1]["angle_deg"][0])
        ax.plot([], [], " ", label=fr"$\varphi$ = {a0:.1f}°")
        return
    sm = ScalarMappable(norm=norm, cmap=ListedColormap(cmap(np.linspace(0, 0.9, 256))))
    fig.colorbar(sm, ax=ax, label=r"chute angle $\varphi$ (degrees)", pad=0.02)


def _same_curves(a, b, key) -> bool:
    """Two tables with the same slopes and depths and the same ``key`` values."""
    return (len(a) == len(b) and np.allclose(a["slope"], b["slope"])
            and np.allclose(a["h_over_h_stop"], b["h_over_h_stop"])
            and np.allclose(a[key], b[key], rtol=1e-9, atol=1e-12))


def plot_flow_rule(tables, path, reference=0.8, title=""):
    """Fig. 7: Fr vs h/h_stop for every slope, and the paper's dashed line
    Fr = a (h/h_stop - 1)."""
    fig, ax = new_figure(size=(6.5, 4.8))
    a = ax[0, 0]
    _family(fig, a, tables, "froude")
    x = np.linspace(1, max(float(np.max(t["h_over_h_stop"])) for _, t in tables), 50)
    if reference:
        a.plot(x, reference * (x - 1), "k--", lw=1.8,
               label=fr"paper's line Fr = {reference:g} $(h/h_{{stop}} - 1)$")
    a.set_ylabel(r"Froude number Fr = $U_f/\sqrt{g h \cos\varphi}$")
    a.legend(fontsize=8, loc="upper left")
    a.set_title(r"flow rule: Fr vs $h/h_{stop}$")
    caption(fig, title)
    return save(fig, path)


def plot_ratio(tables, path, title=""):
    """Fig. 9: r = U_f/V_s vs h/h_stop."""
    fig, ax = new_figure(size=(6.2, 4.5))
    a = ax[0, 0]
    _family(fig, a, tables, "velocity_ratio")
    a.set_ylabel(r"velocity ratio $r = U_f/V_s$")
    if a.get_legend_handles_labels()[0]:
        a.legend(fontsize=8, loc="best")
    a.set_title(r"velocity ratio: $r$ vs $h/h_{stop}$")
    caption(fig, title)
    return save(fig, path)


def _layer_band(table):
    """Per slope: h_stop and the min, max and median of z_stat over the depths."""
    rows = []
    for s in np.unique(table["slope"]):
        m = table.for_slope(s)
        z = table["static_layer"][m]
        rows.append((table["h_stop"][m][0], np.min(z), np.max(z), np.median(z)))
    return tuple(map(np.asarray, zip(*rows, strict=True)))


def plot_static_layer(tables, path, title=""):
    """Fig. 8 inset: z_stat vs h_stop (range over the depths of each slope) and
    the experimental fit z_stat = -1.1 + 0.7 h_stop.  Variants whose curves are the
    same (z_stat does not depend on mu0) are drawn once, with all their names."""
    fig, ax = new_figure(size=(5.8, 4.3))
    a = ax[0, 0]
    groups = []  # [(labels, band)]
    for label, table in tables:
        band = _layer_band(table)
        for labels, other in groups:
            if all(x.shape == y.shape and np.allclose(x, y, rtol=1e-9, atol=1e-12)
                   for x, y in zip(band, other, strict=True)):
                labels.append(label)
                break
        else:
            groups.append(([label], band))
    hmax = 0.0
    for k, (labels, (hs, lo, hi, mid)) in enumerate(groups):
        same = " (identical)" if len(labels) > 1 else ""
        a.fill_between(hs, lo, hi, color=f"C{k}", alpha=0.25)
        a.plot(hs, mid, linestyle=STYLES[k % 4], color=f"C{k}", marker="o", ms=3,
               label=f"PFT, {', '.join(labels)}{same}: median over depths")
        hmax = max(hmax, float(np.max(hs)))
    a.fill_between([], [], [], color="0.6", alpha=0.4, label="range over the depths")
    x = np.linspace(0, hmax * 1.05, 20)
    a.plot(x, -1.1 + 0.7 * x, "k--", lw=1.5, label=r"experiment's fit $-1.1 + 0.7\,h_{stop}$")
    a.set_xlabel(r"$h_{stop}/d$")
    a.set_ylabel(r"static layer $z_{stat}/d$")
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="upper left")
    a.set_title(r"static layer $z_{stat}$ vs $h_{stop}$")
    caption(fig, title)
    return save(fig, path)


def plot_velocity_profiles(sets, path, title="", h_stop=None):
    """Fig. 8: v(z) for several depths at one slope; ``sets`` is a list of
    ``(label, profiles)`` drawn with one line style each; z_stat marked."""
    fig, ax = new_figure(size=(5.8, 4.6))
    a = ax[0, 0]
    angle = None
    for k, (label, profiles) in enumerate(sets):
        for i, p in enumerate(profiles):
            c = f"C{i % 10}"
            lab = f"h = {p.h:.3g}" + (f" ({p.h / h_stop:.3g} $h_{{stop}}$)" if h_stop else "")
            a.plot(p.velocity, p.z, linestyle=STYLES[k % 4], color=c,
                   label=lab if k == 0 else None)
            a.plot([0.1 * p.surface_velocity], [p.static_layer], "o", color=c, ms=4, mfc="none")
            angle = p.angle
        if len(sets) > 1:
            a.plot([], [], linestyle=STYLES[k % 4], color="k", label=label)
    a.plot([], [], "o", color="k", mfc="none", ms=4, label=r"$z_{stat}$ ($v = 0.1\,V_s$)")
    a.set_xlabel(r"velocity $v_x/\sqrt{gd}$")
    a.set_ylabel("height z / d")
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="lower right")
    if angle is not None:
        a.set_title(fr"velocity profiles at $\varphi$ = {angle:.2f}° "
                    fr"($\delta$ = {np.tan(np.radians(angle)):.3g})")
    caption(fig, title)
    return save(fig, path)
