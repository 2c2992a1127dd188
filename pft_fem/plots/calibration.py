"""Figures of a calibration: each data set against the fitted and the starting model."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..params import angle_from_slope, slope_from_angle
from ..steady.thresholds import first_integral, h_start
from .common import new_figure, save

__all__ = ["plot_fits", "plot_pareto", "FIGURES"]


def _stability(res, d, path):
    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    ang = d.angle_deg
    for name, mk in (("h_stop", "s"), ("h_start", "o")):
        y = d.columns[name]
        ok = np.isfinite(y)
        if np.any(ok):
            err = d.columns.get(f"sigma_{name}")
            a.errorbar(ang[ok], y[ok], yerr=None if err is None else err[ok], fmt="k" + mk, ms=4,
                       capsize=2, label=f"{name} data")
    grid = np.linspace(max(angle_from_slope(np.min(d.slope)) - 1.0, 1.0),
                       angle_from_slope(np.max(d.slope)) + 1.0, 200)
    s = slope_from_angle(grid)
    for m, style, lab in ((res.material, "-", "fit"), (res.start, ":", "start")):
        sc = getattr(res, "scales" if lab == "fit" else "start_scales", None)
        hs = np.array([first_integral(x, m, sc).fold()[0] for x in s])
        a.plot(grid, hs, "C0" + style, label=f"h_stop, {lab}")
        a.plot(grid, np.atleast_1d(h_start(s, m, sc)), "C3" + style, label=f"h_start, {lab}")
    finite = np.concatenate([v[np.isfinite(v)] for v in (d.columns["h_stop"],
                                                         d.columns["h_start"])])
    a.set_ylim(0, 1.4 * float(np.max(finite)))
    a.set_xlabel(r"chute angle $\varphi$ (degrees)")
    a.set_ylabel("thickness h / d")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(f"calibration: stability data ({Path(d.source).name}), fit and start",
                fontsize=10)
    return save(fig, path)


def _curves(res, d, path, key, ylabel):
    from ..steady.chute import flow_rule

    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    slopes = np.unique(d.slope)
    ratios = d.columns.get("h_over_h_stop", np.full(len(d), 1.5))
    for i, s in enumerate(slopes):
        sel = d.slope == s
        c = f"C{i % 10}"
        y = d.columns[key][sel]
        err = d.columns.get("sigma")
        a.errorbar(ratios[sel], y, yerr=None if err is None else err[sel], fmt="o", color=c,
                   ms=4, capsize=2, label=f"{angle_from_slope(s):.1f} deg")
        lo, hi = 1.0 + 1e-3, max(float(np.max(ratios[sel])) * 1.05, 1.1)
        xs = np.linspace(lo, hi, 30)
        for m, sc, style in ((res.material, getattr(res, "scales", None), "-"),
                             (res.start, getattr(res, "start_scales", None), ":")):
            if first_integral(s, m, sc).flows:
                fr = flow_rule([s], xs, m, sc, keep_profiles=False,
                               fluid_law=getattr(res, "fluid_law", None))
                a.plot(fr["h_over_h_stop"], fr[key], style, color=c)
    a.plot([], [], "k-", label="fit")
    a.plot([], [], "k:", label="start")
    a.set_xlabel(r"depth $h/h_{stop}$")
    a.set_ylabel(ylabel)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(f"calibration: {d.kind.replace('_', ' ')} data ({Path(d.source).name}), "
                "fit and start", fontsize=10)
    return save(fig, path)


def plot_fits(res, out):
    """One figure per table of the fit, ``fit_<k>_<kind>.png`` (:data:`FIGURES`)."""
    out = Path(out)
    return [FIGURES[d.kind](res, d, out / f"fit_{k}_{d.kind}.png")
            for k, d in enumerate(res.datasets)]


def _wave_targets(res, d, path):
    """Each wave target of a table: measured (with its sigma) and the fitted model, as
    model / measured."""
    r = res.residuals[f"wave: {Path(d.source).name}"]
    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    labels, ratio, err, j = [], [], [], 0
    for t in d.targets:
        obs = d.columns[t]
        sig = d.columns.get(f"sigma_{t}", np.ones(len(d)))
        for i in np.nonzero(np.isfinite(obs))[0]:
            mod = obs[i] + r[j] * sig[i]
            labels.append(f"{t}\n{angle_from_slope(d.slope[i]):.1f} deg")
            ratio.append(mod / obs[i])
            err.append(sig[i] / obs[i])
            j += 1
    x = np.arange(len(labels))
    a.errorbar(x, np.ones(len(x)), yerr=err, fmt="ks", capsize=3, label="measured +/- sigma")
    a.plot(x, ratio, "C3o", label="fitted model")
    a.set_xticks(x, labels, fontsize=7)
    a.set_yscale("log")
    a.set_ylabel("value / measured")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title(f"calibration: wave targets ({Path(d.source).name})", fontsize=10)
    return save(fig, path)


def plot_pareto(res, rows, misfits, path):
    """The trade-off between the steady targets and the wave targets: the unweighted
    misfits (sums of squared residuals) of the fits with each wave weight."""
    fig, ax = new_figure(size=(6, 4.5))
    a = ax[0, 0]
    pts = sorted((s, w, wt) for wt, s, w, _ in rows)
    a.plot([p[0] for p in pts], [p[1] for p in pts], "C0o-", label="fits with wave weight w")
    for s, w, wt in pts:
        a.annotate(f"w = {wt:g}", (s, w), fontsize=7, xytext=(4, 4),
                   textcoords="offset points")
    s0, w0 = misfits(res)
    a.plot([s0], [w0], "C3*", ms=12, label="joint fit (w = 1)")
    a.set_xscale("symlog", linthresh=1e-2)
    a.set_yscale("symlog", linthresh=1e-2)
    a.set_xlabel("steady misfit (stability, flow rule, velocity ratio, static layer)")
    a.set_ylabel("wave misfit")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("trade-off between the steady and the wave targets", fontsize=10)
    return save(fig, path)


#: the figure of each kind of table: ``figure(result, table, path)``
FIGURES = {
    "stability": _stability,
    "flow_rule": lambda res, d, path: _curves(res, d, path, "froude",
                                              r"Fr = $U_f/\sqrt{gh\cos\varphi}$"),
    "velocity_ratio": lambda res, d, path: _curves(res, d, path, "velocity_ratio",
                                                   r"$r = U_f/V_s$"),
    "static_layer": lambda res, d, path: _curves(res, d, path, "static_layer",
                                                 r"$z_{stat}/d$"),
    "wave": _wave_targets,
}
