"""Sphinx configuration of the grassmann_ssr site.

Build: ``sphinx-build -W --keep-going -b html docs build/html`` from the
repository root, with the ``docs`` extra installed. The pages stay Markdown
(MyST, with ``$...$`` / ``$$...$$`` mathematics), the API reference is
generated from the numpydoc docstrings, citations come from
``docs/references.bib``, and the local extension ``_ext/ssr_docs.py`` links
each proposition's ``Test:`` line to the source of the tests it names.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import grassmann_ssr

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))

project = "grassmann_ssr"
author = "grassmann_ssr developers"
copyright = "grassmann_ssr developers, BSD-3-Clause"
release = grassmann_ssr.__version__
version = release

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.extlinks",
    "sphinx.ext.mathjax",
    "sphinxcontrib.bibtex",
    "ssr_docs",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
templates_path = ["_templates"]
# cited_tests/ is written by ssr_docs at every build (one page per test module).
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# --- MyST: the pages are Markdown; $...$ and $$...$$ (label) are LaTeX.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "attrs_inline"]
myst_dmath_double_inline = True
myst_heading_anchors = 3

# --- Mathematics: MathJax (Sphinx's default, from its CDN). For a site read
# offline, SSR_DOCS_MATHJAX names a folder holding the npm package `mathjax`
# (tex-mml-chtml.js at its top) and the font package under
# fonts/mathjax-newcm-font/; it is copied into _static and used instead.
_local_mathjax = os.environ.get("SSR_DOCS_MATHJAX")
html_static_path = ["_static"]
if _local_mathjax:
    html_static_path.append(_local_mathjax)
    mathjax_path = "tex-mml-chtml.js"
    mathjax4_config = {"loader": {"paths": {"fonts": "[mathjax]/fonts"}}}

# --- API reference: one page per module, from the numpydoc docstrings.
autosummary_generate = True
autosummary_imported_members = False
# A module page lists exactly its __all__ (tests/test_public_api.py checks every name resolves).
autosummary_ignore_module_all = False
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

# The docstrings cite DOIs as :doi:`...`.
extlinks = {"doi": ("https://doi.org/%s", "doi:%s")}

# --- Citations: one bibliography for the site (bibliography.md).
bibtex_bibfiles = ["references.bib"]
bibtex_default_style = "plain"
bibtex_reference_style = "author_year"

# --- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"grassmann_ssr {release}"
html_theme_options = {
    "show_toc_level": 2,
    "header_links_before_dropdown": 5,
    "navigation_with_keys": False,
    "secondary_sidebar_items": ["page-toc", "sourcelink"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version", "theme-version"],
}
html_css_files = ["ssr.css"]
html_show_sourcelink = True
html_copy_source = True
