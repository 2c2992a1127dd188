"""Figures of a parameter sweep: outputs against an axis (``sweep.png``) and a map of
the points coloured by an output (``map.png``).

A sweep's rows are ``(axis values, hash, row)`` with ``row`` the point's outputs and
its ``status`` (``ok`` or ``failed``).  What is particular to the quantities (their
axis labels, reference lines such as a measured speed, the colours of categories
such as an avalanche's fates, why an output has no value) is passed in by the
caller (:mod:`pft_fem.app.sweep`): nothing here knows a case kind.
"""

from __future__ import annotations

import math
import textwrap

import numpy as np

from .common import caption, new_figure, save

__all__ = ["plot_sweep", "plot_map", "merged_curves"]


def _plain(key: str) -> str:
    return key.replace("_", " ")


def _no_reason(rows, output) -> str:
    return "no value at any point"


def _degrees_on_top(a, px):
    """A second horizontal axis in degrees over a slope axis (the paper's figures are
    in degrees)."""
    if px.endswith((".slope", ".slopes")):
        top = a.secondary_xaxis("top", functions=(
            lambda t: np.degrees(np.arctan(t)), lambda d: np.tan(np.radians(d))))
        top.set_xlabel("chute angle (degrees)")


def _value_text(k, v, label):
    return f"{label(k.split('.')[-1])} = {v:g}" if isinstance(v, float) else \
        f"{label(k.split('.')[-1])} = {v}"


def merged_curves(groups, others, label=_plain):
    """``[(labels, x, y, key)]`` of the groups' curves; curves that are the same (e.g. a
    quantity that does not depend on the grouping parameter) are one, with every label."""
    out = []
    for key, pts in groups.items():
        pts = sorted(pts, key=lambda t: t[0])
        xs = [p[0] for p in pts]
        ys = np.array([p[1] for p in pts], float)
        lab = ", ".join(_value_text(k, v, label) for k, v in zip(others, key, strict=True))
        for labs, x0, y0, _ in out:
            if x0 == xs and y0.shape == ys.shape and np.allclose(y0, ys, rtol=1e-9,
                                                                   equal_nan=True):
                labs.append(lab)
                break
        else:
            out.append(([lab], xs, ys, key))
    return out


def _x_of(vals, r, px):
    """The horizontal value of a point: its axis ``px``, or its output ``px`` (None if
    the point has no finite value of it: it is not placed)."""
    if px in vals:
        return vals[px]
    v = r.get(px)
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return float(v) if ok else None


def _panel(a, px, o, rows, others, label, lines, why):
    """One output ``o`` against ``px`` (an axis or an output): a curve per value of the
    ``others`` axes, the reference lines of ``o``, and a note where no point has a
    value."""
    groups, members = {}, {}
    for row in rows:
        vals, _, r = row
        x = _x_of(vals, r, px)
        if x is None:
            continue
        key = tuple(vals[k] for k in others)
        groups.setdefault(key, []).append((x, r.get(o, math.nan)))
        members.setdefault(key, []).append(row)
    for labs, xs, ys, key in merged_curves(groups, others, label):
        lab = "; ".join(labs) + (" (identical)" if len(labs) > 1 else "")
        if labs[0] and not np.any(np.isfinite(ys)):
            lab += ": " + why(members[key], o)
        a.plot(xs, ys, "o-", label=lab if labs[0] else None)
    for value, text in lines.get(o.rpartition(".")[2], ()):
        a.axhline(value, color="k", ls="--", lw=1, label=text)
    y = np.array([r.get(o, math.nan) for _, _, r in rows], float)
    if not np.any(np.isfinite(y)):
        xs = [x for x in (_x_of(vals, r, px) for vals, _, r in rows) if x is not None]
        if xs and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs):
            pad = 0.05 * (max(xs) - min(xs)) or 0.05 * abs(xs[0]) or 1.0
            a.set_xlim(min(xs) - pad, max(xs) + pad)  # (names on the axis: categories)
        a.text(0.5, 0.5, "\n".join(textwrap.wrap(why(rows, o), 40)),
               transform=a.transAxes, ha="center", va="center", fontsize=8, color="0.35")
    a.set_xlabel(label(px))
    a.set_ylabel(label(o))
    a.grid(alpha=0.3)
    _degrees_on_top(a, px)
    if a.get_legend_handles_labels()[0]:
        a.legend(fontsize=7)


def plot_sweep(path, px, outputs, rows, others, title="", *, label=_plain, lines=None,
               why_undefined=_no_reason):
    """``sweep.png``: each numeric output of ``outputs`` against ``px`` (an axis, or an
    output of the points such as the mass they start with), a curve
    per value of the ``others`` axes (curves that coincide drawn once, with every
    label).  ``label(key)`` is the axis label of an axis or output; ``lines`` maps an
    output's name (the part after the last dot) to ``[(value, legend text)]`` drawn as
    dashed horizontal lines; ``why_undefined(rows, output)`` says why an output has no
    value.  ``None`` (nothing drawn) when no output is a number."""
    numeric = [o for o in outputs if any(isinstance(r.get(o), float) for _, _, r in rows)]
    if not numeric:
        return None
    ncols = min(len(numeric), 2)
    nrows = -(-len(numeric) // ncols)
    fig, ax = new_figure(ncols, nrows, size=(4.8, 3.5))
    for a in ax.ravel()[len(numeric):]:
        a.set_visible(False)
    for a, o in zip(ax.ravel(), numeric, strict=False):
        _panel(a, px, o, rows, others, label, lines or {}, why_undefined)
    caption(fig, title or "sweep")
    return save(fig, path)


def _category(r, of):
    if r.get("status") != "ok":
        return "failed"
    v = r.get(of)
    return v if isinstance(v, str) else None


def _map_panel(a, pts, px, py, of, numeric, colour, norm):
    """The squares of one panel of the map; the scatter of the numbers (or None)."""
    xs = [float(v[px]) for v, _ in pts]
    ys = [float(v[py]) for v, _ in pts]
    if not numeric:
        a.scatter(xs, ys, c=[colour.get(_category(r, of), "#cccccc") for _, r in pts],
                  s=160, marker="s", edgecolors="k", linewidths=0.4)
        return None
    good = [i for i, (_, r) in enumerate(pts) if r.get("status") == "ok"]
    sc = a.scatter([xs[i] for i in good], [ys[i] for i in good],
                   c=[pts[i][1].get(of, math.nan) for i in good], cmap="viridis",
                   norm=norm, s=160, marker="s", edgecolors="k", linewidths=0.4)
    bad = [i for i in range(len(pts)) if i not in good]
    a.scatter([xs[i] for i in bad], [ys[i] for i in bad], c="white", s=160,
              marker="s", edgecolors="k", linewidths=0.4)
    return sc


def _map_legend(fig, ax, sc, numeric, cats, colour, label, of):
    from matplotlib.patches import Patch

    if numeric:
        fig.colorbar(sc, ax=ax.ravel().tolist(), label=label(of))
        if cats:
            fig.legend(handles=[Patch(facecolor="white", edgecolor="k", label="failed")],
                       loc="outside lower center", fontsize=8)
    else:
        fig.legend(handles=[Patch(facecolor=colour[c], edgecolor="k", label=c) for c in cats],
                   loc="outside lower center", ncols=min(len(cats), 5), fontsize=8,
                   title=label(of))


#: colours of categories not in the caller's ``colours``, in turn
PALETTE = ("#9e9ac8", "#fdd0a2", "#c7e9c0", "#fa9fb5", "#bcbddc")


def plot_map(path, axes, px, py, of, rows, title="", *, label=_plain, colours=None):
    """``map.png``: every point at (``px``, ``py``) coloured by its output ``of`` (a
    category, e.g. the fate of an avalanche, coloured by ``colours[category]`` or the
    next colour of :data:`PALETTE`; or a number, on a colour bar), one panel per value
    of the other axes; a failed point is the category ``failed``.  ``None`` (nothing
    drawn) when no point has the output."""
    from matplotlib.colors import Normalize

    others = [a for a in axes if a not in (px, py)
              and len({vals[a] for vals, _, _ in rows}) > 1]  # one panel per value
    groups = {}
    for vals, _, r in rows:
        groups.setdefault(tuple(vals[a] for a in others), []).append((vals, r))
    ok = [r for _, _, r in rows if r.get("status") == "ok"]
    numeric = not any(isinstance(r.get(of), str) for r in ok)
    if not any(isinstance(r.get(of), (str, float)) for r in ok):
        return None  # no point has this output: the caller says so
    cats = [c for c in dict.fromkeys(_category(r, of) for _, _, r in rows) if c is not None]
    if numeric:
        cats = ["failed"] if "failed" in cats else []
    palette = iter(PALETTE)
    colours = colours or {}
    colour = {c: colours.get(c) or next(palette, "#cccccc") for c in cats}
    ncols = min(len(groups), 3)
    fig, ax = new_figure(ncols, -(-len(groups) // ncols), size=(4.6, 3.8))
    for a in ax.ravel()[len(groups):]:
        a.set_visible(False)
    vals_all = np.array([r.get(of, math.nan) if isinstance(r.get(of), float) else math.nan
                         for _, _, r in rows], float)
    finite = vals_all[np.isfinite(vals_all)]
    norm = Normalize(*(finite.min(), finite.max()) if finite.size else (0, 1))
    sc = None
    for a, (key, pts) in zip(ax.ravel(), groups.items(), strict=False):
        sc = _map_panel(a, pts, px, py, of, numeric, colour, norm)
        a.set_xlabel(label(px))
        a.set_ylabel(label(py))
        a.set_title(", ".join(f"{label(k.split('.')[-1])} = {v:g}" if isinstance(v, float)
                              else f"{k} = {v}" for k, v in zip(others, key, strict=True))
                    or label(of), fontsize=9)
        a.grid(alpha=0.3)
        _degrees_on_top(a, px)
    _map_legend(fig, ax, sc, numeric, cats, colour, label, of)
    caption(fig, title or "sweep")
    return save(fig, path)
