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
    {"params", "laws", "io", "threads", "buildinfo"},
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


def test_material_ranges_and_calibration_bounds_come_from_one_declaration():
    from pft_fem import Material, ParameterError, Scales
    from pft_fem.app.registry import SCHEMAS
    from pft_fem.calibration import DEFAULT_BOUNDS, PARAMETERS
    from pft_fem.params import SoftGrainLaw

    spec = Material.specs()
    numeric = {k: v for k, v in spec.items() if v[0].kind == "float"}
    assert PARAMETERS == tuple(numeric) + tuple(Scales.specs()) + tuple(SoftGrainLaw.specs())
    choices = [k for k in spec if k not in numeric]
    assert choices == ["mixing"] and spec["mixing"][0].fit is None  # a choice, not fitted
    key = SCHEMAS["steady"]["material"]["mixing"]
    assert key.default == spec["mixing"][1] and tuple(key.choices) == spec["mixing"][0].choices
    for name, (s, default) in {**Scales.specs(), **SoftGrainLaw.specs()}.items():
        lo, hi = DEFAULT_BOUNDS[name]
        assert s.low <= lo < hi <= s.high
        assert lo <= default <= hi
    for name, (s, default) in numeric.items():
        key = SCHEMAS["steady"]["material"][name]
        assert (key.default, key.low, key.high, key.low_open, key.high_open) == (
            default, s.low, s.high, s.low_open, s.high_open)
        lo, hi = DEFAULT_BOUNDS[name]
        assert s.low <= lo < hi <= s.high
        with pytest.raises(ParameterError, match=name):
            Material(**{name: s.low - 1.0})


def test_no_module_outside_app_imports_from_app():
    """The physics, plots and file formats never reach into the case machinery (the CLI,
    above it, may)."""
    graph = _imports(_modules())
    bad = [f"{m} -> {t}" for m, targets in graph.items() for t in targets
           if t.startswith("pft_fem.app") and not m.startswith("pft_fem.app")
           and m not in ("pft_fem.cli", "pft_fem.__main__")]
    assert not bad, bad


def _private_imports(path: Path):
    """``(line, name)`` of every name starting with ``_`` that ``path`` imports from
    pft_fem (``from pft_fem.x import _y``, ``import pft_fem._x``, ``pft_fem.x._y``)."""
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pft_fem"):
            mod_parts = node.module.split(".")
            found += [(node.lineno, f"{node.module}.{a.name}") for a in node.names
                      if a.name.startswith("_") and a.name != "__version__"]
            found += [(node.lineno, node.module) for p in mod_parts[1:] if p.startswith("_")]
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("pft_fem")
                      and any(p.startswith("_") for p in a.name.split(".")[1:])]
    bound = {}  # local name -> what of pft_fem it is bound to
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pft_fem"):
            bound.update({a.asname or a.name: f"{node.module}.{a.name}" for a in node.names})
        elif isinstance(node, ast.Import):
            bound.update({a.asname: a.name for a in node.names
                          if a.name.startswith("pft_fem") and a.asname})
    for node in ast.walk(tree):  # module._name, Class._name
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in bound and node.attr.startswith("_")
                and not node.attr.startswith("__")):
            found.append((node.lineno, f"{bound[node.value.id]}.{node.attr}"))
    return found


def test_no_test_or_benchmark_imports_a_private_name():
    bad = []
    for folder in ("tests", "benchmarks"):
        for p in sorted((ROOT / folder).rglob("*.py")):
            bad += [f"{p.relative_to(ROOT)}:{line} {name}" for line, name in _private_imports(p)]
    assert not bad, bad


def test_the_private_import_check_finds_what_it_looks_for(tmp_path):
    p = tmp_path / "t.py"
    p.write_text("from pft_fem.app.kinds.avalanche import _options, run\n"
                 "import pft_fem._gitinfo\nfrom pft_fem import __version__\n"
                 "from pft_fem.app import builder as b\nb._wave_start(1)\nb.__doc__\n")
    assert sorted(n for _, n in _private_imports(p)) == [
        "pft_fem._gitinfo", "pft_fem.app.builder._wave_start",
        "pft_fem.app.kinds.avalanche._options"]
