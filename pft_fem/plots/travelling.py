"""Figures of travelling waves: the wave (Fig. 10b style), its spectrum, its family."""

from __future__ import annotations

import numpy as np

from ..avalanche.diagnostics import column_profiles_of
from ..avalanche.frame import front_position
from .avalanche import _draw_wave
from .common import new_figure, save

__all__ = ["plot_travelling_wave", "plot_spectrum", "plot_family"]


def plot_travelling_wave(wave, path, title=""):
    """h, z_stat and the surface velocity of the wave against xi - xi_front."""
    p = wave.problem
    cols = column_profiles_of(p, wave.state())
    xf = front_position(p.ref.x_col, wave.h, wave.h_bed, 0.1)
    x = p.ref.x_col - xf
    fig, ax = new_figure(size=(8, 4.2))
    a = ax[0, 0]
    b = _draw_wave(a, x, cols["h"], cols["static_layer"], cols["surface_velocity"],
                   wave.h_stop, 1.08 * float(np.max(wave.h)))
    a.axhline(wave.h_bed, color="0.3", lw=0.8, ls="--", label=r"$h_{bed}$")
    a.set_xlabel(r"$\xi - \xi_{front}$ (grains)")
    a.set_ylabel("h, z (grains)")
    b.set_ylabel(r"surface velocity $v/\sqrt{gd}$", color="C3")
    h1, l1 = a.get_legend_handles_labels()
    h2, l2 = b.get_legend_handles_labels()
    a.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    a.set_title(title or f"travelling wave: speed {wave.speed:.4g} " + r"$\sqrt{gd}$" +
                f", bed {wave.h_bed / wave.h_stop:.4f} " + r"$h_{stop}$")
    return save(fig, path)


def plot_spectrum(sp, path, title=""):
    """Leading eigenvalues in the complex plane (the translation mode marked)."""
    fig, ax = new_figure(size=(5, 4))
    a = ax[0, 0]
    lam = sp.eigenvalues
    o = sp.others
    a.plot(lam[o].real, lam[o].imag, "o", color="C0", label="eigenvalues")
    if sp.translation is not None:
        t = lam[sp.translation]
        a.plot([t.real], [t.imag], "x", color="C3", ms=9, label="translation mode")
    a.axvline(0.0, color="0.5", lw=0.8)
    a.set_xlabel(r"growth rate Re $\sigma$ (1/time, time in $\sqrt{d/g}$)")
    a.set_ylabel(r"Im $\sigma$")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(title or ("stable" if sp.stable else
                          f"unstable: growth rate {sp.growth_rate:.3g}"))
    return save(fig, path)


LABELS = {"slope": r"chute slope $\tan\varphi$", "excess_mass": r"excess mass (grains$^2$)",
          "h_bed": "bed thickness (grains)", "mu0": r"fluid friction $\mu_0$"}


def flag_value(v):
    """True / False of a boolean column (also numpy's and the strings a CSV holds);
    None for anything else (NaN, "not computed", missing)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    return {"True": True, "False": False}.get(v) if isinstance(v, str) else None


def plot_family(rows, name, path, title="", marks=()):
    """Speed, bed thickness, height and widths along a family (the bed's panel marks
    whether each wave's mass grows on its bed, ``mass_mode_stable``); ``marks``: points with
    error bars ``(measure, x, value, sigma, label)`` drawn in that measure's panel
    (``width_no_tail`` in the width panel), e.g. measured targets."""
    x = np.array([r[name] for r in rows], float)
    panels = [("speed", r"speed ($\sqrt{gd}$)"), ("h_bed_over_h_stop", r"$h_{bed}/h_{stop}$"),
              ("h_max", r"$h_{max}$ (grains)"), ("width", "width (grains)")]
    fig, ax = new_figure(2, 2, size=(4.6, 3.4))
    stable = np.array([flag_value(r.get("stable")) is True for r in rows])
    unstable = np.array([flag_value(r.get("stable")) is False for r in rows])
    for a, (k, lab) in zip(ax.ravel(), panels, strict=True):
        y = np.array([r[k] for r in rows], float)
        a.plot(x, y, ".-", color="0.5", lw=1, ms=3,
               label="wave (spectrum not computed)" if not (stable | unstable).all() else None)
        if stable.any():
            a.plot(x[stable], y[stable], "o", color="C2", ms=4, label="stable (spectrum)")
        if unstable.any():
            a.plot(x[unstable], y[unstable], "o", mfc="none", color="C3", ms=4,
                   label="unstable (spectrum)")
        if k == "width":
            a.plot(x, [r["width_no_tail"] for r in rows], "--", color="C1", lw=1,
                   label="without the thin tail")
        for m, xm, ym, sm, mark in marks:
            if m == k or (k == "width" and m == "width_no_tail"):
                a.errorbar([xm], [ym], yerr=[sm], fmt="s", color="k", ms=4, capsize=3,
                           label=mark)
        if k == "h_bed_over_h_stop":  # (rows without the mass mode, e.g. from an older
            flag = [flag_value(r.get("mass_mode_stable")) for r in rows]  # release: unmarked)
            grows = np.array([f is False for f in flag])
            returns = np.array([f is True for f in flag])
            for sel, mk, col, what in ((grows, "^", "C1", "mass grows on its bed"),
                                       (returns, "v", "C0", "mass returns")):
                if sel.any():
                    a.plot(x[sel], y[sel], mk, color=col, ms=3, label=what)
            a.legend(fontsize=6)
        if k == "width":
            a.legend(fontsize=7)
        a.set_xlabel(LABELS.get(name, name.replace("_", " ")))
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        if name == "slope":
            top = a.secondary_xaxis("top", functions=(
                lambda t: np.degrees(np.arctan(t)), lambda d: np.tan(np.radians(d))))
            top.set_xlabel("chute angle (degrees)")
    ax[0, 0].legend(fontsize=7)
    fig.suptitle(title or f"family of travelling waves in {name.replace('_', ' ')}")
    return save(fig, path)


def plot_transverse(ts, path, bending_coefficient=None, mass_mode_rate=None, title=""):
    r"""Transverse stability: :math:`\mathrm{Re}\,\sigma(k)` of the eigenvalues found at each
    wavenumber (dots), the leading one (line) and the bending branch (the translation mode
    at k = 0); the long-wave law :math:`-D_b k^2` (dashed) and the 2-D mass mode's rate at
    k = 0 (its quasi-static rate, marked) where given."""
    fig, ax = new_figure(size=(6.0, 4.2))
    a = ax[0, 0]
    k = ts.k
    for i, lam in enumerate(ts.eigenvalues):
        a.plot(np.full(len(lam), k[i]), lam.real, ".", color="0.75", ms=3,
               label="eigenvalues found" if i == 0 else None)
    a.plot(k, ts.growth_rate, "-", color="C0", lw=1.5, label="leading mode")
    a.plot(k, ts.bending_rate, "--", color="C1", lw=1.2, label="bending branch")
    if bending_coefficient is not None and np.isfinite(bending_coefficient):
        kk = np.linspace(0.0, float(k[-1]), 100)
        ok = -bending_coefficient * kk**2 >= 1.5 * np.nanmin(ts.bending_rate)
        a.plot(kk[ok], -bending_coefficient * kk[ok] ** 2, ":", color="C3", lw=1.2,
               label=rf"$-D_b k^2$ (first order), $D_b$ = {bending_coefficient:.3g}")
    if mass_mode_rate is not None and np.isfinite(mass_mode_rate):
        a.plot([0.0], [mass_mode_rate], "s", color="C2", ms=6,
               label=f"2-D mass mode, quasi-static rate {mass_mode_rate:+.3g}")
    a.plot([0.0], [ts.growth_rate[0]], "o", color="C0", ms=6,
           label=f"2-D leading eigenvalue {ts.growth_rate[0]:+.3g}")
    a.axhline(0.0, color="0.4", lw=0.8)
    lo = min(np.nanmin(ts.growth_rate), np.nanmin(ts.bending_rate))
    hi = max(np.nanmax(ts.growth_rate), 0.0)
    pad = 0.08 * (hi - lo or 1.0)
    a.set_ylim(lo - pad, hi + pad)
    a.set_xlabel(r"transverse wavenumber $k$ (1/grain)")
    a.set_ylabel(r"growth rate Re $\sigma$ (1/time, time in $\sqrt{d/g}$)")
    a.grid(alpha=0.3)
    a.legend(fontsize=7, loc="lower left")
    a.set_title(title or "transverse stability of the travelling wave", fontsize=10)
    return save(fig, path)


def plot_transverse_family(rows, name, path, title=""):
    """The transverse stability along a family: the bending coefficient D_b (a bent
    front straightens where it is positive), the leading growth rate at k = 0 and the
    largest over k, and the unstable band's cut-off wavenumber."""
    rows = [r for r in rows if np.isfinite(float(r.get("bending_fit", np.nan)))]
    fig, ax = new_figure(3, size=(4.2, 3.6))
    a, b, c = ax[0]
    x = np.array([float(r[name]) for r in rows])
    if name == "slope":
        x, xlabel = np.degrees(np.arctan(x)), "angle (deg)"
    else:
        xlabel = LABELS.get(name, name)
    col = lambda k: np.array([float(r[k]) for r in rows])  # noqa: E731
    k1 = col("bending_fit_k")
    a.plot(x, col("bending_coefficient"), "o-", color="C1",
           label="$D_b$ (first order, where it holds)")
    a.plot(x, col("bending_fit"), "x--", color="0.5", ms=5, lw=0.8,
           label=rf"$-\sigma_b/k^2$ of the branch at k = {k1[0]:.3g}" if len(k1) else None)
    a.legend(fontsize=7)
    a.set_yscale("symlog", linthresh=1e-2)
    a.axhline(0.0, color="0.4", lw=0.8)
    a.set_ylabel(r"bending coefficient (grains$^2$/time)")
    b.plot(x, col("transverse_growth_rate_2d"), "s-", color="C2", label="k = 0 (2-D)")
    b.plot(x, col("transverse_max_growth_rate"), "o--", color="C0", ms=4,
           label="largest over k")
    b.axhline(0.0, color="0.4", lw=0.8)
    b.set_ylabel(r"growth rate (1/time)")
    b.legend(fontsize=7)
    c.plot(x, col("transverse_cutoff_k"), "o-", color="C3", label="cut-off k")
    c.plot(x, col("transverse_most_unstable_k"), "x", color="C0", label="most unstable k")
    c.set_ylabel("wavenumber (1/grain)")
    c.legend(fontsize=7)
    for p in (a, b, c):
        p.set_xlabel(xlabel)
        p.grid(alpha=0.3)
    a.set_title(title or "transverse stability along the family", fontsize=9)
    return save(fig, path)
