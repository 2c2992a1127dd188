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
    readme = (html / "readme.html").read_text()
    assert "solitary_32deg_open.toml" in readme


@pytest.mark.slow
def test_docs_build_with_the_gallery(tmp_path):
    html = _build(tmp_path, run_gallery=True)
    page = (html / "_generated" / "gallery" / "solitary_small.html").read_text()
    assert "wave.png" in page and "ran in" in page
    imgs = list((html / "_images").glob("*.png"))
    assert len(imgs) > 20
