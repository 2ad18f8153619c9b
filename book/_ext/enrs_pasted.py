"""Sphinx extension: re-read the pages that paste another page's results, on every build.

The root page opens with the findings that ``executed/06_conclusions`` computes and glues
(``{glue:any}`` with ``:doc:``, resolved when the page is written). Sphinx does not know that the
root page depends on that notebook, so after the notebook changes an incremental build would keep
the old summary; the pages listed in ``enrs_pasting_pages`` are therefore re-read every time.
"""

from __future__ import annotations

from sphinx.application import Sphinx


def _always_reread(app: Sphinx, env, added, changed, removed) -> list[str]:
    return [d for d in app.config.enrs_pasting_pages if d in env.found_docs]


def setup(app: Sphinx) -> dict:
    app.add_config_value("enrs_pasting_pages", ["intro"], "env", types=[list])
    app.connect("env-get-outdated", _always_reread)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
