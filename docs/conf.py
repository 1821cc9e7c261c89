"""Sphinx configuration of the grassmann_ssr site.

Build: ``sphinx-build -W --keep-going -b html docs build/html`` from the
repository root, with the ``docs`` extra installed. The pages stay Markdown
(MyST, with ``$...$`` / ``$$...$$`` mathematics), the API reference is
generated from the numpydoc docstrings, citations come from
``docs/references.bib``, and the local extension ``_ext/ssr_docs.py`` links
each proposition's ``Test:`` line to the source of the tests it names;
``_ext/ssr_source_links.py`` links each ``docs/<page>.md`` the text names to
that page.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from sphinx.errors import ConfigError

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
    "ssr_source_links",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
templates_path = ["_templates"]
# cited_tests/ is written by ssr_docs at every build (one page per test module).
# _mathjax/ holds the npm packages of the offline build, not pages. Sphinx
# applies these patterns to the static folders too: the offline build leaves
# out the MathJax font's SVG and Node forms (45 MB), which the CHTML output
# never loads. Listed for both builds, so that they share one environment.
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "_mathjax"] + [
    f"@mathjax/mathjax-newcm-font/{form}" for form in ("svg", "cjs", "mjs")
]

# --- MyST: the pages are Markdown; $...$ and $$...$$ (label) are LaTeX.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "attrs_inline"]
myst_dmath_double_inline = True
myst_heading_anchors = 3

# --- Mathematics: MathJax 4, from Sphinx's CDN by default (the site needs the
# network to typeset its formulas). The offline site (its command is in the
# README and in index.md, "Build this site"): SSR_DOCS_MATHJAX names an npm
# ``node_modules`` folder (absolute, or relative to the repository root) that
# holds the packages pinned in _mathjax/package.json, ``mathjax`` and its font
# ``@mathjax/mathjax-newcm-font``; ``npm ci --prefix docs/_mathjax`` makes
# docs/_mathjax/node_modules. Both are copied into _static, and MathJax is told
# to load its font from there instead of the CDN, so no page fetches anything.
_local_mathjax = os.environ.get("SSR_DOCS_MATHJAX")
html_static_path = ["_static"]
if _local_mathjax:
    # Sphinx reads this file from docs/: a relative path is taken from the
    # repository root, where the README's commands run.
    _modules = (DOCS.parent / _local_mathjax).resolve()
    _entry = _modules / "mathjax" / "tex-mml-chtml.js"
    _font = _modules / "@mathjax" / "mathjax-newcm-font" / "chtml"
    if not (_entry.is_file() and _font.is_dir()):
        raise ConfigError(
            f"SSR_DOCS_MATHJAX={_local_mathjax}: expected the npm packages mathjax and "
            "@mathjax/mathjax-newcm-font there (run `npm ci --prefix docs/_mathjax` and "
            "set SSR_DOCS_MATHJAX=docs/_mathjax/node_modules)"
        )
    _version = json.loads((_modules / "mathjax" / "package.json").read_text())["version"]
    if not _version.startswith("4."):
        raise ConfigError(f"SSR_DOCS_MATHJAX={_local_mathjax}: MathJax {_version}, need 4.x")
    html_static_path.append(str(_modules))
    mathjax_path = "mathjax/tex-mml-chtml.js"
    # [mathjax] is the folder of tex-mml-chtml.js; the font is its sibling.
    mathjax4_config = {"loader": {"paths": {"fonts": "[mathjax]/../@mathjax"}}}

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
