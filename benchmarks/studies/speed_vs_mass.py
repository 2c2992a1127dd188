"""Speed against mass: the raw series of the sweep, its speeds beside the travelling
waves and the tangency speed of the steady flux from a bed at h_stop (prints figures,
draws one PNG).

    python benchmarks/studies/speed_vs_mass.py --sweep OUT [--families DIR ...]
                                               [--png speed_vs_mass.png]

``--sweep``: the output folder of ``pft run cases/sweeps/speed_vs_mass.toml``;
``--families``: output folders of ``cases/paper/tw_mass_family_*.toml`` and
``tw_long_family_*.toml`` (each is matched to the sweep's angle and mu0 by its
``family.csv``).

For every point of the sweep it prints the fate, the front speed measured three ways
(the least-squares slope of the lab-frame front position over the last 200 time
units, over the 200 before, and the sweep's own quadratic fit at the end), the
excess mass at the start and the end and the most moving bodies seen; for every
angle and mu0, the tangency speed c* = min J_s(h) / (h - h_stop) of the steady flux
from a bed at h_stop (:func:`pft_fem.travelling.tangency.tangency`: the speed of a
long travelling wave on that bed, computed from the 1-D steady solver alone), and
the speeds and beds of the travelling waves of the families.

The PNG: top, the front speed of every point against time (the raw series, from the
lab-frame front positions of ``timeseries.csv``), one panel per angle and mu0;
bottom, the speed over the last 200 time units against the mass at the start (open
circles: bumps that decay; arrested ones left out), with the families' speeds against
their mass and c* as a dashed line.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np
import tomllib


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(v):
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _slope(t, x, a, b):
    sel = (t >= a) & (t <= b) & np.isfinite(x)
    return float(np.polyfit(t[sel], x[sel], 1)[0]) if np.count_nonzero(sel) >= 4 else math.nan


def _points(sweep: Path):
    """``[(slope, mu0, row, t, x_front, excess_mass)]`` of the sweep's points."""
    out = []
    for row in _rows(sweep / "sweep.csv"):
        folder = sweep / "points" / row["hash"]
        ts = folder / "timeseries.csv"
        if row["status"] != "ok" or not ts.exists():
            out.append((_num(row["avalanche.slope"]), _num(row["material.mu0"]), row,
                        None, None, None))
            continue
        s = _rows(ts)
        t = np.array([_num(r["t"]) for r in s])
        out.append((_num(row["avalanche.slope"]), _num(row["material.mu0"]), row, t,
                    np.array([_num(r["x_front"]) for r in s]),
                    np.array([_num(r["excess_mass"]) for r in s])))
    return out


def _family(folder: Path):
    """``(slope, mu0, masses, speeds, beds over h_stop)`` of a family's ``family.csv``."""
    f = _rows(folder / "family.csv")
    case = tomllib.loads((folder / "case.toml").read_text())
    mu0 = float(case.get("material", {}).get("mu0", 2.0))
    return (_num(f[0]["slope"]), mu0, np.array([_num(r["excess_mass"]) for r in f]),
            np.array([_num(r["speed"]) for r in f]),
            np.array([_num(r["h_bed_over_h_stop"]) for r in f]))


def _tangency_at_h_stop(slope, mu0):
    from pft_fem import Material
    from pft_fem.steady import h_stop
    from pft_fem.travelling.tangency import tangency

    m = Material(mu0=mu0)
    hs = float(h_stop(slope, m))
    return tangency(slope, hs, m)[0], hs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", type=Path, required=True)
    ap.add_argument("--families", type=Path, nargs="*", default=[])
    ap.add_argument("--png", type=Path, default=Path("speed_vs_mass.png"))
    a = ap.parse_args(argv)
    points = _points(a.sweep)
    groups = sorted({(s, m) for s, m, *_ in points}, key=lambda g: (-g[1], g[0]))
    fams = [_family(f) for f in a.families]
    star = {g: _tangency_at_h_stop(*g) for g in groups}

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, len(groups), figsize=(3.2 * len(groups), 6.4), squeeze=False)
    print("slope   mu0  fate               M(0)    M(end)  v(last 200) v(200 before)"
          "  v(sweep)  pieces_max")
    for j, g in enumerate(groups):
        cstar, hs = star[g]
        top, bottom = ax[0, j], ax[1, j]
        ends = []
        for s, m, row, t, xf, em in points:
            if (s, m) != g:
                continue
            m0 = _num(row["excess_mass_initial"])
            if t is None:
                print(f"{s:.6g} {m:4g}  failed: {row.get('error', '')[:80]}")
                continue
            te = float(t[-1])
            v1, v0 = _slope(t, xf, te - 200, te), _slope(t, xf, te - 400, te - 200)
            print(f"{s:.6g} {m:4g}  {row['fate']:<17} {m0:7.1f} {em[-1]:8.1f}  "
                  f"{v1:10.4f}  {v0:11.4f}  {_num(row['front_speed']):8.4f}  "
                  f"{row['pieces_max']}")
            ok = np.isfinite(xf)
            if np.count_nonzero(ok) > 2:
                top.plot(t[ok], np.gradient(xf[ok], t[ok]), lw=1, label=f"{m0:.0f}")
            if row["fate"] not in ("arrested", "failed"):
                ends.append((m0, v1, row["fate"] == "decays"))
        top.axhline(cstar, color="k", ls="--", lw=1)
        top.set_title(f"{math.degrees(math.atan(g[0])):.1f}°, µ0 = {g[1]:g}", fontsize=9)
        top.set_xlabel("t")
        top.set_ylabel("front speed")
        top.set_ylim(0, 1.6 * max(cstar, max((e[1] for e in ends), default=1.0)))
        top.legend(title="M(0)", fontsize=6, title_fontsize=6)
        if ends:
            e = np.array(sorted(ends), float)
            bottom.plot(e[:, 0], e[:, 1], "-", color="C0")
            live, dying = e[e[:, 2] == 0], e[e[:, 2] == 1]
            bottom.plot(live[:, 0], live[:, 1], "o", color="C0",
                        label="bumps (last 200 time units)")
            if len(dying):
                bottom.plot(dying[:, 0], dying[:, 1], "o", mfc="white", color="C0",
                            label="bumps that decay")
        for fs, fm, mass, speed, bed in fams:
            if abs(fs - g[0]) < 1e-4 and abs(fm - g[1]) < 1e-9:
                bottom.plot(mass, speed, "s--", ms=3, label="travelling waves")
                print(f"  family: M {mass.min():g}-{mass.max():g}, speed {speed.min():.4f}"
                      f"-{speed.max():.4f}, h_bed/h_stop {bed.min():.5f}-{bed.max():.5f}")
        bottom.axhline(cstar, color="k", ls="--", lw=1, label="c* from h_stop")
        print(f"  h_stop {hs:.4f}, tangency speed from h_stop c* = {cstar:.4f}")
        bottom.set_xscale("log")
        bottom.set_xlim(20, 1.5e4)
        bottom.set_xlabel("excess mass (d²)")
        bottom.set_ylabel("front speed")
        bottom.legend(fontsize=6)
    fig.tight_layout()
    a.png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.png, dpi=110)
    print(f"wrote {a.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
