"""The built site, read offline: every formula typeset, no page a dead end.

These tests read a site that ``sphinx-build`` wrote with the offline MathJax
(the README's offline site command: ``SSR_DOCS_MATHJAX`` set), in the folder
that the environment variable ``SSR_SITE`` names. ``.ci/run`` builds it and
runs this module with ``SSR_SITE`` set; without it the tests skip. The browser
test opens a derivation page in headless Chromium (Debian's ``chromium``,
which ``.ci/run`` installs) with every host name unresolvable and every
connection sent to a closed local port, so nothing can come from the network,
and counts the formulas MathJax typeset.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import urlsplit

import pytest

ROOT = Path(__file__).resolve().parents[1]
SITE = Path(os.environ["SSR_SITE"]).resolve() if os.environ.get("SSR_SITE") else None
PINNED = json.loads((ROOT / "docs" / "_mathjax" / "package.json").read_text())["dependencies"]
#: The derivation page the browser opens: the one with the most formulas.
DERIVATION = "ssr.html"

pytestmark = pytest.mark.skipif(
    SITE is None, reason="no built site: set SSR_SITE to an offline build (.ci/run does)")


#: The elements whose attribute names a file the browser fetches (links: see _Page).
LOADS = {"script": "src", "img": "src", "source": "src", "iframe": "src"}


class _Page(HTMLParser):
    """The files a page loads, its inline scripts, and its text outside links and code."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.loads: list[str] = []
        self.inline_scripts: list[str] = []
        self.text: list[str] = []
        self.math = 0
        self._open: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if tag in LOADS and a.get(LOADS[tag]):
            self.loads.append(a[LOADS[tag]] or "")
        # a stylesheet, a preloaded font or script, an icon: all fetched by the browser
        if tag == "link" and a.get("href") and a.get("rel") not in ("canonical", "next",
                                                                    "prev", "index", "search"):
            self.loads.append(a["href"] or "")
        if "math" in (a.get("class") or "").split():
            self.math += 1
        if tag not in ("br", "img", "link", "meta", "input", "hr", "source", "wbr"):
            self._open.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if tag in self._open:
            while self._open.pop() != tag:
                pass

    def handle_data(self, data: str) -> None:
        if self._open and self._open[-1] == "script":
            self.inline_scripts.append(data)
        elif not {"a", "pre", "script", "style"} & set(self._open):
            self.text.append(data)


def _pages() -> list[Path]:
    assert SITE is not None
    pages = [p for p in sorted(SITE.rglob("*.html"))
             if not {"_static", "_sources", "_images"} & set(p.relative_to(SITE).parts)]
    assert len(pages) > 20, f"{SITE}: {len(pages)} pages, not a built site"
    return pages


def _parse(page: Path) -> _Page:
    parsed = _Page()
    parsed.feed(page.read_text(encoding="utf-8"))
    return parsed


def _remote(url: str) -> bool:
    parts = urlsplit(url)
    return bool(parts.scheme not in ("", "file") or parts.netloc)


def test_no_page_loads_anything_from_the_network() -> None:
    remote, missing = [], []
    for page in _pages():
        parsed = _parse(page)
        for url in parsed.loads:
            if url.startswith(("data:", "#")):
                continue
            if _remote(url):
                remote.append(f"{page.relative_to(SITE)}: {url}")
            elif not (page.parent / urlsplit(url).path).exists():
                missing.append(f"{page.relative_to(SITE)}: {url}")
        # An inline script names no server either (MathJax's configuration among them).
        remote += [f"{page.relative_to(SITE)}: inline script {m}" for s in parsed.inline_scripts
                   for m in re.findall(r"(?:https?:)?//[\w.-]+\.\w+/", s)]
    assert not remote, f"{len(remote)} remote loads, e.g. {remote[:3]}"
    assert not missing, f"{len(missing)} local files missing, e.g. {missing[:3]}"


def test_the_pages_load_the_pinned_mathjax_and_its_font_from_the_site() -> None:
    assert SITE is not None
    page = (SITE / DERIVATION).read_text(encoding="utf-8")
    assert re.search(r'<script[^>]+src="_static/mathjax/tex-mml-chtml\.js', page), (
        f"{DERIVATION} does not load the local MathJax (built without SSR_DOCS_MATHJAX?)")
    config = json.loads(re.search(r"window\.MathJax = (\{.*?\})\s*</script>", page, re.S)[1])
    fonts = config["loader"]["paths"]["fonts"]
    # [mathjax] is the folder of tex-mml-chtml.js; the font package lies under [fonts].
    font = (SITE / "_static" / fonts.replace("[mathjax]", "mathjax") / "mathjax-newcm-font")
    static = SITE / "_static"
    for package, folder in (("mathjax", static / "mathjax"),
                            ("@mathjax/mathjax-newcm-font", font)):
        meta = json.loads((folder / "package.json").read_text())
        assert (meta["name"], meta["version"]) == (package, PINNED[package]), folder
    # What the CHTML output loads at run time: its font's data, glyph files and web fonts,
    # and the speech rule engine of the accessibility extension (on by default).
    assert (font / "chtml.js").is_file()
    assert any((font / "chtml" / "woff2").glob("*.woff2"))
    assert any((font / "chtml" / "dynamic").glob("*.js"))
    assert (static / "mathjax" / "sre" / "speech-worker.js").is_file()


def test_no_page_names_a_source_path_as_plain_text() -> None:
    # docs/ssr.md on a page of the site is a link to that page (at the source, or by
    # _ext/ssr_source_links.py for docstrings and the studies' summaries); code keeps it.
    plain = []
    for page in _pages():
        text = " ".join(_parse(page).text)
        plain += [f"{page.relative_to(SITE)}: {m}"
                  for m in re.findall(r"docs/[\w/.-]*\.md\b", text)]
    assert not plain, f"{len(plain)} unlinked source paths, e.g. {plain[:5]}"


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(_chromium() is None and os.environ.get("CI") != "true",
                    reason="no chromium (Debian's package; .ci/run installs it)")
def test_a_derivation_page_typesets_every_formula_offline(tmp_path: Path) -> None:
    assert SITE is not None
    chromium = _chromium()
    assert chromium, "CI runs this test: chromium must be installed (.ci/run)"
    page = SITE / DERIVATION
    formulas = _parse(page).math
    assert formulas > 100, f"{DERIVATION}: {formulas} formulas, expected the derivations"
    cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
           f"--user-data-dir={tmp_path / 'profile'}",
           # no network: no host name resolves, and every connection goes to a closed port
           "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9",
           "--virtual-time-budget=60000", "--dump-dom", page.as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    dom = proc.stdout
    typeset = dom.count("<mjx-container")
    errors = dom.count("<mjx-merror")
    # What is left of TeX in the page once MathJax has run (outside scripts and the
    # hidden MathML that MathJax adds for screen readers).
    shown = re.sub(r"<script\b.*?</script>|<mjx-assistive-mml\b.*?</mjx-assistive-mml>", "",
                   dom, flags=re.S)
    raw = shown.count("\\(") + shown.count("\\[")
    assert (typeset, errors, raw) == (formulas, 0, 0), (
        f"{DERIVATION}: {typeset} of {formulas} formulas typeset, {errors} TeX errors, "
        f"{raw} raw delimiters left")
