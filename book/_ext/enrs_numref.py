"""Sphinx extension: resolve ``{numref}`` references without unpickling a page per reference.

To resolve a ``{numref}``, Sphinx 7's standard domain looks up the target node to learn its
kind (figure, table, equation block): ``env.get_doctree(docname).ids[labelid]``, and
``get_doctree`` unpickles the whole doctree of the target page every time. The book has about
160 such references, most into the results chapters, whose doctrees are large (05_results
about 0.5 MB of nodes): unpickling them again for every reference was about a third of a full
``jupyter-book build`` (profiled: 194 unpickles).

This extension lets the lookup share one unpickled copy per target page while references are
resolved. The copy is only read (the node's kind and ids; the numbers come from
``env.toc_fignumbers`` as before), never written, and it is a copy separate from the doctree a
page is written from, so the output is the same HTML. The copies are dropped when the build
reads its sources and when it ends, so an incremental build never sees a stale page.
"""

from __future__ import annotations

from sphinx.application import Sphinx
from sphinx.domains.std import StandardDomain

#: docname -> unpickled doctree, for the target-node lookups of one build's write phase.
_TARGETS: dict = {}


class NumrefLookupDomain(StandardDomain):
    """The standard domain, its numref target lookups served from :data:`_TARGETS`."""

    def _resolve_numref_xref(self, env, fromdocname, builder, typ, target, node, contnode):
        read = type(env).get_doctree  # the class's method: unpickles a fresh copy

        def shared(docname: str):
            if docname not in _TARGETS:
                _TARGETS[docname] = read(env, docname)
            return _TARGETS[docname]

        env.get_doctree = shared  # an instance attribute for the duration of this call only
        try:
            return super()._resolve_numref_xref(env, fromdocname, builder, typ, target, node, contnode)
        finally:
            del env.get_doctree


def _drop(*_args) -> None:
    _TARGETS.clear()


def setup(app: Sphinx) -> dict:
    app.add_domain(NumrefLookupDomain, override=True)
    app.connect("env-before-read-docs", _drop)
    app.connect("build-finished", _drop)
    return {"parallel_read_safe": True, "parallel_write_safe": False}
