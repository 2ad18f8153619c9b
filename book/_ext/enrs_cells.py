"""Sphinx extension: keep papermill's parameter cells out of the pages.

Every chapter notebook has a cell tagged ``parameters`` (its small defaults), and the executed copy
that papermill writes adds a cell tagged ``injected-parameters`` after it (the book's values,
``book/params.yaml``). Both are plumbing: a reader of the page needs neither. The notebooks stay
papermill-parameterized (the tags are untouched); only the pages drop the cells' source, and a
cell with nothing left is dropped whole. Which values a page was built with is said in the page's
own text where it matters (for example the run counts of Chapter V).
"""

from __future__ import annotations

from docutils import nodes
from sphinx.application import Sphinx

#: Cells whose source never appears in the book.
PLUMBING_TAGS = frozenset({"parameters", "injected-parameters"})


def _tags(node: nodes.Element) -> set[str]:
    return set((node.get("cell_metadata") or {}).get("tags", []))


def drop_parameter_cells(app: Sphinx, doctree: nodes.document) -> None:
    for cell in list(doctree.findall(nodes.container)):
        if cell.get("nb_element") != "cell_code" or not (_tags(cell) & PLUMBING_TAGS):
            continue
        for child in list(cell.children):
            if isinstance(child, nodes.container) and child.get("nb_element") == "cell_code_source":
                cell.remove(child)
        if not cell.children:
            cell.parent.remove(cell)


def setup(app: Sphinx) -> dict:
    app.connect("doctree-read", drop_parameter_cells)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
