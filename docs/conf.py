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


def _warn_unresolved_project_reference(app, env, node, contnode):
    """Make a reference from a hand-written page to this project's code that resolves nowhere a warning (an error under -W).

    The pages point at the code through ``{py:meth}`` & co. instead of line numbers; this makes ``make doc``
    fail when a referenced function is renamed or moved, instead of rendering a dead name. (The API page,
    generated from the docstrings, is left to Sphinx's defaults.)
    """
    target = node.get("reftarget", "").lstrip("~.")
    if env.docname != "api" and node.get("refdomain") == "py" and target.startswith(("sb3_qtopt.", "excavation_env.")):
        from sphinx.util import logging

        logging.getLogger(__name__).warning("unresolved reference to %s", target, location=node)
    return None


def setup(app):
    app.connect("missing-reference", _warn_unresolved_project_reference)
