"""The ``transverse`` kind: the stability of a travelling wave to perturbations across
the slope, ``exp(i k y + sigma t)`` (:mod:`pft_fem.travelling.transverse`).

The case holds a travelling-wave case's sections without ``[continuation]`` (the mesh,
material and slope, the start: a ``wave.npz`` or a co-moving run, which Newton puts on
the family as the ``travelling_wave`` kind does) and ``[transverse]``: the wavenumbers
and the eigenvalue search.  Outputs: ``summary.csv`` (one row per wavenumber: ``k``,
``growth_rate`` and ``phase_speed`` of the leading mode -- the translation mode left
out at k = 0 --, ``bending_rate`` of the branch that continues the translation mode,
``bending_law`` = -D_b k^2 of first-order perturbation theory, ``searched_radius`` (every
eigenvalue within it of the shift is among those found), and in every row the band,
``most_unstable_k``, ``max_growth_rate``, ``cutoff_k``, and ``bending_coefficient``
D_b where that law holds, NaN where it does not: see
:class:`~pft_fem.travelling.transverse.TransverseResult`), ``eigenvalues.csv`` (every
eigenvalue found), ``transverse.png`` (sigma(k)), ``wave.npz`` and ``wave.pvd`` (the
wave), and the leading mode at the most unstable wavenumber (or, if none is unstable,
at the smallest positive one and at k_max) as ``mode_k*.pvd`` / ``.npz``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ...io import atomic_write
from .. import builder
from ..results import RunContext, RunResult, write_csv
from ..schema import Case
from . import travelling_wave as tw

KIND = "transverse"
TEMPLATE = {
    **tw.TEMPLATE,
    "name": "transverse stability of the travelling wave, 32.3 deg",
    "travelling_wave": {"fixed": "excess_mass"},
    "transverse": {"k_max": 1.0, "num": 30},
    "notes": ["The avalanche sections set the start run (cases/solitary_32deg_open.toml); "
              "Newton puts its state on the family of travelling waves, then the spectrum "
              "at each wavenumber (cases/transverse_32deg.toml starts from a wave file)."],
}
SECTIONS = {k: v for k, v in tw.SECTIONS.items() if k != "continuation"}


def inert_keys(case: Case) -> dict:
    """The travelling wave's, and its spectrum keys (``[transverse]`` sets the search)."""
    out = tw.wave_inert(case)
    why = "the transverse spectrum is searched as [transverse] says"
    out.update({f"travelling_wave.{k}": why for k in ("eigenvalues", "shift", "scan_to")})
    return out


def check(case: Case):
    tw.check_wave(case)
    tw.check_transverse(case)


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    lines: list[str] = []
    log = lines.append
    prob, state0, info = builder.build_problem(case)
    start = tw.start_state(case, prob, state0, info, None, log)
    twp, wave = tw._on_family(case, prob, info, start, log)
    t_wave = time.perf_counter() - t0
    res = tw.transverse_of(case, twp, wave,
                           lambda i, n: context.report(i, n, "wavenumbers"))
    t_spec = time.perf_counter() - t0 - t_wave
    ts, Db = res.spectrum, res.perturbation_theory
    mm = tw._mass_row(twp, wave, twp.last_lu if twp.fixed == "excess_mass" else None, log)
    growth, speed, bend = ts.growth_rate, ts.phase_speed, ts.bending_rate
    k_star, g_star, k_cut = res.most_unstable_k, res.max_growth_rate, res.cutoff_k
    rows = [[float(k), float(g), float(c), float(b), -Db * float(k) ** 2, float(r), k_star,
             g_star, k_cut, res.bending_coefficient]
            for k, g, c, b, r in zip(ts.k, growth, speed, bend, ts.radius, strict=True)]
    files = [write_csv(out / "summary.csv", ["k", "growth_rate", "phase_speed", "bending_rate",
                                             "bending_law", "searched_radius",
                                             "most_unstable_k",
                                             "max_growth_rate", "cutoff_k",
                                             "bending_coefficient"], rows)]
    files.append(write_csv(out / "eigenvalues.csv", ["k", "re", "im", "bending"],
                           [[float(k), float(z.real), float(z.imag), j == ts.bending[i]]
                            for i, k in enumerate(ts.k)
                            for j, z in enumerate(ts.eigenvalues[i])]))
    m = wave.measures(twp.threshold)
    params = {**builder.vtu_parameters(case, prob, info), "speed [sqrt(g d)]": wave.speed}
    files += tw._write_wave(out, wave, None, parameters=params)
    for i in _mode_indices(ts.k, growth, k_star):
        lam, v = ts.leading(i)
        files += tw.write_mode(out, wave, lam, v, f"mode_k{ts.k[i]:.4g}",
                               {**params, "k [1/d]": float(ts.k[i]),
                                "growth rate": float(lam.real)}, k=np.array(ts.k[i]))
    from ...plots.travelling import plot_transverse

    files.append(plot_transverse(ts, out / "transverse.png", Db, mm["mass_mode_rate"],
                                 case.data.get("name", "")))
    summary = {"slope": prob.slope, "mu0": prob.material.mu0, "speed": wave.speed,
               "h_bed": wave.h_bed, "h_bed_over_h_stop": m["h_bed_over_h_stop"],
               "excess_mass": m["excess_mass"], "h_max": m["h_max"],
               "mass_mode_rate": mm["mass_mode_rate"], **res.row(),
               "k_max": float(ts.k[-1]), "wavenumbers": len(ts.k),
               "mesh": prob.ref.describe(), "wave_seconds": t_wave,
               "spectrum_seconds": t_spec, "wall_seconds": time.perf_counter() - t0}
    with atomic_write(out / "run.log", "w") as fh:
        fh.write("\n".join(lines) + "\n")
    files.append(out / "run.log")
    return RunResult(KIND, out, files, _lines(summary, lines), summary, (twp, wave, ts))


def _mode_indices(k, growth, k_star):
    """The wavenumbers whose leading mode is written: the most unstable one, else the
    smallest positive one and the largest."""
    if math.isfinite(k_star):
        return [int(np.argmin(np.abs(k - k_star)))]
    pos = np.nonzero(k > 0)[0]
    return sorted({int(pos[0]), len(k) - 1}) if pos.size else []


def _lines(s, log_lines):
    k_star, g_star = s["transverse_most_unstable_k"], s["transverse_max_growth_rate"]
    if math.isfinite(k_star):
        cut = s["transverse_cutoff_k"]
        cut = f", cut-off k = {cut:.4g}" if math.isfinite(cut) else ", no cut-off up to k_max"
        where = (f"k = {k_star:.4g} (wavelength {2 * math.pi / k_star:.4g} grains)" if k_star
                 else "k = 0 (the 2-D instability; transverse waves grow more slowly)")
        verdict = f"UNSTABLE: largest growth rate {g_star:.4g} at {where}{cut}"
    else:
        verdict = f"stable at every k in [0, {s['k_max']:g}] (largest rate {g_star:.4g})"
    Db, fit, k1 = s["bending_coefficient"], s["bending_fit"], s["bending_fit_k"]
    law = (f"sigma = -D_b k^2 with D_b = {Db:.4g} (a bent front "
           + ("straightens)" if Db > 0 else "bends further)") if math.isfinite(Db) else
           f"the first-order law (D_b = {s['bending_perturbation_theory']:.4g}) "
           + ("does not hold at k = 0.01: the translation mode is nearly degenerate with the "
              "mass mode" if math.isfinite(s["bending_check_rate"]) else
              "is unchecked: the eigenvalues at k = 0.01 were not found"))
    lines = [f"transverse stability: slope {s['slope']:.6g}, mu0 = {s['mu0']:g}; {s['mesh']}",
             f"  wave: speed {s['speed']:.6g}, bed {s['h_bed_over_h_stop']:.5f} h_stop, excess "
             f"mass {s['excess_mass']:.5g}, h_max {s['h_max']:.5g}",
             f"  2-D (k = 0): leading eigenvalue {s['transverse_growth_rate_2d']:+.4g}, mass "
             f"mode's quasi-static rate {s['mass_mode_rate']:+.4g}",
             f"  bending of the front: {law}; the branch at k = {k1:.4g}: -sigma_b/k^2 = "
             f"{fit:.4g}",
             f"  {verdict}",
             f"  {s['wavenumbers']} wavenumbers in {s['spectrum_seconds']:.1f} s"]
    return lines + [f"  {x}" for x in log_lines]
