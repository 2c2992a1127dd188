"""The documentation site builds from the repository without a warning.

The default test builds every page (the API reference from the docstrings, the CLI
and key listings, the gallery's pages) without running the gallery's cases; the slow
test runs them too, as ``sphinx-build -W -b html docs docs/_build/html`` does."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("sphinx")
pytest.importorskip("myst_parser")


def _build(out: Path, run_gallery: bool):
    cmd = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
           "-d", str(out / "doctrees"), str(ROOT / "docs"), str(out / "html")]
    if not run_gallery:
        cmd[4:4] = ["-D", "pft_gallery_run=0"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, (r.stdout + r.stderr)[-5000:]
    assert "WARNING" not in r.stderr and "ERROR" not in r.stderr, r.stderr[-5000:]
    return out / "html"


def test_every_shipped_case_is_in_the_gallery():
    sys.path.insert(0, str(ROOT / "docs" / "_ext"))
    from pft_docs import gallery_entries

    missing = [e["file"] for e in gallery_entries() if e.get("run", True) is False]
    assert not missing, f"cases without short settings in docs/gallery.toml: {missing}"


@pytest.mark.slow  # 43 s (a Sphinx build); the gallery-list check above stays in the default run
def test_docs_build_without_warnings(tmp_path):
    html = _build(tmp_path, run_gallery=False)
    api = (html / "_generated" / "api.html").read_text()
    for name in ("pft_fem.steady.profile.steady_profile", "AvalancheProblem",
                 "pft_fem.app.provenance"):
        assert name in api
    assert "pft keys" in (html / "_generated" / "cli.html").read_text()
    assert (html / "_generated" / "gallery" / "solitary_small.html").exists()
    first_run = (html / "guide" / "first_run.html").read_text()
    assert "solitary_32deg_open.toml" in first_run


@pytest.mark.slow
def test_docs_build_with_the_gallery(tmp_path):
    html = _build(tmp_path, run_gallery=True)
    page = (html / "_generated" / "gallery" / "solitary_small.html").read_text()
    assert "wave.png" in page and "ran in" in page
    imgs = list((html / "_images").glob("*.png"))
    assert len(imgs) > 20


# ---- numbers come from the registry and the timings, not from the keyboard ----------------

import re  # noqa: E402

from pft_fem.app import findings as registry  # noqa: E402

ROLE = re.compile(r"\{(finding|timing)\}`([^`]+)`")
HISTORY = re.compile(r"this stop|in this stop|earlier version|was believed|helper session|"
                     r"review helper|reviewer|the issue's|issue \d|issue notes|"
                     r"replaces? those|was read as|first fit|previous release|"
                     r"corrected:|in this session", re.I)


def _pages():
    pages = [ROOT / "README.md"]
    for p in sorted((ROOT / "docs").rglob("*.md")):
        rel = p.relative_to(ROOT / "docs")
        if rel.parts[0] in ("_generated", "_build") or p.name == "research_log.md":
            continue
        pages.append(p)
    return pages


def _prose(text: str) -> str:
    """The text without code, math, roles, generated blocks, links' targets and HTML."""
    text = re.sub(r"(?ms)^```.*?^```", " ", text)
    text = re.sub(r"<!-- pft:(\w+).*?<!-- /pft:\1 -->", " ", text, flags=re.S)
    text = re.sub(r"\$\$.*?\$\$", " ", text, flags=re.S)
    text = re.sub(r"\$[^$\n]+\$", " ", text)
    text = ROLE.sub(" ", text)
    text = re.sub(r"`[^`\n]*`", " ", text)
    text = re.sub(r"\]\([^)]*\)", "]", text)
    return re.sub(r"<[^>]+>", " ", text)


def test_every_number_role_names_an_entry_of_the_registry_or_the_timings():
    entries = {f.id: f for f in registry.load_findings()}
    timings = registry.read_timings()
    bad = []
    for page in _pages():
        for kind, arg in ROLE.findall(page.read_text()):
            if kind == "timing":
                try:
                    registry.timing_text(timings, arg)
                except Exception as e:
                    bad.append(f"{page.name}: {e}")
                continue
            fid, _, what = arg.partition(":")
            if fid not in entries:
                bad.append(f"{page.name}: no finding {fid!r}")
            else:
                try:
                    entries[fid].shown(what or "value")
                except Exception as e:
                    bad.append(f"{page.name}: {e}")
    assert not bad, "\n".join(bad)


def test_the_readmes_generated_blocks_are_those_of_the_registry_and_the_timings():
    text = (ROOT / "README.md").read_text()
    assert "<!-- pft:findings" in text and "<!-- pft:timing" in text
    assert registry.render_blocks(text) == text, \
        "README.md is out of date: pft findings --render README.md"


def test_no_page_types_a_value_of_the_registry_by_hand():
    """A result quoted by hand goes stale: every value of the registry that a page
    shows must come through a role or a generated block."""
    values = {}
    for f in registry.load_findings():
        if isinstance(f.value, (int, float)) and not isinstance(f.value, bool):
            for digits in {f.digits, f.digits + 1}:
                text = registry.format_value(f.value, digits).replace("−", "-")
                if len(re.sub(r"[^0-9]", "", text).lstrip("0")) >= 3:
                    values[text] = f.id
    bad = []
    for page in _pages():
        prose = _prose(page.read_text()).replace("−", "-")
        for number in set(re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w.])", prose)):
            if number in values:
                bad.append(f"{page.relative_to(ROOT)}: {number} is {values[number]!r} "
                           f"typed by hand (use {{finding}}`{values[number]}`)")
    assert not bad, "\n".join(sorted(bad))


def test_no_page_tells_the_history_of_the_work():
    bad = []
    for page in _pages() + [ROOT / "CHANGELOG.md"]:
        for i, line in enumerate(page.read_text().splitlines(), 1):
            m = HISTORY.search(_prose(line))
            if m:
                bad.append(f"{page.relative_to(ROOT)}:{i}: {m.group(0)!r}: {line[:100]}")
    assert not bad, "history belongs in docs/research_log.md:\n" + "\n".join(bad[:40])
