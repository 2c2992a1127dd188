"""Sphinx extension of the pft_fem site: pages generated from the package itself.

When the build starts it writes, under ``docs/_generated/`` (not in git):

* ``api.md``: an ``automodule`` for every module of ``pft_fem`` (found by walking the
  package, so a new module appears without editing the docs);
* ``cli.md``: ``pft --help`` of every command and ``pft keys`` of every kind;
* ``gallery/``: a page per shipped case (and per extra entry of ``docs/gallery.toml``)
  -- the case file, the command, what the run printed and every figure it made -- and
  an index with a thumbnail per case.  With ``pft_gallery_run = True`` (the default)
  each case is *run* on its short settings (``cases/short.toml``, those of ``pft
  reproduce --quick`` and of the tests; ``pft_fem.app.runner.run_case``, as ``pft run``
  does); a case whose file, settings and pft_fem version are unchanged since the last
  build is not run again.
  ``-D pft_gallery_run=0`` builds the pages without running anything (no figures).

It also gives the pages their numbers, so that none is typed by hand:

* ``{finding}`ID``` -- the value (with unit) of an entry of the findings registry
  ``cases/paper/findings.toml``; ``{finding}`ID:paper```, ``ID:verdict``, ``ID:answer``,
  ``ID:bare`` (no unit);
* ``{timing}`KEY``` -- a time measured by ``benchmarks/timings.py``
  (``benchmarks/results/timings.toml``);
* the directive ``{findings}`` with ``:topic:`` or ``:ids:`` -- the table of those
  findings (the paper's statement, the model's answer, the verdict, the command).

An unknown id is a warning, so a ``-W`` build fails on it.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pkgutil
import shutil
import time
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

DOCS = Path(__file__).resolve().parents[1]
ROOT = DOCS.parent
GEN = DOCS / "_generated"

# what each figure of a run shows (by file name), for the captions
CAPTIONS = {
    "profile.png": "rho(z) and v(z) of the steady profile, z_stat marked",
    "stability.png": "Fig. 6: h_stop and h_start vs angle",
    "flow_rule.png": "Fig. 7: Froude number vs h/h_stop, the paper's dashed line",
    "velocity_ratio.png": "Fig. 9: velocity ratio r = U_f/V_s vs h/h_stop",
    "static_layer.png": "Fig. 8 inset: z_stat vs h_stop, the experiment's fit",
    "velocity_profiles.png": "Fig. 8: velocity profiles at one slope",
    "wave.png": "Fig. 10b: h, z_stat and surface velocity of the final wave",
    "wave_history.png": "the wave at five times through the run",
    "timeseries.png": "front position and speed, height, width, excess mass, deposit",
    "spacetime.png": "x-t diagrams of the thickness and of the surface velocity",
    "rho.png": "the order parameter on the deformed domain (pyvista)",
    "sweep.png": "the sweep's outputs against its first axis",
    "spectrum.png": "leading eigenvalues of the travelling wave",
    "family.png": "the family of travelling waves",
    "map.png": "the fate of every point of the sweep, on two of its axes",
    "dispersion.png": "growth rate and phase speed of a disturbance of uniform flow vs k",
    "neutral.png": "Fig. 6 with the neutral depth of uniform flow (long surface waves)",
}
MAIN = ("wave.png", "flow_rule.png", "stability.png", "profile.png", "sweep.png",
        "velocity_ratio.png", "dispersion.png")


def _modules():
    import pft_fem

    names = ["pft_fem"]
    for m in pkgutil.walk_packages(pft_fem.__path__, "pft_fem."):
        if not m.name.endswith("__main__"):
            names.append(m.name)
    return sorted(names)


def write_api():
    import importlib

    lines = ["# API reference", "",
             "Every module of the package, from its docstrings. `import pft_fem` loads the "
             "physics (layers 0-4 of [the architecture](../architecture.md)); the plots, the "
             "case machinery and the CLI are imported on their own.", ""]
    for name in _modules():
        mod = importlib.import_module(name)
        is_pkg = hasattr(mod, "__path__")
        lines += [f"## `{name}`", "", "```{eval-rst}", f".. automodule:: {name}"]
        lines += ["   :no-members:"] if is_pkg or name == "pft_fem" else \
            ["   :members:", "   :exclude-members: __init__, __weakref__, __dict__"]
        lines += ["```", ""]
    _write(GEN / "api.md", "\n".join(lines))


def write_cli():
    from pft_fem.app.registry import SCHEMAS
    from pft_fem.cli import build_parser

    parser = build_parser()
    lines = ["# The command line and the case-file keys", "",
             "`pft --help`, the help of every command, and the keys of every kind of case "
             "as `pft keys KIND` prints them: defaults in TOML syntax, as "
             "`--set section.key=VALUE` takes them.", "", "## `pft`", "", "```text",
             parser.format_help().rstrip(), "```", ""]
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, p in sub.choices.items():
        lines += [f"## `pft {name}`", "", "```text", p.format_help().rstrip(), "```", ""]
    lines += ["## Keys of every kind", ""]
    for kind in sorted(SCHEMAS):
        lines += [f"### `{kind}`", "", "```toml", _capture(["keys", kind]).rstrip(), "```", ""]
    _write(GEN / "cli.md", "\n".join(lines))


def _capture(argv) -> str:
    from pft_fem.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(argv)
    return buf.getvalue()


def _write(path: Path, text: str):
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:  # unchanged files keep their time
        path.write_text(text)


def _header(path: Path) -> list:
    """The comment lines at the top of a case file (its description)."""
    out = []
    for line in path.read_text().splitlines():
        if not line.startswith("#"):
            break
        text = line.lstrip("# ").rstrip()
        if not text.startswith("pft "):  # the usage line: the page gives the command
            out.append(text)
    return out


def _key(entry, case_path: Path) -> str:
    import pft_fem
    from pft_fem.app.schema import read_toml

    raw = read_toml(case_path)  # includes resolved
    data = {"raw": raw, "set": entry.get("set", []), "version": pft_fem.__version__,
            "src": sorted(str(p.stat().st_mtime_ns) for p in (ROOT / "pft_fem").rglob("*.py"))}
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()


def _run(entry, case_path: Path, folder: Path, log):
    """Run one gallery case into ``folder`` (cached by its key); its printed lines."""
    from pft_fem.app.runner import load_case, run_case

    key = _key(entry, case_path)
    stamp = folder / ".gallery.json"
    if stamp.exists():
        old = json.loads(stamp.read_text())
        if old.get("key") == key:
            return old["lines"], old["seconds"], True
    if folder.exists():
        shutil.rmtree(folder)
    case = load_case(case_path, entry.get("set", []))
    t0 = time.perf_counter()
    opts = {"workers": 1} if case.kind == "sweep" else {}
    res = run_case(case, folder, command="sphinx-build (docs/_ext/pft_docs.py, the gallery)",
                   **opts)
    seconds = time.perf_counter() - t0
    log(f"gallery: {case_path.relative_to(ROOT)} ran in {seconds:.1f} s")
    stamp.write_text(json.dumps({"key": key, "lines": res.lines, "seconds": seconds}))
    return res.lines, seconds, False


def _page(entry, case_path: Path, folder: Path, ran, lines, seconds):
    from pft_fem.app.runner import load_case

    rel = case_path.relative_to(ROOT)
    case = load_case(case_path)
    title = entry.get("title") or case.data.get("name") or case_path.stem
    sets = entry.get("set", [])
    cmd = f"pft run {rel}" + "".join(f" --set '{s}'" for s in sets)
    out = [f"# {title}", "", "\n".join(_header(case_path)), "",
           f"Kind `{case.kind}`, case file `{rel}`:", "", "```toml",
           case_path.read_text().rstrip(), "```", ""]
    if sets:
        out += ["The figures below were made on short settings (the gallery builds in "
                "minutes):", ""]
    out += ["```bash", cmd, "```", ""]
    if not ran:
        if entry.get("run", True):
            out += ["*This build did not run the case (`pft_gallery_run = 0`): no "
                    "figures.*", ""]
        return out
    out += [f"It ran in {seconds:.1f} s and printed:", "", "```text", *lines, "```", ""]
    for png in sorted(folder.glob("*.png"), key=lambda p: (p.name not in MAIN, p.name)):
        cap = CAPTIONS.get(png.name, png.stem.replace("_", " "))
        out += [f"```{{figure}} {folder.name}/{png.name}", f":alt: {cap}", "", f"`{png.name}`: "
                f"{cap}", "```", ""]
    files = sorted(p.name for p in folder.iterdir() if not p.name.startswith("."))
    out += ["Files of the run: " + ", ".join(f"`{f}`" for f in files if not f.endswith(
        ".vtu")) + (" and the VTU files of the series." if any(
            f.endswith(".vtu") for f in files) else "."), ""]
    return out


def gallery_entries():
    """Every shipped case with its short settings (``cases/short.toml``, the settings
    ``pft reproduce --quick`` and the tests run too; a case without an entry there gets
    ``{"file": ..., "run": False}``) and what ``docs/gallery.toml`` says of its page
    (``figure``, ``title``), then the extra entries of ``docs/gallery.toml`` (with an
    ``id``: a variant of a case, its ``set`` applied after the case's short settings)."""
    from pft_fem.app.manifest import read_short_settings
    from pft_fem.app.schema import read_toml

    spec = tomllib.loads((DOCS / "gallery.toml").read_text())
    short = read_short_settings(ROOT / "cases" / "short.toml")
    pages = {e["file"]: e for e in spec.get("case", []) if "id" not in e}
    out = []
    for path in sorted((ROOT / "cases").rglob("*.toml")):
        if "kind" not in read_toml(path):  # (with its includes merged)
            continue  # the figure manifest, the short settings
        rel = path.relative_to(ROOT / "cases").as_posix()
        if rel not in short:
            out.append({"file": rel, "run": False})
            continue
        out.append({**pages.get(rel, {}), "file": rel, "set": short[rel]})
    for e in spec.get("case", []):
        if "id" in e:
            out.append({**e, "set": short.get(e["file"], []) + e.get("set", [])})
    return out


def write_gallery(run: bool, log, warn):
    gdir = GEN / "gallery"
    index = ["# Gallery of the shipped cases", "",
             "Every case file shipped in `cases/`, run when this site was built (on the short "
             "settings each page gives), with the figures it made. `pft run CASE` makes the "
             "same files; the full settings are the case files themselves.", ""]
    toc = []
    for entry in gallery_entries():
        case_path = ROOT / "cases" / entry["file"]
        cid = entry.get("id") or str(Path(entry["file"]).with_suffix("")).replace("/", "_")
        folder = gdir / cid
        ran = run and entry.get("run", True)
        lines, seconds = [], 0.0
        if ran:
            try:
                lines, seconds, _ = _run(entry, case_path, folder, log)
            except Exception as e:  # the page says so; the warning fails a -W build
                warn(f"gallery: cases/{entry['file']} failed: {type(e).__name__}: {e}")
                lines = [f"FAILED: {type(e).__name__}: {e}"]
        page = _page(entry, case_path, folder, ran, lines, seconds)
        if run and not ran:
            page += ["*Not run in the gallery: it has no short settings in "
                     "`cases/short.toml`.*", ""]
        _write(gdir / f"{cid}.md", "\n".join(page))
        toc.append(cid)
        main = _thumbnail(entry, folder) if ran else None
        index += [f"### [{entry.get('title') or _name(case_path)}]({cid}.md)", "",
                  f"`cases/{entry['file']}`", ""]
        if main is not None:
            index += [f"```{{image}} {cid}/{main.name}", ":width: 420px",
                      f":target: {cid}.html", "```", ""]
    index += ["```{toctree}", ":hidden:", "", *toc, "```", ""]
    _write(gdir / "index.md", "\n".join(index))


def _thumbnail(entry, folder: Path):
    """The figure of a case's gallery entry: its ``figure``, else the first of MAIN, else
    the first PNG."""
    names = [entry["figure"]] if "figure" in entry else []
    for name in [*names, *MAIN]:
        if (folder / name).exists():
            return folder / name
    return next(iter(sorted(folder.glob("*.png"))), None)


def _name(case_path):
    return tomllib.loads(case_path.read_text()).get("name") or case_path.stem


def _generate(app):
    import os

    os.environ.setdefault("MPLBACKEND", "Agg")
    from sphinx.util import logging

    logger = logging.getLogger(__name__)
    write_api()
    write_cli()
    run = app.config.pft_gallery_run
    if isinstance(run, str):  # -D pft_gallery_run=0 gives a string
        run = run.strip().lower() not in ("0", "false", "no", "off", "")
    write_gallery(bool(run), logger.info, logger.warning)


def _repair_docstring(app, what, name, obj, options, lines):
    """A docstring that is not a raw string but holds ``\\rho`` or ``\\frac`` has a
    carriage return or a form feed in it, which splits its lines: read it again with
    the backslash put back.  (Such docstrings should be raw strings: the fix belongs in
    the module; this keeps the page right until then.)"""
    from sphinx.util.docstrings import prepare_docstring

    doc = getattr(obj, "__doc__", None)
    if isinstance(doc, str) and ("\r" in doc or "\x0c" in doc):
        lines[:] = prepare_docstring(doc.replace("\r", "\\r").replace("\x0c", "\\f"))


def _registry():
    from pft_fem.app import findings

    return {f.id: f for f in findings.load_findings()}


def _timings():
    from pft_fem.app import findings

    return findings.read_timings()


def _problem(inliner, lineno, rawtext, msg):
    from docutils import nodes

    report = inliner.reporter.warning(msg, line=lineno)
    return [nodes.problematic(rawtext, rawtext)], [report]


def finding_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    """``{finding}`ID[:what]```: the registry's value of ID."""
    from docutils import nodes

    fid, _, what = text.strip().partition(":")
    try:
        entries = _registry()
        if fid not in entries:
            from pft_fem.app.schema import suggest

            return _problem(inliner, lineno, rawtext, f"no finding {fid!r} in the registry"
                            f"{suggest(fid, entries)}")
        shown = entries[fid].shown(what or "value")
    except Exception as e:  # a bad registry: the build says why
        return _problem(inliner, lineno, rawtext, f"finding {text!r}: {e}")
    return [nodes.inline(rawtext, shown, classes=["pft-finding"])], []


def timing_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    """``{timing}`KEY```: the time of KEY measured by benchmarks/timings.py."""
    from docutils import nodes

    from pft_fem.app.findings import timing_text

    try:
        shown = timing_text(_timings(), text.strip())
    except Exception as e:
        return _problem(inliner, lineno, rawtext, f"timing {text!r}: {e}")
    return [nodes.inline(rawtext, shown, classes=["pft-timing"])], []


def _findings_directive():
    from docutils.parsers.rst import directives
    from docutils.statemachine import StringList
    from sphinx.util.docutils import SphinxDirective

    class FindingsTable(SphinxDirective):
        """A table of the registry's findings of a ``:topic:`` or of ``:ids:``."""

        option_spec = {"topic": directives.unchanged, "ids": directives.unchanged,
                       "no-command": directives.flag}

        def run(self):
            from pft_fem.app import findings

            entries = findings.load_findings()
            ids = self.options.get("ids", "").split() or None
            try:
                text = findings.findings_table(entries, ids=ids,
                                               topic=self.options.get("topic"),
                                               command="no-command" not in self.options)
            except Exception as e:
                return [self.state.document.reporter.warning(str(e), line=self.lineno)]
            node = __import__("docutils").nodes.container()
            self.state.nested_parse(StringList(text.splitlines()), self.content_offset, node)
            return node.children

    return FindingsTable


def setup(app):
    app.add_config_value("pft_gallery_run", True, "env", [bool, int])
    app.add_role("finding", finding_role)
    app.add_role("timing", timing_role)
    app.add_directive("findings", _findings_directive())
    app.connect("builder-inited", _generate)
    app.connect("autodoc-process-docstring", _repair_docstring)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
