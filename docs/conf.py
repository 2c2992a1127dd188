"""Sphinx configuration of the pft_fem documentation site.

Build:  sphinx-build -W -b html docs docs/_build/html   (or: python docs/build.py)
Without running the gallery's cases:  add  -D pft_gallery_run=0
"""

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the package of this clone
sys.path.insert(0, str(HERE / "_ext"))

import pft_fem  # noqa: E402

project = "pft_fem"
author = "pft_fem developers"
copyright = "pft_fem developers, MIT license"
release = version = pft_fem.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "pft_docs",
]
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build", "figures/README*"]
myst_heading_anchors = 3
myst_enable_extensions = ["dollarmath"]
suppress_warnings = ["myst.header"]

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": False}
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_ivar = True

html_theme = "furo" if __import__("importlib").util.find_spec("furo") else "alabaster"
html_title = f"pft_fem {release}"
