"""The layout of docs/architecture.md holds: imports point one way, the package
loads no application code, functions stay short, and defaults exist once."""

import ast
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "pft_fem"

# the layers, lowest first; a module may import only from its own layer or below
LAYERS = [
    {"params", "laws", "io", "threads"},
    {"fem"},
    {"nonlinear"},
    {"steady"},
    {"avalanche", "calibration", "travelling", "dispersion"},
    {"plots"},
    {"app"},
    {"cli", "__main__"},
]


def _modules():
    mods = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _imports(mods):
    graph = {m: set() for m in mods}
    for m, p in mods.items():
        pkg = m if p.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(p.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                    t = ".".join(base + ([node.module] if node.module else []))
                else:
                    t = node.module or ""
                targets = [t] + [f"{t}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            for t in targets:
                if t in mods and t != m and not t.startswith(m + "."):
                    graph[m].add(t)
    return graph


def _layer(mod):
    top = mod.split(".")[1] if "." in mod else "__init__"
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    return None


def test_no_import_cycle():
    graph = _imports(_modules())
    state = {}

    def visit(v, path):
        state[v] = 1
        for w in graph[v]:
            if state.get(w) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path + [v, w]))
            if w not in state:
                visit(w, path + [v])
        state[v] = 2

    for v in graph:
        if v not in state:
            visit(v, [])


def test_imports_point_down_the_layers():
    graph = _imports(_modules())
    bad = []
    for m, targets in graph.items():
        lm = _layer(m)
        if lm is None:
            continue
        for t in targets:
            lt = _layer(t)
            if lt is not None and lt > lm:
                bad.append(f"{m} -> {t}")
    assert not bad, bad


def test_importing_the_package_loads_no_application_code():
    code = ("import sys, pft_fem\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in "
            "('matplotlib', 'pyvista', 'dask', 'tqdm', 'vtk', 'vtkmodules') "
            "or m.startswith('pft_fem.app') or m in ('pft_fem.cli', 'pft_fem.plots')]\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "", out


def test_no_function_longer_than_80_lines():
    long = []
    for p in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > 80:
                    long.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_stepper_api_defaults_equal_the_case_defaults():
    """The [time] section of an avalanche case is derived from StepperOptions, and a
    TimeStepper built with no options runs with exactly those values."""
    import numpy as np

    from pft_fem import Material, StepperOptions
    from pft_fem.app.registry import SCHEMAS
    from pft_fem.avalanche import AvalancheProblem, AvalancheState, TimeStepper, structured_mesh

    keys = SCHEMAS["avalanche"]["time"]
    ref = structured_mesh(4.0, 4, 2)
    prob = AvalancheProblem(ref, 0.633, Material())
    ts = TimeStepper(prob, AvalancheState(0.0, np.ones(ref.N), np.full(ref.ncol, 6.0)))
    for f in dataclasses.fields(StepperOptions):
        assert keys[f.name].default == getattr(ts.options, f.name), f.name
    assert set(keys) - {f.name for f in dataclasses.fields(StepperOptions)} == {"t_end"}
    assert ts.dt == keys["dt"].default and ts.scheme.name == keys["scheme"].default


def test_wave_mesh_defaults_equal_the_case_defaults():
    """The [wave_model] mesh keys of a calibrate case have WaveMesh's defaults."""
    import inspect

    from pft_fem.app.registry import SCHEMAS
    from pft_fem.travelling.targets import WaveMesh, WaveModel

    keys = SCHEMAS["calibrate"]["wave_model"]
    for f in dataclasses.fields(WaveMesh):
        assert keys[f.name].default == getattr(WaveMesh(), f.name), f.name
    assert keys["arclength_points"].default == inspect.signature(
        WaveModel).parameters["arclength_points"].default


def test_material_ranges_and_calibration_bounds_come_from_one_declaration():
    from pft_fem import Material, ParameterError, Scales
    from pft_fem.app.registry import SCHEMAS
    from pft_fem.calibration import DEFAULT_BOUNDS, PARAMETERS
    from pft_fem.params import SoftGrainLaw

    spec = Material.specs()
    assert PARAMETERS == tuple(spec) + tuple(Scales.specs()) + tuple(SoftGrainLaw.specs())
    for name, (s, default) in {**Scales.specs(), **SoftGrainLaw.specs()}.items():
        lo, hi = DEFAULT_BOUNDS[name]
        assert s.low <= lo < hi <= s.high
        assert lo <= default <= hi
    for name, (s, default) in spec.items():
        key = SCHEMAS["steady"]["material"][name]
        assert (key.default, key.low, key.high, key.low_open, key.high_open) == (
            default, s.low, s.high, s.low_open, s.high_open)
        lo, hi = DEFAULT_BOUNDS[name]
        assert s.low <= lo < hi <= s.high
        with pytest.raises(ParameterError, match=name):
            Material(**{name: s.low - 1.0})
