"""The ``calibrate`` kind: fit material parameters to measured tables
(:func:`~pft_fem.calibration.calibrate`), report, write the fitted material."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...calibration import (
    DATA_KINDS,
    PARAMETERS,
    DataError,
    calibrate,
    dataset_residuals,
    load_dataset,
)
from ...io import atomic_write
from ..results import RunContext, RunResult, write_csv
from ..schema import Case, CaseError, Key, suggest

KIND = "calibrate"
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
    },
}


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
        p = Path(d["file"])
        if not p.is_absolute() and case.path is not None:
            p = case.path.parent / p
        if not p.exists():
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: file not found: {p}")
        if p.is_dir():
            raise CaseError(f"{case.path}: [[calibrate.data]] #{i + 1}: {p} is a folder, not a "
                            "file")


def run(case: Case, out: Path, context: RunContext) -> RunResult:
    """Fit, report, fitted TOML, plots."""
    import tomli_w

    sec = case.section("calibrate")
    m0 = case.material()
    datasets = []
    for d in sec["data"]:
        p = Path(d["file"])
        if not p.is_absolute() and case.path is not None:
            p = case.path.parent / p
        try:
            datasets.append(load_dataset(p, d["kind"], m0))
        except DataError as e:
            raise CaseError(str(e)) from None
    bounds = {k: tuple(v) for k, v in sec["bounds"].items()}
    try:
        res = calibrate(datasets, free=sec["free"], material=m0, bounds=bounds, loss=sec["loss"],
                        f_scale=sec["f_scale"], absolute_sigma=sec["absolute_sigma"],
                        fluid_law=case.fluid_law())
    except ValueError as e:
        raise CaseError(f"{case.path}: {e}") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = [write_csv(out / "calibration.csv", ["parameter", "value", "stderr", "determined",
                                                 "start"],
                       [[p, res.values[p], res.stderr[p], p not in res.undetermined,
                         getattr(m0, p)] for p in res.free])]
    files.append(write_csv(out / "correlation.csv", ["parameter", *res.free],
                           [[p, *map(float, res.correlation[i])] for i, p in
                            enumerate(res.free)]))
    rows = []
    for d in datasets:
        r = dataset_residuals(d, res.material, res.fluid_law)
        lines = d.lines if d.kind != "stability" else np.concatenate(
            [d.lines[np.isfinite(d.columns["h_stop"])], d.lines[np.isfinite(d.columns["h_start"])]])
        for ln, x in zip(lines, r, strict=True):
            rows.append([Path(d.source).name, d.kind, int(ln), float(x)])
    files.append(write_csv(out / "residuals.csv", ["file", "kind", "line", "residual"], rows))
    toml_path = out / "fitted_material.toml"
    with atomic_write(toml_path, "w") as fh:
        fh.write(f"# fitted by pft calibrate from {case.path}\n")
        fh.write("# include it in a case file:  include = [\"" + toml_path.name + "\"]\n")
        fh.write(tomli_w.dumps({"material": res.material.as_dict()}))
    files.append(toml_path)
    from ...plots.calibration import plot_fits

    files.extend(plot_fits(res, out))
    lines = res.report() + [f"  fitted [material] block written to {toml_path}"]
    summary = {"values": res.values, "stderr": res.stderr, "undetermined": res.undetermined,
               "cost": res.cost}
    return RunResult("calibrate", out, files, lines, summary, res)
