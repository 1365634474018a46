"""Sphinx configuration (MyST Markdown pages, autodoc API reference), in the style of rl-zoo3 / sb3-contrib."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))

from sb3_qtopt.version import __version__

project = "sb3-qtopt"
copyright = "2026, sb3-qtopt contributors"
author = "sb3-qtopt contributors"
version = release = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
]
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3
source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
master_doc = "index"
exclude_patterns = ["_build", "results/*.csv"]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_default_options = {"members": True, "show-inheritance": True}
html_theme = "sphinx_rtd_theme"
html_static_path = ["_static"]
suppress_warnings = ["myst.xref_missing"]
