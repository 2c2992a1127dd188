"""Write the target tables of the paper's open test (Sec. V: "flow rule, velocity
ratios and solitary avalanche features") from the numbers in the paper's text.

    python cases/paper/targets/make_targets.py

Every row says where its number comes from.  Two sorts of rows, labelled in each
file: MEASUREMENTS restated from the text (the Fontainebleau-sand experiments), and
the PAPER'S FITS (curves the paper drew through its measurements: the Fig. 6 fit of
h_stop and h_start, the Fig. 7 dashed flow rule, z_stat = -1.1 + 0.7 h_stop).  Where
the paper states no uncertainty, the one used is chosen here and justified in the
file's header.  The h_stop values used to place the z_stat rows and the Fig. 6 rows
are those of the paper's Fig. 6 fit (rho* = 0.6, A = 5.5, delta0 = 0.6), computed by
this package (Eqs. 20-25).
"""

from __future__ import annotations

import math
from pathlib import Path

from pft_fem import Material
from pft_fem.steady.thresholds import first_integral, h_start

HERE = Path(__file__).parent
PAPER_FIT = Material(rho_star=0.6, A=5.5, delta0=0.6, u=2.7, mu0=2.0)
FIG6_ANGLES = (31.8, 32.3, 33.0, 34.0, 35.0, 36.0, 38.0, 40.0, 42.0)


def _slope(a):
    return math.tan(math.radians(a))


def _hstop(a):
    return first_integral(_slope(a), PAPER_FIT).fold()[0]


def write(name, header, columns, rows):
    lines = [f"# {h}" if h else "#" for h in header]
    lines.append(",".join(columns))
    lines += [",".join("" if v is None else (f"{v:.6g}" if isinstance(v, float) else str(v))
                       for v in r) for r in rows]
    (HERE / name).write_text("\n".join(lines) + "\n")


def stability():
    rows = []
    for a in FIG6_ANGLES:
        hs = _hstop(a)
        hst = float(h_start(_slope(a), PAPER_FIT))
        ok = math.isfinite(hst)
        rows.append([a, hs, 0.05 * hs, hst if ok else None, 0.05 * hst if ok else None])
    write("stability.csv", [
        "THE PAPER'S FIT, not measurements: h_stop and h_start of the Fig. 6 fit (sand on",
        "velvet; rho* = 0.6, A = 5.5, delta0 = 0.6, Sec. IV.A), over the angles of Fig. 6",
        "(31.5-42 deg), in grains.  sigma: 5 % of the value, chosen: the scatter of the",
        "measured h_stop and h_start about the fitted curves in Fig. 6 is of that order (the",
        "text states none).  h_start is empty where the fit has none (below delta_start)."],
        ["angle_deg", "h_stop", "sigma_h_stop", "h_start", "sigma_h_start"], rows)


def flow_rule():
    rows = [[a, r, round(0.8 * (r - 1.0), 6), 0.2]
            for a in (32.3, 35.0, 38.7, 42.0) for r in (1.5, 2.0, 3.0)]
    write("flow_rule.csv", [
        "THE PAPER'S FIT of the measured flow rule: the dashed line of Fig. 7,",
        "Fr = 0.8 (h/h_stop - 1) (Sec. IV.A: 'a line going through (h/h_stop = 1, Fr = 0) would",
        "be a first order fair representation of this raw flow rule'), at four angles of the",
        "range of Fig. 7 (delta = 0.63-0.90) and h/h_stop = 1.5-3 (the range of the",
        "measurements).  sigma = 0.2 in Fr, chosen: the 'data scatter' about the line in",
        "Fig. 7 (no number in the text)."],
        ["angle_deg", "h_over_h_stop", "froude", "sigma"], rows)


def velocity_ratio():
    rows = [[a, 2.0, 0.525, 0.025] for a in (33.0, 35.0, 37.0)]
    rows.append([35.0, 4.0, 0.8, 0.1])
    write("velocity_ratio.csv", [
        "MEASUREMENTS restated from the text (Sec. IV.B, Fig. 9; Fontainebleau sand):",
        "rows 1-3: 'the experimental values (0.5 < r < 0.55)' where the theoretical and the",
        "experimental depths overlap, i.e. at the largest depths of the theory's curves",
        "(h/h_stop = 2), r = 0.525 +/- 0.025 (the half-width of the stated interval), at three",
        "of the angles of Fig. 9's theoretical curves;",
        "row 4: 'the data points were found around an average value r = 0.8 (+/- 0.1)' (Sec.",
        "IV.A) and 'for larger values h/h_stop = 4 the parameter r increases and approaches",
        "the 0.8' (Sec. IV.B): r = 0.8 +/- 0.1 (stated) at h/h_stop = 4."],
        ["angle_deg", "h_over_h_stop", "velocity_ratio", "sigma"], rows)


def static_layer():
    rows = []
    for a in (32.3, 34.0, 36.0, 38.0):
        hs = _hstop(a)
        rows.append([a, 1.5, -1.1 + 0.7 * hs, math.hypot(0.5, 0.1 * hs)])
    write("static_layer.csv", [
        "THE PAPER'S FIT of the measured static layer (Sec. IV.A): z_stat = A d + B h_stop with",
        "A = -1.1 (+/- 0.5), B = 0.7 (+/- 0.1) (stated), at h_stop of the Fig. 6 fit at each",
        "angle; sigma = sqrt(0.5^2 + (0.1 h_stop)^2) (the stated errors, independent).  The",
        "model's z_stat is taken at h = 1.5 h_stop (it 'does not practically depend on the",
        "total flow thickness', Sec. IV.B)."],
        ["angle_deg", "h_over_h_stop", "static_layer", "sigma"], rows)


def wave():
    write("wave.csv", [
        "MEASUREMENTS restated from the text (Sec. V.A and the caption of Fig. 10a): the",
        "solitary avalanche on Fontainebleau sand at 32 deg, on a layer deposited at h_stop",
        "('after the deposition of a layer of grains at h = h_stop'), mapped as in the paper",
        "to delta0 = 0.633 (32.3 deg, h_stop = 5.8).",
        "which wave of the family: the bed at h_stop (given_h_bed_over_h_stop = 1); the",
        "family of travelling waves has one wave per bed thickness",
        "(docs/results/travelling_waves_methods.md),",
        "so the experiment's mass is a target, not a second condition.",
        "excess_mass: the trapped mass m_c = 8900 (+/- 200) d^2 (stated), read as the excess",
        "mass above the layer (the moving mass, 'conserved' as the layer left behind equals",
        "the one in front).",
        "speed: v_a = 1.9 (+/- 0.1) sqrt(g d) (stated).",
        "width_no_tail: the front (1100 < x/d < 1200) and the central body (500 < x/d < 1100)",
        "of Fig. 10a together span 700 grains; sigma = 100, chosen: the width of the front",
        "region, the resolution of the stated boundaries.",
        "Left out: the whole length (stated only as 2-3 times the theory's of Fig. 11, whose",
        "mass is not given), the maximum height (stated only as exceeding the theory's) and",
        "the static layer under the wave (no experimental value)."],
        ["slope", "given_h_bed_over_h_stop", "speed", "sigma_speed", "excess_mass",
         "sigma_excess_mass", "width_no_tail", "sigma_width_no_tail"],
        [[0.633, 1.0, 1.9, 0.1, 8900.0, 200.0, 700.0, 100.0]])


def wave_total_mass():
    write("wave_total_mass.csv", [
        "MEASUREMENTS restated from the text, as wave.csv, with the other reading of the",
        "trapped mass: m_c = 8900 (+/- 200) d^2 read as the whole mass (the layer at h_stop",
        "included) over the 1200 grains of Fig. 10a behind the front (0 < x/d < 1200, the",
        "front at 1100-1200): a mean total depth of 7.4 grains against h_stop = 5.8.",
        "window_mass: that mass, the integral of h over the 1200 grains behind the front",
        "([wave_model] mass_window = 1200, its default).",
        "speed and width_no_tail as in wave.csv."],
        ["slope", "given_h_bed_over_h_stop", "speed", "sigma_speed", "window_mass",
         "sigma_window_mass", "width_no_tail", "sigma_width_no_tail"],
        [[0.633, 1.0, 1.9, 0.1, 8900.0, 200.0, 700.0, 100.0]])


def wave_quick():
    write("wave_quick.csv", [
        "NOT A MEASUREMENT: the smoke-test table of `pft reproduce --quick` (joint_fit):",
        "the experiment's speed 1.9 +/- 0.1 and bed at h_stop (+/- 3 %) asked of the wave of",
        "excess mass 200 d^2 (the start wave's, so that the quick run needs no long",
        "continuation); the real wave targets are in wave.csv."],
        ["slope", "given_excess_mass", "speed", "sigma_speed", "h_bed_over_h_stop",
         "sigma_h_bed_over_h_stop"],
        [[0.633, 200.0, 1.9, 0.1, 1.0, 0.03]])


def wave_total_mass_quick():
    write("wave_total_mass_quick.csv", [
        "NOT A MEASUREMENT: the smoke-test table of the short settings of",
        "joint_fit_total_mass.toml: the wave of excess mass 200 d^2 (the start wave's) asked",
        "for the experiment's speed and for a whole mass of 1940 d^2 over the 300 grains",
        "behind its front ([wave_model] mass_window = 300 there), about its own; the real",
        "targets are in wave_total_mass.csv."],
        ["slope", "given_excess_mass", "speed", "sigma_speed", "window_mass",
         "sigma_window_mass"],
        [[0.633, 200.0, 1.9, 0.1, 1940.0, 200.0]])


if __name__ == "__main__":
    for f in (stability, flow_rule, velocity_ratio, static_layer, wave, wave_total_mass,
              wave_quick, wave_total_mass_quick):
        f()
    print(f"target tables written to {HERE}")
