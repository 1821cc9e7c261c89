"""Local Sphinx extension: a ``docs/<page>.md`` path named in the text links to that page.

The pages link to each other with MyST links at the source. The text that the
site takes from elsewhere names the pages by their path in the repository
instead: the package's docstrings (the API reference), the ``summary.md`` that
the studies write (``docs/results/``), the README's tour. On the site such a
path is a dead end for a reader, so this transform turns every mention of
``docs/<page>.md`` whose ``<page>`` is a document of the site, as plain text or
as an inline literal that is exactly that path, into a link to the built page.
The text shown stays the path. Code blocks (the cited tests' source) are left
as they are.
"""

from __future__ import annotations

import re

from docutils import nodes
from sphinx import addnodes
from sphinx.application import Sphinx
from sphinx.transforms import SphinxTransform

#: ``docs/ssr.md``, ``docs/gallery/sweep.md``: a repository path of a page's source.
SOURCE_PATH_RE = re.compile(r"(?<![\w/.-])docs/((?:[\w-]+/)*[\w-]+)\.md\b")

#: Nodes whose text is not running text: code, mathematics, links already.
_SKIP = (
    nodes.literal_block,
    nodes.doctest_block,
    nodes.math,
    nodes.math_block,
    nodes.raw,
    nodes.comment,
    nodes.reference,
    nodes.target,
    addnodes.pending_xref,
    addnodes.desc_signature,
)


def _page_link(docname: str, child: nodes.Node) -> addnodes.pending_xref:
    """A ``:doc:`` cross-reference to ``docname`` (absolute) showing ``child``."""
    ref = addnodes.pending_xref(
        "", refdomain="std", reftype="doc", reftarget=f"/{docname}", refexplicit=True,
        refwarn=True,
    )
    ref += child
    return ref


def _inside(node: nodes.Node, kinds: tuple[type, ...]) -> bool:
    parent = node.parent
    while parent is not None:
        if isinstance(parent, kinds):
            return True
        parent = parent.parent
    return False


class SourcePathLinks(SphinxTransform):
    """Turn ``docs/<page>.md`` mentions into links to ``<page>``."""

    default_priority = 800  # after MyST has made its own links

    def apply(self, **kwargs) -> None:
        found = self.env.found_docs
        # An inline literal that is exactly a page's path: the whole literal links.
        for lit in list(self.document.findall(nodes.literal)):
            m = SOURCE_PATH_RE.fullmatch(lit.astext())
            if m and m[1] in found and not _inside(lit, _SKIP):
                link = _page_link(m[1], lit.deepcopy())
                lit.replace_self(link)
        for text in list(self.document.findall(nodes.Text)):
            if _inside(text, (*_SKIP, nodes.literal)):
                continue
            pieces: list[nodes.Node] = []
            last = 0
            source = str(text)
            for m in SOURCE_PATH_RE.finditer(source):
                if m[1] not in found:
                    continue
                if m.start() > last:
                    pieces.append(nodes.Text(source[last:m.start()]))
                pieces.append(_page_link(m[1], nodes.inline(m[0], m[0])))
                last = m.end()
            if pieces:
                if last < len(source):
                    pieces.append(nodes.Text(source[last:]))
                text.parent.replace(text, pieces)


def setup(app: Sphinx) -> dict[str, object]:
    app.add_transform(SourcePathLinks)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
