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
    """Fig. 6 with the depths below which uniform flow is unstable (one curve per
    material variant, the unstable band between h_stop and it shaded)."""
    fig, ax = new_figure(size=(5.6, 4.2))
    a = ax[0, 0]
    a.semilogy(angles, h_stop, "k-", label=r"$h_{stop}$ (Eq. 24)")
    a.semilogy(angles, h_start, "k--", label=r"$h_{start}$ (Eq. 22)")
    for j, (label, hc) in enumerate(curves):
        hc = np.asarray(hc, float)
        ok = np.isfinite(hc)
        a.semilogy(np.asarray(angles)[ok], hc[ok], "-", color=f"C{j}", lw=1.2,
                   label=f"neutral curve, {label}")
        a.fill_between(np.asarray(angles)[ok], np.asarray(h_stop)[ok], hc[ok], color=f"C{j}",
                       alpha=0.25)
    a.set_xlabel(r"angle $\varphi$ (degrees)")
    a.set_ylabel("depth h (grains)")
    a.grid(alpha=0.3, which="both")
    a.legend(fontsize=7)
    a.set_title(title or "uniform flow: unstable between h_stop and the neutral curve")
    return save(fig, path)
