"""The ``calibrate`` kind: fit material parameters to measured tables
(:func:`~pft_fem.calibration.calibrate`), report, write the fitted material.

Tables of kind ``wave`` (solitary-wave targets) are evaluated with the travelling-wave
solver on the mesh of ``[wave_model]``, continued from the wave of the previous
evaluation (:class:`~pft_fem.calibration.wave_model.WaveModel`).  Every evaluation is
appended to ``evaluations.jsonl`` and the waves to ``wave_model_*.npz``: a killed fit
run again with ``--resume`` repeats none of them.  ``[calibrate] pareto_weights``
refits with the wave tables' residuals multiplied by each weight (from the joint
optimum) and draws the trade-off between the steady targets and the wave targets.

Besides the values, errors, correlations and residuals: ``fit.csv`` (converged, the
evaluations, the cost at the start and at the end, the steady and the wave misfits),
``tables.csv`` (each table's residual count, rms, sum of squares and extremes) and, with
a wave table, ``waves.csv`` and ``wave_balance.csv`` (the flux fraction of the start
wave, of each fitted wave and of each target row: :func:`flux_balance`)."""

from __future__ import annotations

import inspect
import math
from pathlib import Path

import numpy as np

from ...calibration import (
    DATA_KINDS,
    PARAMETERS,
    DataError,
    EvaluationLog,
    calibrate,
    check_fluid_law,
    check_mixing,
    dataset_residuals,
    load_dataset,
)
from ...calibration.wave_model import WaveMesh, WaveModel
from ...io import atomic_write
from ...nonlinear import ConvergenceError
from ...params import ParameterError
from ...travelling.balance import flux_balance, steady_flux
from ...travelling.wavefile import load_wave, save_wave
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key, section_from, suggest
from ..tomlout import escape_undecodable

KIND = "calibrate"
RESUMABLE = True  # the evaluations already done are read back, not repeated
RESUME_MAY_CHANGE = ("output.plots", "wave_model.slope_family")
TEMPLATE = {
    "name": "calibration",
    "calibrate": {"free": ["A", "delta0"],
                  "data": [{"file": "measurements.csv", "kind": "stability"}]},
    "notes": ["[calibrate] data: one table per measured CSV file, kind one of stability,",
              "flow_rule, velocity_ratio, static_layer (columns: see the README).",
              "The file measurements.csv is an example name: give your own."],
}
SECTIONS = {
    "calibrate": {
        "free": Key("any", ["A", "delta0"], doc="parameters to fit"),
        "bounds": Key("any", {}, doc="{name = [low, high]}"),
        "loss": Key("choice", "linear", choices=("linear", "soft_l1", "huber", "cauchy",
                                                 "arctan"),
                     doc="loss of scipy's least_squares (robust losses down-weight outliers)"),
        "f_scale": Key("float", 1.0, 0.0, math.inf, True, True,
                       doc="residual scale (in sigmas) where a robust loss sets in"),
        "absolute_sigma": Key("bool", False,
                              doc="take the sigmas as absolute (else rescale by the fit)"),
        "data": Key("any", [], doc="[[calibrate.data]] tables: file, kind"),
        "max_nfev": Key("int", 0, 0, 1_000_000, doc="evaluations at most (0: scipy's default)"),
        "pareto_weights": Key("any", [], doc="weights of the wave tables for the trade-off "
                              "curve (empty: none)"),
        "pareto_max_nfev": Key("int", 30, 1, 1_000_000,
                               doc="evaluations at most of each trade-off fit"),
    },
    "wave_model": {
        "start_file": Key("path", "", doc="wave.npz of the starting material (travelling_wave "
                          "run)"),
        "start_slope": Key("float", 0.633, 0, math.inf, True, True,
                           doc="the slope tan(phi) of the start wave"),
        **section_from(WaveMesh),  # the mesh keys, declared once with WaveMesh
        "arclength_points": Key("int", inspect.signature(WaveModel).parameters[
            "arclength_points"].default, 0, 10_000, doc="arclength points past a fold of a "
            "homotopy's path (0: none, no wave there)"),
        "slope_family": Key("any", [], doc="[low, high] tan(phi): continue each fitted wave "
                            "in the slope at its excess mass over this range (empty: none)"),
    },
}


def _data_path(case: Case, d: dict) -> Path:
    """A ``[[calibrate.data]]`` file, relative to the case file."""
    p = Path(d["file"])
    return case.path.parent / p if not p.is_absolute() and case.path is not None else p


def inert_keys(case: Case) -> dict:
    """The keys that cannot act on this fit: ``f_scale`` with the linear loss,
    ``pareto_max_nfev`` without ``pareto_weights``, ``[wave_model]`` without a wave
    table, and the ``bounds`` of a parameter that is not free
    (``calibrate.bounds.<name>``)."""
    sec = case.section("calibrate")
    out = {}
    if sec["loss"] == "linear":
        out["calibrate.f_scale"] = ("it is where a robust loss sets in, and loss = 'linear' "
                                    "has none (scipy's least_squares ignores it)")
    if sec["pareto_weights"] == []:
        out["calibrate.pareto_max_nfev"] = ("it bounds the trade-off fits, and "
                                            "pareto_weights asks for none")
    data = sec["data"] if isinstance(sec["data"], list) else []
    if not any(isinstance(d, dict) and d.get("kind") == "wave" for d in data):
        out.update({f"wave_model.{k}": "it sets the travelling-wave model of the wave "
                    "tables, and [[calibrate.data]] holds none" for k in SECTIONS["wave_model"]})
    free, bounds = sec["free"], sec["bounds"]
    if isinstance(free, list) and isinstance(bounds, dict):
        out.update({f"calibrate.bounds.{p}": f"{p} is not a free parameter ([calibrate] free "
                    f"= {free}): only the free ones are searched within bounds"
                    for p in bounds if p in PARAMETERS and p not in free})
    return out


def check(case: Case):
    sec = case.section("calibrate")
    free = sec["free"]
    if not isinstance(free, list) or not free or not all(isinstance(p, str) for p in free):
        raise CaseError(f"{case.path}: [calibrate] free must be a list of parameter names")
    for p in free:
        if p not in PARAMETERS:
            raise CaseError(f"{case.path}: [calibrate] free: unknown parameter {p!r}"
                            f"{suggest(p, PARAMETERS)}; valid: {', '.join(PARAMETERS)}")
    bounds = sec["bounds"]
    if not isinstance(bounds, dict):
        raise CaseError(f"{case.path}: [calibrate] bounds must be a table {{name = [low, high]}}")
    for p, v in bounds.items():
        if p not in PARAMETERS:
            raise CaseError(f"{case.path}: [calibrate.bounds] unknown parameter {p!r}"
                            f"{suggest(p, PARAMETERS)}; valid: {', '.join(PARAMETERS)}")
        if (not isinstance(v, list) or len(v) != 2 or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
                or not v[0] < v[1]):
            raise CaseError(f"{case.path}: [calibrate.bounds] {p} must be [low, high] with "
                            f"low < high, got {v!r}")
    pw = sec["pareto_weights"]
    if not isinstance(pw, list) or not all(
            isinstance(w, (int, float)) and not isinstance(w, bool) and w >= 0 for w in pw):
        raise CaseError(f"{case.path}: [calibrate] pareto_weights must be a list of numbers "
                        ">= 0")
    data = sec["data"]
    if not isinstance(data, list) or not data:
        raise CaseError(f"{case.path}: [calibrate] needs at least one [[calibrate.data]] table "
                        "with 'file' and 'kind'")
    for i, d in enumerate(data):
        if not isinstance(d, dict):
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1} must be a table")
        for k in d:
            if k not in ("file", "kind"):
                raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: unknown key {k!r}"
                                f"{suggest(k, ('file', 'kind'))}; valid keys: file, kind")
        if "file" not in d or "kind" not in d:
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1} needs 'file' and 'kind'")
        if not isinstance(d["kind"], str) or d["kind"] not in DATA_KINDS:
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: kind {d['kind']!r} is not "
                            f"valid{suggest(str(d['kind']), DATA_KINDS)}; valid kinds: "
                            f"{', '.join(DATA_KINDS)}")
        if not isinstance(d["file"], str) or not d["file"] or len(d["file"]) > 4096:
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: file must be a path")
        p = _data_path(case, d)
        if not p.exists():
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: file not found: {p}")
        if p.is_dir():
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: {p} is a folder, not a "
                            "file")
        if d["kind"] == "wave" and not case.section("wave_model")["start_file"]:
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1} is a wave table: give "
                            "[wave_model] start_file (a wave.npz of the starting material, "
                            "from a travelling_wave run)")
    try:  # (before anything runs)
        check_fluid_law(free, case.fluid_law(), [d["kind"] for d in data])
        check_mixing(free, case.material())
    except ParameterError as e:
        raise CaseError(f"{case.path}: {e}") from None
    if pw and not any(d["kind"] == "wave" for d in data):
        raise CaseError(f"{case.path}: [calibrate] pareto_weights weight the wave tables; "
                        "there is none")
    sf = case.section("wave_model")["slope_family"]
    if sf != [] and (not isinstance(sf, list) or len(sf) != 2 or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in sf)
            or not 0 < sf[0] < sf[1]):
        raise CaseError(f"{case.path}: [wave_model] slope_family must be [low, high] (tan phi) "
                        f"with 0 < low < high, or empty; got {sf!r}")


def _wave_model(case: Case, out: Path, resume: bool, log):
    """The wave model of ``[wave_model]`` (with the waves of a resumed fit)."""
    wm = case.section("wave_model")
    mesh = WaveMesh(**{k: wm[k] for k in WaveMesh.specs()})
    model = WaveModel.from_file(wm["start_file"], wm["start_slope"],
                                case.material(), case.scales(), mesh=mesh,
                                arclength_points=wm["arclength_points"], log=log)
    if resume:
        n = model.load(out)
        if n:
            log(f"resumed: {n} wave(s) of the interrupted fit")
    return model


def _load(case: Case, model):
    datasets = []
    for d in case.section("calibrate")["data"]:
        try:
            ds = load_dataset(_data_path(case, d), d["kind"], case.material())
        except DataError as e:
            raise CaseError(str(e)) from None
        if ds.kind == "wave":
            ds.model = model
        datasets.append(ds)
    return datasets


def _fit(case, datasets, sec, bounds, evaluations, progress, weights=None, start=None,
         max_nfev=None):
    m0, sc0 = start or (case.material(), case.scales())
    try:
        return calibrate(datasets, free=sec["free"], material=m0, scales=sc0, bounds=bounds,
                         loss=sec["loss"], f_scale=sec["f_scale"],
                         absolute_sigma=sec["absolute_sigma"], fluid_law=case.fluid_law(),
                         weights=weights, evaluations=evaluations, progress=progress,
                         max_nfev=max_nfev or sec["max_nfev"] or None)
    except (ValueError, ParameterError) as e:
        raise CaseError(f"{case.path}: {e}") from None


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    """Fit, report, fitted TOML, plots (and the trade-off fits)."""
    import time

    sec = case.section("calibrate")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    log_lines: list[str] = []
    log = log_lines.append
    ev_path = out / "evaluations.jsonl"
    if not context.resume and ev_path.exists():
        ev_path.unlink()
    evaluations = EvaluationLog(ev_path)
    waves = any(d["kind"] == "wave" for d in sec["data"])
    try:
        model = _wave_model(case, out, context.resume, log) if waves else None
    except ParameterError as e:
        raise CaseError(f"{case.path}: [wave_model]: {e}") from None
    datasets = _load(case, model)
    bounds = {k: tuple(v) for k, v in sec["bounds"].items()}
    total = sec["max_nfev"] or 100

    def progress(n, cost, total=total, what="evaluation"):
        context.report(min(n, total), total, f"{what} {n}, cost {cost:.5g}")
        if model is not None and n % 5 == 0:
            model.save(out)

    res = _fit(case, datasets, sec, bounds, evaluations, progress)
    fit_seconds = time.perf_counter() - t0
    if model is not None:
        model.save(out)
    pareto = _pareto(case, datasets, sec, bounds, res, evaluations, progress, log)
    files = _write(case, out, res, datasets, pareto)
    if model is not None:
        wm = case.section("wave_model")
        files += _wave_files(out, res, datasets, wm["slope_family"], context, log,
                             start=(wm["start_file"], wm["start_slope"], case.material(),
                                    case.scales()))
    lines = res.report() + [f"  fitted [material] and [scales] written to "
                            f"{out / 'fitted_material.toml'}",
                            f"  {len(res.history)} evaluations ({evaluations.reused} taken "
                            f"from {ev_path.name}), fit {fit_seconds:.1f} s"]
    if model is not None:
        lines.append(f"  wave model: {model.ref.describe()}, {model.solves} Newton solves")
    lines += [f"  {x}" for x in log_lines]
    with atomic_write(out / "run.log", "w") as fh:  # (names not UTF-8 escaped: \xff)
        fh.write(escape_undecodable("\n".join(lines) + "\n"))
    summary = {"values": res.values, "stderr": res.stderr, "undetermined": res.undetermined,
               "cost": res.cost, "evaluations": len(res.history), "fit_seconds": fit_seconds}
    return RunResult("calibrate", out, files, lines, summary, res)


def _pareto(case, datasets, sec, bounds, res, evaluations, progress, log):
    """``[(weight, steady misfit, wave misfit, result)]``: fits with the wave tables'
    residuals multiplied by each weight, each from the joint optimum."""
    rows = []
    wave_idx = [i for i, d in enumerate(datasets) if d.kind == "wave"]
    for w in sec["pareto_weights"]:
        def each(n, cost, w=w):  # the bar of this trade-off fit
            progress(n, cost, sec["pareto_max_nfev"], f"trade-off fit (wave weight {w:g}), "
                     "evaluation")

        r = _fit(case, datasets, sec, bounds, evaluations, each,
                 weights={i: float(w) for i in wave_idx}, start=(res.material, res.scales),
                 max_nfev=sec["pareto_max_nfev"])
        steady, wave = _misfits(r)
        rows.append((float(w), steady, wave, r))
        log(f"trade-off fit, wave weight {w:g}: steady misfit {steady:.4g}, wave misfit "
            f"{wave:.4g} ({len(r.history)} evaluations)")
    return rows


def _misfits(res):
    """Sums of squared residuals (unweighted) of the steady tables and the wave tables."""
    steady = sum(float(r @ r) for k, r in res.residuals.items() if not k.startswith("wave"))
    wave = sum(float(r @ r) for k, r in res.residuals.items() if k.startswith("wave"))
    return steady, wave


def _table_row(r):
    """``residuals, rms, misfit (sum of squares), min, max`` of one table's residuals
    (in sigmas)."""
    r = np.asarray(r, float)
    if not len(r):
        return [0, math.nan, 0.0, math.nan, math.nan]
    return [len(r), float(np.sqrt(np.mean(r**2))), float(r @ r), float(r.min()),
            float(r.max())]


def _write(case, out: Path, res, datasets, pareto):
    import tomli_w

    m0, sc0, law0 = case.material(), case.scales(), case.fluid_law()
    start = {**m0.as_dict(), **sc0.as_dict(), **(law0.as_dict() if law0 else {})}
    files = [write_csv(out / "calibration.csv", ["parameter", "value", "stderr", "determined",
                                                 "start"],
                       [[p, res.values[p], res.stderr[p], p not in res.undetermined, start[p]]
                        for p in res.free])]
    files.append(write_csv(out / "correlation.csv", ["parameter", *res.free],
                           [[p, *map(float, res.correlation[i])] for i, p in
                            enumerate(res.free)]))
    rows, tables = [], []
    for d in datasets:
        r = dataset_residuals(d, res.material, res.fluid_law, res.scales)
        for ln, x in zip(d.residual_lines(), r, strict=True):
            rows.append([Path(d.source).name, d.kind, int(ln), float(x)])
        tables.append([Path(d.source).name, d.kind, *_table_row(r)])
    files.append(write_csv(out / "residuals.csv", ["file", "kind", "line", "residual"], rows))
    files.append(write_csv(out / "history.csv", ["evaluation", "cost"], res.history))
    files.append(write_csv(out / "tables.csv", ["file", "kind", "residuals", "rms", "misfit",
                                                "min", "max"],
                           tables))
    steady, wave = _misfits(res)
    files.append(write_csv(out / "fit.csv", ["converged", "model_evaluations", "evaluations",
                                             "start_cost", "cost", "steady_misfit",
                                             "wave_misfit"],
                           [[bool(res.success), res.nfev, len(res.history),
                             res.history[0][1] if res.history else math.nan, res.cost,
                             steady, wave]]))
    if pareto:
        files.append(write_csv(out / "pareto.csv", ["wave_weight", "steady_misfit",
                                                    "wave_misfit", *res.free],
                               [[w, a, b, *(r.values[p] for p in res.free)]
                                for w, a, b, r in pareto]))
    toml_path = out / "fitted_material.toml"
    with atomic_write(toml_path, "w") as fh:
        fh.write(escape_undecodable(f"# fitted by pft calibrate from {case.path}\n"))
        fh.write("# include it in a case file:  include = [\"" + toml_path.name + "\"]\n")
        fitted = {"material": res.material.as_dict(), "scales": res.scales.as_dict()}
        if res.fluid_law is not None:
            fitted["fluid_law"] = {"kind": "soft", **res.fluid_law.as_dict()}
        fh.write(tomli_w.dumps(fitted))
    files.append(toml_path)
    from ...plots.calibration import plot_fits, plot_pareto

    files.extend(plot_fits(res, out))
    if pareto:
        files.append(plot_pareto(res, pareto, _misfits, out / "pareto.png"))
    return files


#: the columns of ``wave_balance.csv`` (see :func:`flux_balance`)
BALANCE_COLUMNS = ["wave", "index", "file", "line", "slope", "speed", "h_bed", "h_stop",
                   "excess_mass", "width_no_tail", "mean_excess", "columns", "flux_fraction",
                   "flux_fraction_peak", "flux_fraction_min", "flux_fraction_max"]


def target_balance(d, i, material, scales):
    """The flux fraction a wave target row asks for: its speed times its mean excess
    (excess mass over front and body) over the steady flux of uniform flow at the bed
    plus that excess, for the given material (``None`` where the row lacks a target)."""
    from ...steady.chute import h_stop as _h_stop

    def col(name):
        return float(d.columns[name][i]) if name in d.columns else math.nan

    s = float(d.slope[i])
    c, mass, width = col("speed"), col("excess_mass"), col("width_no_tail")
    hs = float(_h_stop(s, material, scales))
    ratio = (col("given_h_bed_over_h_stop") if d.condition == "given_h_bed_over_h_stop"
             else col("h_bed_over_h_stop"))
    if not all(map(math.isfinite, (c, mass, width, ratio))):
        return None
    h_bed, ebar = ratio * hs, mass / width
    frac = c * ebar / float(steady_flux([h_bed + ebar], s, material, scales)[0])
    return ["target", i, Path(d.source).name, int(d.lines[i]), s, c, h_bed, hs, mass, width,
            ebar, 0, frac, frac, frac, frac]


def _balance_row(what, k, src, line, slope, w, material, scales, threshold, meas=None):
    b = flux_balance(w["h"], w["x_col"], float(w["speed"]), float(w["h_bed"]), slope,
                     material, scales, threshold)
    mass = meas["excess_mass"] if meas else float(
        np.trapezoid(np.asarray(w["h"]) - float(w["h_bed"]), w["x_col"]))
    width = meas["width_no_tail"] if meas else math.nan
    return [what, k, src, line, slope, float(w["speed"]), float(w["h_bed"]), b["h_stop"],
            mass, width, mass / width if width else math.nan, b["columns"], b["flux_fraction"],
            b["flux_fraction_peak"], b["flux_fraction_min"], b["flux_fraction_max"]]


def _wave_files(out: Path, res, datasets, slope_family, context, log, start=None):
    """``waves.csv`` (each wave target: measured, model, residual) and the fitted waves
    (``fitted_wave_<i>.npz`` and ``.png``, Fig. 10b style), with ``slope_family`` each
    one's family in the slope (``fitted_family_<i>.csv`` and ``.png``, Fig. 11 style);
    ``wave_balance.csv``: the flux fraction (:func:`flux_balance`) of the start wave
    (``start``: its file, slope, material and scales), of each fitted wave, and what
    each target row asks for with the fitted material."""
    from ...plots.travelling import plot_travelling_wave

    rows, files, k = [], [], 0
    balance = []
    if start is not None and start[0]:
        z = load_wave(start[0], need=("speed", "h_bed", "grid"))
        w0 = {"h": z.h, "x_col": z.x_col, "speed": z.speed, "h_bed": z.h_bed}
        balance.append(_balance_row("start", 0, Path(start[0]).name, 0, float(start[1]), w0,
                                    start[2], start[3], 0.1))
    for d in datasets:
        if d.kind != "wave":
            continue
        cond = d.condition
        for i, (s, v) in enumerate(zip(d.slope, d.columns[cond], strict=True)):
            w = d.model.solve(float(s), cond, float(v), res.material, res.scales)
            meas = d.model.mesh.measures(w) if w is not None else {}
            for t in d.targets:
                obs = d.columns[t][i]
                if np.isfinite(obs):
                    sig = d.columns.get(f"sigma_{t}", np.ones(len(d)))[i]
                    mod = meas.get(t, math.nan)
                    rows.append([Path(d.source).name, int(d.lines[i]), float(s), cond, float(v),
                                 t, float(obs), float(sig), mod, (mod - obs) / sig])
            tb = target_balance(d, i, res.material, res.scales)
            if tb is not None:
                balance.append(tb)
            if w is not None:
                balance.append(_balance_row("fitted", k, Path(d.source).name, int(d.lines[i]),
                                            float(s), w.arrays(), res.material, res.scales,
                                            d.model.mesh.threshold, meas))
                files.append(save_wave(out / f"fitted_wave_{k}.npz", w))
                files.append(plot_travelling_wave(w, out / f"fitted_wave_{k}.png",
                                                  f"fitted material: wave of {Path(d.source).name}"
                                                  f", line {int(d.lines[i])}"))
                if slope_family:
                    marks = [(t, float(s), float(d.columns[t][i]),
                              float(d.columns.get(f"sigma_{t}", np.ones(len(d)))[i]),
                              f"{t.replace('_', ' ')} (target)") for t in d.targets
                             if np.isfinite(d.columns[t][i])]
                    files += _slope_family(out, d.model, w, slope_family, k, marks, context,
                                           log)
            k += 1
    files.insert(0, write_csv(out / "waves.csv", ["file", "line", "slope", "condition", "given",
                                                  "target", "measured", "sigma", "model",
                                                  "residual"], rows))
    files.insert(1, write_csv(out / "wave_balance.csv", BALANCE_COLUMNS, balance))
    return files


def _slope_family(out: Path, model, wave, bounds, k, marks, context, log):
    """``fitted_family_<k>.csv`` and ``.png``: the fitted wave continued in the slope at
    its excess mass over ``bounds`` (the fitted material's Fig. 11)."""
    from ...plots.travelling import plot_family

    lo, hi = float(bounds[0]), float(bounds[1])

    def on_point(pt):  # the bar: where the slope is in the range
        context.report(round(1000 * (pt.parameter - lo) / (hi - lo)), 1000,
                       f"fitted wave {k} in the slope: "
                       f"{math.degrees(math.atan(pt.parameter)):.2f} deg")

    try:
        points, stopped = model.slope_family(wave, lo, hi, on_point=on_point)
    except (ConvergenceError, ParameterError, RuntimeError) as e:  # (SuperLU: singular)
        log(f"fitted wave {k}: no family in the slope ({e})")
        return []
    rows = []
    for slope, w in points:
        m = model.mesh.measures(w)
        rows.append({"slope": slope, "angle_deg": math.degrees(math.atan(slope)), **m,
                     "stable": "not computed"})
    log(f"fitted wave {k} in the slope at excess mass {rows[0]['excess_mass']:.5g}: "
        f"{len(rows)} waves, {rows[0]['angle_deg']:.2f}-{rows[-1]['angle_deg']:.2f} deg "
        f"(down: {stopped['down']}; up: {stopped['up']})")
    csv_path = write_csv(out / f"fitted_family_{k}.csv", list(rows[0]),
                         [list(r.values()) for r in rows])
    png = plot_family(rows, "slope", out / f"fitted_family_{k}.png",
                      f"fitted material: wave {k} in the slope at its excess mass", marks)
    return [csv_path, png]
