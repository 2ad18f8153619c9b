"""book/_ext/enrs_numref.py: numref targets looked up in one unpickled copy per page, same HTML.

A tiny Sphinx project (one page of numbered tables, one page referring to them many times) is
built with and without the extension: the HTML must be the same, and with it the target page must
be unpickled far fewer times than there are references.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import pytest
from sphinx.application import Sphinx
from sphinx.environment import BuildEnvironment

BOOK = Path(__file__).resolve().parent.parent / "book"
sys.path.insert(0, str(BOOK / "_ext"))
import enrs_numref  # noqa: E402

REFS = 12


def _project(root: Path, with_extension: bool) -> Path:
    src = root / "src"
    src.mkdir(parents=True)
    ext = "'enrs_numref'" if with_extension else ""
    (src / "conf.py").write_text(f"extensions = [{ext}]\nnumfig = True\nmaster_doc = 'index'\n")
    grid = "   ===  ===\n   a    b\n   ===  ===\n   {i}    x\n   ===  ===\n"
    tables = "\n".join(f".. _table-{i}:\n\n.. table:: Table number {i}\n\n" + grid.format(i=i)
                       for i in range(3))
    (src / "tables.rst").write_text("Tables\n======\n\n" + tables)
    refs = "\n\n".join(f"See :numref:`table-{i % 3}` (mention {i})." for i in range(REFS))
    (src / "index.rst").write_text("Index\n=====\n\n.. toctree::\n\n   tables\n\n" + refs + "\n")
    return src


def _build(root: Path, with_extension: bool, monkeypatch) -> tuple[dict[str, str], int]:
    src = _project(root, with_extension)
    calls = []
    read = BuildEnvironment.get_doctree

    def counting(self, docname):
        calls.append(docname)
        return read(self, docname)

    monkeypatch.setattr(BuildEnvironment, "get_doctree", counting)
    out = root / "html"
    warnings = io.StringIO()
    app = Sphinx(str(src), str(src), str(out), str(root / "doctrees"), "html", status=None, warning=warnings,
                 freshenv=True)
    app.build()
    # a second application in one process re-registers docutils' node classes: Sphinx says so
    left = [w for w in warnings.getvalue().splitlines() if w.strip() and "is already registered" not in w]
    assert not left, left
    monkeypatch.setattr(BuildEnvironment, "get_doctree", read)
    pages = {p.name: p.read_text() for p in out.glob("*.html") if p.name in ("index.html", "tables.html")}
    return pages, calls.count("tables")


@pytest.fixture(autouse=True)
def _extension_importable(monkeypatch):
    monkeypatch.syspath_prepend(str(BOOK / "_ext"))
    enrs_numref._TARGETS.clear()


def test_numref_lookups_share_one_copy_and_give_the_same_html(tmp_path, monkeypatch):
    plain, plain_reads = _build(tmp_path / "plain", False, monkeypatch)
    fast, fast_reads = _build(tmp_path / "fast", True, monkeypatch)
    assert "Table 2" in plain["index.html"] and plain["index.html"].count('href="tables.html#table-') == REFS
    assert fast == plain
    assert plain_reads >= REFS  # Sphinx alone unpickles the target page once per reference
    assert fast_reads <= 2, fast_reads  # here: once for the lookups (plus the page's own write)
    assert not enrs_numref._TARGETS  # dropped when the build ended
