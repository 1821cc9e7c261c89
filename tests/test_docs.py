"""Every numbered proposition in docs/ names a test, and every named test exists.

A proposition starts a line as ``**Proposition G3 (title).**`` or as a
heading ``### Proposition G3 ...``. Before the next proposition there must be
a line ``Test: tests/test_x.py::test_name[, tests/...::...]``.

The pages cite ``docs/references.bib`` with MyST roles (``{cite:p}`key```):
every key cited exists there, and every entry there is cited.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
PROP_RE = re.compile(r"^\s*(?:#{1,6}\s*|\*\*)Proposition\s+([A-Z]{1,2}\d+)\b")
TEST_LINE_RE = re.compile(r"^\s*\**Tests?:?\**:?\s*(.+)$")
REF_RE = re.compile(r"(tests/[\w/]+\.py)::(\w+)")


def _propositions(path: Path) -> list[tuple[str, list[tuple[str, str]]]]:
    """(label, [(file, test), ...]) for each proposition of one document."""
    props: list[tuple[str, list[tuple[str, str]]]] = []
    for line in path.read_text(encoding="utf-8").splitlines():
        m = PROP_RE.match(line)
        if m:
            props.append((m.group(1), []))
            continue
        t = TEST_LINE_RE.match(line)
        if t and props:
            props[-1][1].extend(REF_RE.findall(t.group(1)))
    return props


def _test_names(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name.startswith(
            "test"
        ):
            names.add(node.name)
    return names


ALL = [(doc.name, label, refs) for doc in DOCS for label, refs in _propositions(doc)]


def test_docs_have_propositions() -> None:
    # The derivation documents exist and number their claims.
    assert DOCS, "docs/*.md not found"
    assert len(ALL) >= 10, f"expected the docs to state propositions, found {len(ALL)}"


@pytest.mark.parametrize(("doc", "label", "refs"), ALL, ids=[f"{d}:{lab}" for d, lab, _ in ALL])
def test_proposition_names_an_existing_test(doc: str, label: str, refs) -> None:
    assert refs, f"{doc}: Proposition {label} names no test (expected a 'Test: tests/...' line)"
    for file, name in refs:
        path = ROOT / file
        assert path.is_file(), f"{doc}: Proposition {label} cites missing file {file}"
        assert name in _test_names(path), (
            f"{doc}: Proposition {label} cites {file}::{name}, which does not exist"
        )


def test_proposition_labels_are_unique() -> None:
    labels = [label for _, label, _ in ALL]
    dupes = sorted({lab for lab in labels if labels.count(lab) > 1})
    assert not dupes, f"duplicate proposition labels: {dupes}"


CITE_RE = re.compile(r"\{cite(?::\w+)?\}`([^`]+)`")
BIB = ROOT / "docs" / "references.bib"
BIB_KEY_RE = re.compile(r"^@\w+\{\s*([^,\s]+)\s*,", re.MULTILINE)
GENERATED = ("cited_tests", "_build", "generated")


def _cited_keys() -> dict[str, set[str]]:
    """Key -> pages citing it, over every Markdown page of docs/ (not generated ones)."""
    keys: dict[str, set[str]] = {}
    for page in sorted((ROOT / "docs").rglob("*.md")):
        if any(part in GENERATED for part in page.relative_to(ROOT / "docs").parts):
            continue
        for targets in CITE_RE.findall(page.read_text(encoding="utf-8")):
            # sphinxcontrib-bibtex's "{pre}key{post}": drop the braces' texts
            # (which may hold commas) before splitting the keys.
            for key in re.sub(r"\{[^{}]*\}", "", targets).split(","):
                keys.setdefault(key.strip(), set()).add(page.name)
    return keys


def test_citations_resolve_and_every_entry_is_cited() -> None:
    bib = set(BIB_KEY_RE.findall((ROOT / "docs" / "references.bib").read_text(encoding="utf-8")))
    cited = _cited_keys()
    assert cited, "the docs cite nothing from references.bib"
    unknown = {k: sorted(v) for k, v in cited.items() if k not in bib}
    assert not unknown, f"cited keys missing from docs/references.bib: {unknown}"
    uncited = sorted(bib - set(cited))
    assert not uncited, f"entries of docs/references.bib that no page cites: {uncited}"


DOCS_AND_README = [ROOT / "README.md", *DOCS]
# A path of the repository as the docs write it: docs/..., experiments/..., tests/...
REPO_PATH_RE = re.compile(r"(?<![\w/.-])((?:docs|experiments|tests|grassmann_ssr|benchmarks)"
                          r"/[\w/.-]*\w)")
MD_NAME_RE = re.compile(r"(?<![\w/.-])([\w-]+\.md)\b")
#: Files the docs name that a run writes, not files of the repository (a study's summary;
#: the mutation run's list of survivors, in its scratch folder).
OUTPUT_NAMES = {"summary.md", "survivors.md"}
#: Folders the docs name that a documented command makes (``npm ci --prefix docs/_mathjax``
#: for the offline site), not folders of the repository.
MADE_PATHS = {"docs/_mathjax/node_modules"}


def test_docs_cite_only_the_repositorys_own_files() -> None:
    missing = []
    for doc in DOCS_AND_README:
        text = doc.read_text(encoding="utf-8")
        for path in REPO_PATH_RE.findall(text):
            if not (ROOT / path).exists() and path not in MADE_PATHS:
                missing.append(f"{doc.name}: {path}")
        for name in MD_NAME_RE.findall(text):
            if name not in OUTPUT_NAMES and not any((d / name).exists()
                                                    for d in (ROOT, ROOT / "docs")):
                missing.append(f"{doc.name}: {name}")
        # The data live beside the checkout, not in it: the docs name no path there.
        missing += [f"{doc.name}: {m}" for m in re.findall(r"shared/[\w/.-]+", text)]
    missing += [f"references.bib: {m}" for m in
                re.findall(r"shared/[\w/.-]+", BIB.read_text(encoding="utf-8"))]
    assert not missing, f"the docs cite what the repository does not hold: {missing}"


def test_the_paper_has_one_entry_used_everywhere() -> None:
    bib = BIB.read_text(encoding="utf-8")
    m = re.search(r"^@\w+\{deng2026selfexpressive,.*?^\}$", bib, re.M | re.S)
    assert m, "docs/references.bib has no entry deng2026selfexpressive"
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```bibtex\n(.*?)```", readme, re.S)
    assert block and block[1].strip() == m[0], "the README's citation is not the bib entry"
    keys = {k for doc in DOCS_AND_README
            for k in re.findall(r"\bdeng2026\w+", doc.read_text(encoding="utf-8"))}
    assert keys == {"deng2026selfexpressive"}, keys


def test_the_api_reference_lists_every_public_module() -> None:
    package = ROOT / "grassmann_ssr"
    public = sorted(f"grassmann_ssr.{p.stem}" for p in package.glob("*.py")
                    if not p.stem.startswith("_"))
    listed = re.findall(r"^\s+(grassmann_ssr\.\w+)\s*$",
                        (ROOT / "docs" / "api" / "index.md").read_text(encoding="utf-8"), re.M)
    assert sorted(listed) == public, f"docs/api/index.md lists {listed}, the package has {public}"


def test_every_proposition_a_docstring_cites_exists() -> None:
    # "Proposition G14", "Propositions TB6-TB17", "Propositions S12 to S14" in the package's
    # docstrings and comments: each label must be a proposition of docs/.
    labels = set()
    for doc in (ROOT / "docs").glob("*.md"):
        labels |= set(re.findall(r"\*\*Proposition ([A-Z]+\d+) ", doc.read_text(encoding="utf-8")))
    missing = []
    for src in sorted((ROOT / "grassmann_ssr").glob("*.py")):
        text = src.read_text(encoding="utf-8")
        for m in re.finditer(r"Propositions? ((?:[A-Z]+\d+)(?:(?:,| and| to|-)\s*[A-Z]+\d+)*)",
                             text):
            missing += [f"{src.name}: {p}" for p in re.findall(r"[A-Z]+\d+", m[1])
                        if p not in labels]
    assert labels and not missing, missing


#: A page's source path as a reader of the site would see it: docs/ssr.md.
SOURCE_PATH_RE = re.compile(r"(?<![\w/.-])docs/[\w/-]+\.md\b")
#: What is not running text: fenced code, and links (their text and their target).
NOT_TEXT_RE = re.compile(r"^(```|~~~).*?^\1\s*$|\[[^\]]*\]\([^)]*\)", re.M | re.S)


def test_the_pages_link_the_pages_they_name() -> None:
    # A page names another with a MyST link ([SSR](ssr.md)), which the site turns into a
    # link to the built page; a bare `docs/ssr.md` would be a dead end there. The README
    # too (its tour is a page of the site), with links that work on GitHub as well. The
    # studies' summary.md files under docs/results/ are written by the studies; the site
    # links their paths (and the docstrings') with docs/_ext/ssr_source_links.py, which
    # tests/test_site.py checks on the built pages.
    pages = [ROOT / "README.md"] + [
        p for p in sorted((ROOT / "docs").rglob("*.md"))
        if not {"results", "_mathjax", *GENERATED} & set(p.relative_to(ROOT / "docs").parts)]
    assert len(pages) > 10, pages
    plain = [f"{page.relative_to(ROOT)}: {m}" for page in pages
             for m in SOURCE_PATH_RE.findall(NOT_TEXT_RE.sub("", page.read_text("utf-8")))]
    assert not plain, f"source paths named as plain text, not links: {plain}"
