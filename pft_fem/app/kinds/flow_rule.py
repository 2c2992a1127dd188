"""The ``flow_rule`` kind: Fr, r, z_stat vs h/h_stop along continuation paths
(Figs. 7, 8, 9)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...params import angle_from_slope, slope_from_angle
from ...steady.chute import FlowRule, flow_rule
from ..flowing import check_flowing_slope
from ..results import RunContext, RunResult, write_csv
from ..schema import COMMON, Case, CaseError, Key, _convert, one_of, slopes_of, suggest

KIND = "flow_rule"
MATERIAL = COMMON["material"]
TEMPLATE = {
    "name": "flow rule",
    "flow_rule": {"slopes": [0.633, 0.7, 0.8],
                  "h_over_h_stop": {"start": 1.05, "stop": 3.0, "num": 10}},
}
SECTIONS = {
    "flow_rule": {
        "angles_deg": Key("range", None, doc="chute angles in degrees; or give slopes"),
        "slopes": Key("range", None, doc="chute slopes tan(phi); or give angles_deg"),
        "h_over_h_stop": Key("range", None, doc="depths as multiples of h_stop"),
        "degree": Key("int", 2, 1, 2, doc="finite-element degree of the profiles"),
        "n_elements": Key("int", 0, 0, 200_000, doc="elements per profile (0: automatic)"),
        "variants": Key("any", [], doc="list of material overrides, one curve set each"),
        "profiles_angle_deg": Key("float", None, 0.0, 90.0, True, True,
                                  doc="angle of the velocity-profile plot (Fig. 8)"),
        "profiles_slope": Key("float", None, 0.0, math.inf, True, True,
                              doc="slope of the velocity-profile plot (Fig. 8)"),
        "profiles_h_over_h_stop": Key("range", None,
                                      doc="depths of the profile plot (default 1.05, 1.5, 2, "
                                          "3 h_stop)"),
        "reference_line": Key("float", 0.8, doc="slope of the dashed Fr = a (h/h_stop - 1)"),
    },
}


def inert_keys(case: Case) -> dict:
    """``profiles_h_over_h_stop`` without a profile slope (no velocity profiles)."""
    sec = case.section("flow_rule")
    if sec["profiles_angle_deg"] is not None or sec["profiles_slope"] is not None:
        return {}
    return {"flow_rule.profiles_h_over_h_stop": "it sets the depths of the velocity "
            "profiles, and none is drawn without profiles_angle_deg or profiles_slope"}


def _check_elements(case: Case):
    """``n_elements``: 0 (automatic) or 2 and more (one element is not a profile)."""
    if case.section("flow_rule")["n_elements"] == 1:
        raise CaseError(f"{case.path}: [flow_rule] n_elements = 1: give 0 (automatic) or 2 to "
                        "200000 elements")


def check(case: Case):
    _check_elements(case)
    slopes = slopes_of(case, "flow_rule")
    sec = case.section("flow_rule")
    key = "slopes" if sec.get("slopes") is not None else "angles_deg"
    for s in slopes:
        check_flowing_slope(case, f"[flow_rule] {key}: slope", float(s))
    pname, pval = one_of(case, "flow_rule", "profiles_angle_deg", "profiles_slope",
                         required=False)
    if pname is not None:
        s_prof = slope_from_angle(pval) if pname == "profiles_angle_deg" else float(pval)
        check_flowing_slope(case, f"[flow_rule] {pname}: slope", s_prof)
    hs = case.section("flow_rule").get("h_over_h_stop")
    if hs is None:
        raise CaseError(f"{case.path}: [flow_rule] needs h_over_h_stop")
    if np.any(hs <= 1.0):
        raise CaseError(f"{case.path}: [flow_rule] h_over_h_stop values must be above 1 "
                        f"(got {float(np.min(hs)):g}): at h_stop the layer stops, it has no "
                        "flow rule (a depth just above, e.g. 1.01, flows)")
    variants = case.section("flow_rule").get("variants") or []
    if not isinstance(variants, list):
        raise CaseError(f"{case.path}: [flow_rule] variants must be a list of tables")
    for i, v in enumerate(variants):
        if not isinstance(v, dict):
            raise CaseError(f"{case.path}: [flow_rule] variants[{i}] must be a table")
        for k, x in v.items():
            if k == "label":
                continue
            if k not in MATERIAL:
                raise CaseError(f"{case.path}: [flow_rule] variants[{i}]: unknown key {k!r}"
                                f"{suggest(k, MATERIAL)}; valid keys: label, "
                                f"{', '.join(sorted(MATERIAL))}")
            _convert(str(case.path), "flow_rule", f"variants[{i}].{k}", MATERIAL[k], x,
                     None)
        if not isinstance(v.get("label", ""), str):
            raise CaseError(f"{case.path}: [flow_rule] variants[{i}]: label must be a "
                            f"string, got {v['label']!r}")
        try:
            case.material().replace(**{k: x for k, x in v.items() if k != "label"})
        except ValueError as e:
            raise CaseError(f"{case.path}: [flow_rule] variants[{i}]: {e}") from None
    _refuse_duplicate_labels(case, variants)


def _refuse_duplicate_labels(case: Case, variants):
    """Two variants of one label would share the rows, the curves and the summary's
    entry of that label (the second hiding the first): an error naming both."""
    seen: dict = {}
    for i, v in enumerate(variants):
        label = _variant(case.material(), v)[1]
        if label in seen:
            raise CaseError(f"{case.path}: [flow_rule] variants[{seen[label]}] and "
                            f"variants[{i}] have the same label {label!r}: give each "
                            "variant a label of its own")
        seen[label] = i


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    from ...plots import common as plots

    m, sc, law = case.material(), case.scales(), case.fluid_law()
    sec = case.section("flow_rule")
    slopes = slopes_of(case, "flow_rule")
    depths = sec["h_over_h_stop"]
    variants = sec["variants"] or [{}]
    tables: list[tuple[str, FlowRule]] = []
    total = len(variants) * len(slopes)
    done = 0
    for v in variants:
        mat, label = _variant(m, v)
        parts = []
        for s in slopes:
            parts.append(flow_rule([s], depths, mat, sc, degree=sec["degree"],
                                   n_elements=sec["n_elements"] or None, fluid_law=law))
            done += 1
            context.report(done, total, f"{label}: {angle_from_slope(s):.2f} deg")
        cols = {c: np.concatenate([p.columns[c] for p in parts]) for c in parts[0].columns}
        tables.append((label, FlowRule(cols, [q for p in parts for q in p.profiles])))
    out.mkdir(parents=True, exist_ok=True)
    header = ["variant"] + list(tables[0][1].columns)
    rows = []
    for label, t in tables:
        for i in range(len(t)):
            rows.append([label] + [float(t.columns[c][i]) for c in t.columns])
    files = [write_csv(out / "flow_rule.csv", header, rows)]
    files.append(plots.plot_flow_rule(tables, out / "flow_rule.png",
                                      reference=sec["reference_line"],
                                      title=case.data.get("name", "")))
    name = case.data.get("name", "")
    files.append(plots.plot_ratio(tables, out / "velocity_ratio.png", title=name))
    files.append(plots.plot_static_layer(tables, out / "static_layer.png", title=name))
    lines = []
    summ = {}
    files += _profiles(case, sec, variants, out)
    fit_rows, summ_rows = [], []
    for label, t in tables:
        # least-squares slope of Fr vs (h/h_stop - 1) through the origin
        a = froude_slope(t["h_over_h_stop"], t["froude"])
        per, fr_rows = _per_slope(label, t)
        fit_rows += fr_rows
        ref = sec["reference_line"]
        summ_rows.append([label, len(per["slope"]), len(depths), a, ref,
                          ref / a if a > 0 else math.nan,
                          float(np.min(per["froude_slope"])), float(np.max(per["froude_slope"])),
                          float(np.min(t["velocity_ratio"])), float(np.max(t["velocity_ratio"])),
                          *static_layer_line(per["h_stop"], per["static_layer_median"]),
                          float(np.min(per["static_layer_spread"])),
                          float(np.max(per["static_layer_spread"]))])
        r = t["velocity_ratio"]
        versus = (f"the paper's dashed line: {ref:g}, {ref / a:.2g} times this" if ref and a > 0
                  else f"the paper's dashed line: {ref:g}")
        lines.append(f"flow rule [{label}]: {len(np.unique(t['slope']))} slopes x {len(depths)} "
                     f"depths; Fr ~ {a:.4g} (h/h_stop - 1) ({versus}; docs/results/steady.md); "
                     f"r in [{np.min(r):.3f}, {np.max(r):.3f}]")
        zs = t["static_layer"]
        lines.append(f"  z_stat in [{np.min(zs):.3g}, {np.max(zs):.3g}] for h_stop in "
                     f"[{np.min(t['h_stop']):.3g}, {np.max(t['h_stop']):.3g}]")
        summ[label] = {"froude_slope": a, "r_min": float(np.min(r)), "r_max": float(np.max(r))}
    files.append(write_csv(out / "flow_rule_fit.csv", FIT_COLUMNS, fit_rows))
    files.append(write_csv(out / "flow_rule_summary.csv", SUMMARY_COLUMNS, summ_rows))
    return RunResult("flow_rule", out, files, lines, summ, tables)


def _variant(m, v):
    """The material of one ``variants`` entry and its label."""
    mat = m.replace(**{k: x for k, x in v.items() if k != "label"})
    return mat, v.get("label") or ", ".join(f"{k}={x:g}" for k, x in v.items()) or "base"


def _profiles(case, sec, variants, out):
    """The velocity profiles at ``profiles_angle_deg``/``profiles_slope`` (Fig. 8):
    their plot, the profiles and their shapes (z_stat/h, the distance from a line,
    Bagnold's profile for reference); no files when no profile slope is set."""
    from ...plots import common as plots

    m, sc, law = case.material(), case.scales(), case.fluid_law()
    name = case.data.get("name", "")
    files = []
    pname, pval = one_of(case, "flow_rule", "profiles_angle_deg", "profiles_slope",
                         required=False)
    if pname is None:
        return files
    s_prof = slope_from_angle(pval) if pname == "profiles_angle_deg" else float(pval)
    ratios = sec["profiles_h_over_h_stop"]
    if ratios is None:
        ratios = np.array([1.05, 1.5, 2.0, 3.0])
    sets, prow, srow, hs_prof = [], [], [], None
    for v in variants:
        mat, label = _variant(m, v)
        fr = flow_rule([s_prof], ratios, mat, sc, degree=sec["degree"], fluid_law=law)
        sets.append((label, fr.profiles))
        hs_prof = float(fr["h_stop"][0])
        for p in fr.profiles:
            prow.extend([[label, p.h, float(z), float(vv)]
                         for z, vv in zip(p.z, p.velocity, strict=True)])
            lin = linear_deviation(p.z, p.velocity, p.static_layer)
            bag = linear_deviation(p.z, bagnold_profile(p.z, p.h), None)
            srow.append([label, s_prof, p.h, p.h / hs_prof, p.static_layer,
                         p.static_layer / p.h, p.velocity_ratio, lin, bag])
    files.append(plots.plot_velocity_profiles(sets, out / "velocity_profiles.png",
                                              title=name, h_stop=hs_prof))
    files.append(write_csv(out / "velocity_profiles.csv", ["variant", "h", "z", "velocity"],
                           prow))
    files.append(write_csv(out / "velocity_profiles_summary.csv",
                           ["variant", "slope", "h", "h_over_h_stop", "static_layer",
                            "static_fraction", "velocity_ratio", "linear_deviation",
                            "bagnold_linear_deviation"], srow))
    return files


FIT_COLUMNS = ["variant", "slope", "angle_deg", "h_stop", "froude_slope", "froude_min",
               "froude_max", "velocity_ratio_min", "velocity_ratio_max", "static_layer_min",
               "static_layer_max", "static_layer_median", "static_layer_spread"]
SUMMARY_COLUMNS = ["variant", "slopes", "depths", "froude_slope", "reference_line",
                   "reference_over_fit", "froude_slope_min", "froude_slope_max",
                   "velocity_ratio_min", "velocity_ratio_max", "static_layer_intercept",
                   "static_layer_slope", "static_layer_spread_min", "static_layer_spread_max"]


def froude_slope(h_over_h_stop, froude) -> float:
    """The least-squares slope ``a`` of ``Fr = a (h/h_stop - 1)`` (a line through
    ``(1, 0)``)."""
    x = np.asarray(h_over_h_stop, float) - 1.0
    return float(np.sum(x * np.asarray(froude, float)) / np.sum(x * x))


def static_layer_line(h_stop, z_stat):
    """``(intercept, slope)`` of the least-squares line ``z_stat = a + b h_stop`` (the
    form of the experiments' fit ``-1.1 + 0.7 h_stop``; nan for fewer than two slopes)."""
    if len(h_stop) < 2:
        return math.nan, math.nan
    b, a = np.polyfit(np.asarray(h_stop, float), np.asarray(z_stat, float), 1)
    return float(a), float(b)


def _per_slope(label, t):
    """Per slope of one variant: the flow rule's slope, the ranges of Fr, r and z_stat
    over the depths, the median z_stat and its spread max/min over the depths."""
    cols = {c: [] for c in FIT_COLUMNS[1:]}
    rows = []
    for s in np.unique(t["slope"]):
        m = t.for_slope(s)
        zs = t["static_layer"][m]
        vals = [float(s), float(angle_from_slope(s)), float(t["h_stop"][m][0]),
                froude_slope(t["h_over_h_stop"][m], t["froude"][m]),
                float(np.min(t["froude"][m])), float(np.max(t["froude"][m])),
                float(np.min(t["velocity_ratio"][m])), float(np.max(t["velocity_ratio"][m])),
                float(np.min(zs)), float(np.max(zs)), float(np.median(zs)),
                float(np.max(zs) / np.min(zs))]
        for c, v in zip(FIT_COLUMNS[1:], vals, strict=True):
            cols[c].append(v)
        rows.append([label, *vals])
    return {c: np.array(v) for c, v in cols.items()}, rows


def bagnold_profile(z, h):
    """Bagnold's profile ``1 - (1 - z/h)^(3/2)`` (surface value 1, ratio 3/5)."""
    return 1.0 - (1.0 - np.clip(np.asarray(z, float) / h, 0.0, 1.0)) ** 1.5


def linear_deviation(z, v, z_stat=None, fraction=0.1):
    """How far a velocity profile is from a straight line above its static layer: the
    largest ``|v - line|`` over the nodes with ``z >= z_stat``, over the surface value
    ``V_s``; the line is the least-squares line through those nodes.  ``z_stat = None``:
    where ``v`` first reaches ``fraction V_s`` (the definition of Sec. IV.B)."""
    z, v = np.asarray(z, float), np.asarray(v, float)
    o = np.argsort(z)
    z, v = z[o], v[o]
    Vs = v[-1]
    if z_stat is None:
        z_stat = float(np.interp(fraction * Vs, v, z))
    m = z >= z_stat
    c = np.polyfit(z[m], v[m], 1)
    return float(np.max(np.abs(np.polyval(c, z[m]) - v[m])) / Vs)
