"""Figures of the dispersion analysis: growth rate and phase speed against k; the
stability diagram with the unstable band of uniform flow."""

from __future__ import annotations

import numpy as np

from .common import new_figure, save

__all__ = ["plot_dispersion", "plot_neutral_curve"]


def plot_dispersion(d, path, title=""):
    fig, ax = new_figure(2, 1, size=(5.2, 3.6))
    a, b = ax[0, 0], ax[0, 1]
    a.semilogx(d.k, d.growth_rate, "C3-", label="leading mode")
    a.semilogx(d.k, d.long_wave_growth, "k--", lw=1, label="long-wave (thickness) mode")
    a.axhline(0.0, color="0.5", lw=0.8)
    # symmetric log scale: small growth rates stay visible beside the strong damping
    lin = max(float(np.max(np.abs(d.growth_rate[d.growth_rate > 0]), initial=0.0)) / 3, 1e-7)
    a.set_yscale("symlog", linthresh=lin)
    a.set_xlabel(r"wavenumber $k$ (1/d)")
    a.set_ylabel(r"growth rate Re $\sigma$ ($\sqrt{g/d}$)")
    a.legend(fontsize=8)
    a.grid(alpha=0.3)
    b.semilogx(d.k, d.phase_speed, "C3-", label="leading mode")
    b.semilogx(d.k, d.long_wave_speed, "k--", lw=1, label="long-wave mode")
    b.set_xlabel(r"wavenumber $k$ (1/d)")
    b.set_ylabel(r"phase speed $-\mathrm{Im}\,\sigma/k$ ($\sqrt{gd}$)")
    b.grid(alpha=0.3)
    p = d.profile
    fig.suptitle(title or f"dispersion of uniform flow: h = {p.h:.4g} d, slope {p.slope:.4g}")
    return save(fig, path)


def plot_neutral_curve(angles, h_stop, h_start, curves, path, title=""):
    """Fig. 6 with the neutral curves of uniform flow: ``curves`` is a list of
    ``(label, [NeutralPoint, ...])``.  Left: depth against angle (h_stop, h_start and
    the neutral depths; the unstable band between h_stop and a neutral curve is
    shaded, though thin); middle: the band's width h_c/h_stop - 1; right: the Froude
    number at the neutral depth, with depth-averaged mu(I)'s roll-wave threshold 2/3."""
    from ..params import angle_from_slope

    fig, ax = new_figure(3, 1, size=(5.0, 4.0))
    a, b, c = ax[0, 0], ax[0, 1], ax[0, 2]
    a.plot(angles, h_stop, "k-", label=r"$h_{stop}$ (Eq. 24)")
    a.plot(angles, h_start, "k--", label=r"$h_{start}$ (Eq. 22)")
    for j, (label, pts) in enumerate(curves):
        ang = np.array([angle_from_slope(p.slope) for p in pts])
        hc = np.array([p.h_neutral for p in pts], float)
        hs = np.array([p.h_stop for p in pts], float)
        fr = np.array([p.froude for p in pts], float)
        ok = np.isfinite(hc)
        a.plot(ang[ok], hc[ok], ".-", color=f"C{j}", lw=1, label=f"neutral, {label}")
        a.fill_between(ang[ok], hs[ok], hc[ok], color=f"C{j}", alpha=0.3)
        b.semilogy(ang[ok], hc[ok] / hs[ok] - 1, ".-", color=f"C{j}", label=label)
        c.semilogy(ang[ok], fr[ok], ".-", color=f"C{j}", label=label)
    c.axhline(2 / 3, color="0.4", ls=":", label=r"Fr$_c$ = 2/3 (depth-averaged $\mu(I)$)")
    finite = np.asarray(h_start)[np.isfinite(h_start)]
    if finite.size:
        a.set_ylim(0, min(float(np.max(finite)) * 1.05, 40))
    a.set_ylabel("depth h (grains)")
    b.set_ylabel(r"$h_c/h_{stop} - 1$ (unstable below)")
    c.set_ylabel(r"Fr at the neutral depth")
    for x in (a, b, c):
        x.set_xlabel(r"angle $\varphi$ (degrees)")
        x.grid(alpha=0.3, which="both")
        x.legend(fontsize=7)
    fig.suptitle(title or "uniform flow: unstable between h_stop and the neutral curve")
    return save(fig, path)
