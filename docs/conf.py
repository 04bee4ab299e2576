"""Sphinx configuration of the sb3-ve documentation (``tox -e docs`` builds it with warnings as errors)."""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))

import sb3_ve  # noqa: E402  (the installed package: autodoc documents what users import)

project = "sb3-ve"
author = "sb3-ve contributors"
copyright = "sb3-ve contributors"
version = release = sb3_ve.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sb3ve_docs",  # docs/_ext: the {source} role, the results page, the public-API completeness check
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", ".gitignore"]
templates_path: list[str] = []

# Markdown pages (method.md): $...$ maths, definition lists, heading anchors for cross-page links
myst_enable_extensions = ["dollarmath", "deflist", "colon_fence"]
myst_heading_anchors = 3

# autodoc: docstrings are Sphinx field lists (":param x:"), like SB3's; type hints go into the
# parameter descriptions so that the long signatures of VESAC and the buffer stay readable
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autodoc_default_options = {"show-inheritance": True}
autoclass_content = "class"

try:
    import sphinx_rtd_theme  # noqa: F401

    html_theme = "sphinx_rtd_theme"
except ImportError:  # the docs extra installs it; fall back to Sphinx's own theme
    html_theme = "alabaster"
html_title = f"sb3-ve {release}"
html_static_path = ["_static"]
html_css_files = ["custom.css"]  # table cells wrap
