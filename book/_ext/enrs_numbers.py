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
"""

from __future__ import annotations

import re

from sphinx.application import Sphinx
from sphinx.util import logging

logger = logging.getLogger(__name__)

#: Label of a thesis object (the id Sphinx gives it: equations get an "equation-" prefix).
THESIS_LABEL = re.compile(r"^(?:equation-)?(fig|table|eq)-(\d+|[a-z])-(\d+)(?:-(\d+))?$")
APPENDIX_DOC = re.compile(r"(?:^|/)appendix_([a-z])_")
KIND_OF_FIGTYPE = {"figure": "fig", "table": "table", "displaymath": "eq", "code-block": "code"}
EN_DASH = "\u2013"


def chapter_key(env, docname: str) -> str | None:
    """"5" for a page of chapter 5, "D" for Appendix D, None for a page outside both."""
    secnum = env.toc_secnumbers.get(docname, {}).get("")
    if secnum:
        return str(secnum[0])
    m = APPENDIX_DOC.search(docname)
    return m.group(1).upper() if m else None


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


def renumber(app: Sphinx, env) -> list[str]:
    """Replace Sphinx's numbers by the thesis' (labelled objects) and ours (the others)."""
    if not app.config.numfig:
        return []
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


def setup(app: Sphinx) -> dict:
    app.add_config_value("enrs_thesis_last", {}, "env", types=[dict])
    # after sphinx.environment.collectors.toctree (priority 500) has assigned its numbers
    app.connect("env-get-updated", renumber, priority=900)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
