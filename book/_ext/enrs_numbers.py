"""Sphinx extension: number figures, tables and equations as the thesis does.

Sphinx numbers captioned figures, tables and labelled equations per chapter in document order
("5.1", "5.2", ...), and not at all in the unnumbered appendices. The book wants the thesis' own
numbers wherever the thesis has the object (Table 5.4, Figure D.8, eq. (2.14)), so a reader can put
the two side by side. After Sphinx has assigned its numbers (``env-get-updated``) this extension
renumbers every enumerable object:

* a **thesis object** is recognised by its label, ``<kind>-<chapter>-<number>``, kind ``fig``,
  ``table`` or ``eq`` (``table-5-4``, ``fig-d-8``, ``eq-2-14``), or ``<kind>-<chapter>-<n>-<m>``
  for one block that shows the thesis' equations n to m (``eq-2-14-17`` is "(2.14-2.17)");
* every **other** object (the replication's own) is numbered in its chapter after the thesis' last
  number of that kind in that chapter (config ``enrs_thesis_last``, from the thesis' lists of
  figures and tables and its equations), so it never takes a number the thesis uses. Pages outside
  the chapters and appendices number their own objects 1, 2, ... in toc order.

The chapter of a page is its section number in the numbered part (``executed/05a_precision`` is in
chapter 5) or, for an appendix, the letter in its name (``executed/appendix_d_128nrs`` is D). Two
objects with the same number are reported as a warning (which fails the strict build).

Plain-text mentions are linked as well: "Table 5.4", "Figure D.8" or "Fig. D.8" in any page's text
(the reproduction notes, computed prose) becomes a link to that object when the book has it, so a
reader can follow every such mention; ``{numref}`` references are links already.
"""

from __future__ import annotations

import re

from docutils import nodes
from sphinx import addnodes
from sphinx.application import Sphinx
from sphinx.transforms.post_transforms import SphinxPostTransform
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: Label of a thesis object (the id Sphinx gives it: equations get an "equation-" prefix).
THESIS_LABEL = re.compile(r"^(?:equation-)?(fig|table|eq)-(\d+|[a-z])-(\d+)(?:-(\d+))?$")
APPENDIX_DOC = re.compile(r"(?:^|/)appendix_([a-z])_")
KIND_OF_FIGTYPE = {"figure": "fig", "table": "table", "displaymath": "eq", "code-block": "code"}
EN_DASH = "\u2013"


def _parents(env) -> dict[str, str]:
    return {child: parent for parent, children in env.toctree_includes.items() for child in children}


def chapter_key(env, docname: str) -> str | None:
    """"5" for a page of chapter 5 (or a sub-page of it), "D" for Appendix D, None otherwise.

    Only the chapters carry a section number (the toc numbers one level deep), so a sub-page
    (``executed/05a_precision``) takes the chapter of the page it hangs under.
    """
    parents, doc = _parents(env), docname
    while doc is not None:
        secnum = env.toc_secnumbers.get(doc, {}).get("")
        if secnum:
            return str(int(secnum[0]))
        doc = parents.get(doc)
    m = APPENDIX_DOC.search(docname)
    return m.group(1).upper() if m else None


class Roman(int):
    """A chapter number that prints as the thesis prints it (III), and compares as the int (3).

    Sphinx writes section numbers with ``".".join(map(str, numbers))`` (page titles, the sidebar,
    previous/next links), so a Roman first part is all it takes; equality with the plain int keeps
    Sphinx from seeing a change, and rewriting every page, on each build.
    """

    _NUMERALS = (("M", 1000), ("CM", 900), ("D", 500), ("CD", 400), ("C", 100), ("XC", 90),
                 ("L", 50), ("XL", 40), ("X", 10), ("IX", 9), ("V", 5), ("IV", 4), ("I", 1))

    def __str__(self) -> str:
        n, out = int(self), ""
        for letters, value in self._NUMERALS:
            while n >= value:
                out, n = out + letters, n - value
        return out

    def __reduce__(self):
        return (Roman, (int(self),))


def restore_sphinx_secnumbers(app: Sphinx, env) -> list[str]:
    """Before Sphinx numbers again: give it back its own section numbers of the last build, so that
    it compares like with like and does not rewrite every numbered page on every build."""
    raw = getattr(env, "enrs_sphinx_secnumbers", None)
    if raw is not None:
        env.toc_secnumbers = {d: dict(n) for d, n in raw.items()}
    return []


def chapter_numbers_only(app: Sphinx, env) -> list[str]:
    """Keep the chapters' numbers only, printed in Roman as the thesis and the text do ("Chapter V").

    Sphinx numbers every page and section under the numbered part (the sub-page
    ``executed/03a_scenario`` becomes 3.7, the pages' sections 3.1, 3.2, ...), numbers that look
    like the thesis' sections and are not. A chapter keeps its title's number; every other number
    is dropped, in the stored numbers, the tables of contents (sidebar, previous/next links) and
    the titles.
    """
    env.enrs_sphinx_secnumbers = {d: dict(n) for d, n in env.toc_secnumbers.items()}

    def chapter(numbers):
        return [Roman(numbers[0])] if numbers and len(numbers) == 1 else None

    for doc in list(env.toc_secnumbers):
        top = env.toc_secnumbers[doc].get("")
        if top and len(top) == 1:
            # an empty number, not none: the HTML writer gives a section without one the title's
            env.toc_secnumbers[doc] = {a: () for a in env.toc_secnumbers[doc]} | {"": (Roman(top[0]),)}
        else:
            del env.toc_secnumbers[doc]
    for doc, toc in env.tocs.items():
        for ref in toc.findall(nodes.reference):
            if "secnumber" in ref:
                keep = ref.get("anchorname") == "" and doc in env.toc_secnumbers
                ref["secnumber"] = chapter(ref["secnumber"]) if keep else None
    for doc, title in env.titles.items():
        if "secnumber" in title:
            title["secnumber"] = chapter(title["secnumber"]) if doc in env.toc_secnumbers else None
    return []


def thesis_number(object_id: str, figtype: str) -> tuple[str, ...] | None:
    """The thesis number encoded in a label (as Sphinx's tuple of parts), or None."""
    m = THESIS_LABEL.match(object_id)
    if not m or KIND_OF_FIGTYPE.get(figtype) != m.group(1):
        return None
    chapter, first, last = m.group(2).upper(), m.group(3), m.group(4)
    if last is None:
        return (chapter, first)
    # the HTML writer joins the parts with ".": ("2", "14-2.17") reads "2.14-2.17"
    return (chapter, f"{first}{EN_DASH}{chapter}.{last}")


def _toc_order(env) -> list[str]:
    """Every document in reading order (Sphinx fills toc_fignumbers in that order)."""
    return list(env.toc_fignumbers)


def restore_sphinx_numbers(app: Sphinx, env) -> list[str]:
    """Before Sphinx numbers again: give it back its own numbers of the last build to compare with.

    Sphinx rewrites every page whose fresh numbers differ from the stored ones; the stored ones are
    ours (:func:`renumber`), which always differ from Sphinx's, so without this every incremental
    build would rewrite every page with a figure.
    """
    raw = getattr(env, "enrs_sphinx_fignumbers", None)
    if raw is not None:
        env.toc_fignumbers = {d: {k: dict(v) for k, v in n.items()} for d, n in raw.items()}
    return []


def renumber(app: Sphinx, env) -> list[str]:
    """Replace Sphinx's numbers by the thesis' (labelled objects) and ours (the others)."""
    if not app.config.numfig:
        return []
    env.enrs_sphinx_fignumbers = {d: {k: dict(v) for k, v in n.items()}
                                  for d, n in env.toc_fignumbers.items()}
    last = {
        (figtype, str(chapter).upper()): int(n)
        for figtype, chapters in (app.config.enrs_thesis_last or {}).items()
        for chapter, n in chapters.items()
    }
    counters: dict[tuple[str, str | None], int] = {}
    seen: dict[tuple[str, tuple[str, ...]], str] = {}
    for docname in _toc_order(env):
        key = chapter_key(env, docname)
        for figtype, numbers in env.toc_fignumbers[docname].items():
            for object_id in sorted(numbers, key=lambda i: tuple(str(p).zfill(4) for p in numbers[i])):
                number = thesis_number(object_id, figtype)
                if number is None:
                    count = counters.get((figtype, key), last.get((figtype, key or ""), 0)) + 1
                    counters[(figtype, key)] = count
                    number = (str(count),) if key is None else (key, str(count))
                numbers[object_id] = number
                where = seen.setdefault((figtype, number), f"{docname}#{object_id}")
                if where != f"{docname}#{object_id}":
                    logger.warning(
                        "%s %s is numbered %s, as is %s", figtype, object_id, ".".join(number), where,
                        location=docname, type="enrs", subtype="numbering",
                    )
    # Sphinx compares its fresh numbers with its previous ones; ours are compared with ours (kept
    # in the pickled environment). A reference to another page's object carries its number, so
    # when any number changes every page is rewritten.
    previous = getattr(env, "enrs_fignumbers", None)
    env.enrs_fignumbers = {d: {k: dict(v) for k, v in n.items()} for d, n in env.toc_fignumbers.items()}
    return list(env.all_docs) if env.enrs_fignumbers != previous else []


#: A mention of a numbered figure or table in running text.
MENTION = re.compile(r"\b(Figure|Fig\.|Table)(\s+|\u00a0)((?:\d+|[A-K])\.\d+)\b")
#: Text inside these nodes is left as it is (links already, code, math). Headings are linked too:
#: the tables of contents were collected when the pages were read, before this transform runs.
NO_LINK = (nodes.reference, nodes.literal, nodes.literal_block, nodes.math, nodes.math_block, nodes.raw,
           addnodes.pending_xref, nodes.target)


def _skip(node) -> bool:
    return any(isinstance(a, NO_LINK) for a in _ancestors(node))


class LinkMentions(SphinxPostTransform):
    """Turn "Table 5.4" / "Figure D.8" in text into links to the book's object of that number."""

    default_priority = 900  # after references are resolved and numbers are final
    formats = ("html",)

    def run(self, **kwargs) -> None:
        env = self.env
        where = {}
        for docname, figtypes in env.toc_fignumbers.items():
            for figtype, numbers in figtypes.items():
                word = {"figure": "Figure", "table": "Table"}.get(figtype)
                if word:
                    for object_id, number in numbers.items():
                        where[(word, ".".join(map(str, number)))] = (docname, object_id)
        here = env.docname
        for text in list(self.document.findall(nodes.Text)):
            parent = text.parent
            if parent is None or not MENTION.search(text.astext()):
                continue
            if _skip(text):
                continue
            pieces, last, s = [], 0, text.astext()
            for m in MENTION.finditer(s):
                word = "Figure" if m.group(1).startswith("Fig") else "Table"
                target = where.get((word, m.group(3)))
                if target is None:
                    continue
                docname, object_id = target
                uri = "" if docname == here else self.app.builder.get_relative_uri(here, docname)
                pieces.append(nodes.Text(s[last:m.start()]))
                ref = nodes.reference("", "", internal=True, refuri=f"{uri}#{object_id}",
                                      classes=["enrs-mention"])
                ref += nodes.Text(m.group(0))
                pieces.append(ref)
                last = m.end()
            if pieces:
                pieces.append(nodes.Text(s[last:]))
                parent.replace(text, pieces)


def _ancestors(node):
    node = node.parent
    while node is not None:
        yield node
        node = node.parent


def setup(app: Sphinx) -> dict:
    app.add_config_value("enrs_thesis_last", {}, "env", types=[dict])
    app.add_post_transform(LinkMentions)
    # around sphinx.environment.collectors.toctree (priority 500), which assigns its numbers
    app.connect("env-get-updated", restore_sphinx_numbers, priority=100)
    app.connect("env-get-updated", renumber, priority=900)
    app.connect("env-get-updated", restore_sphinx_secnumbers, priority=100)
    app.connect("env-get-updated", chapter_numbers_only, priority=950)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
