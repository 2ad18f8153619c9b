"""Strict build of the whole book (small notebook defaults) and checks on the built HTML.

The build itself is the session fixture ``built_book`` of the top-level conftest.py.
"""

from __future__ import annotations

import html
import os
import re
import sys
from html.parser import HTMLParser
from pathlib import Path

import nbformat
import pytest

REPO = Path(__file__).resolve().parent.parent
BOOK = REPO / "book"
sys.path.insert(0, str(BOOK / "_ext"))
import enrs_numbers  # noqa: E402

pytestmark = [pytest.mark.book, pytest.mark.xdist_group("book")]

# A URL that makes the browser leave this machine: a scheme with "//", or protocol-relative.
EXTERNAL = re.compile(r"^\s*(?:[a-zA-Z][a-zA-Z0-9+.-]*:)?//")
# Sphinx's smartquotes turn ' and " into typographic quotes in rendered text.
SMART_QUOTES = str.maketrans({"\u2019": "'", "\u2018": "'", "\u201c": '"', "\u201d": '"'})
CSS_URL = re.compile(r"""url\(\s*['"]?([^'")]+)['"]?\s*\)|@import\s+(?:url\()?\s*['"]([^'"]+)['"]""")


class _ResourceParser(HTMLParser):
    """Collect every URL an HTML page makes the browser fetch (not plain <a> links)."""

    # Tags whose src/href is fetched while loading the page.
    FETCHING = {
        "script": "src",
        "img": "src",
        "iframe": "src",
        "source": "src",
        "video": "src",
        "audio": "src",
        "embed": "src",
        "input": "src",
    }

    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []
        self._in_style = False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag in self.FETCHING and a.get(self.FETCHING[tag]):
            self.urls.append(a[self.FETCHING[tag]])
        if tag in {"img", "source"} and a.get("srcset"):
            self.urls += [part.split()[0] for part in a["srcset"].split(",") if part.strip()]
        if tag == "link" and a.get("href") and a.get("rel", "").lower() not in {"canonical", "alternate"}:
            self.urls.append(a["href"])
        if tag == "object" and a.get("data"):
            self.urls.append(a["data"])
        if a.get("style"):
            self.urls += _css_urls(a["style"])
        self._in_style = tag == "style"

    def handle_endtag(self, tag: str) -> None:
        if tag == "style":
            self._in_style = False

    def handle_data(self, data: str) -> None:
        if self._in_style:
            self.urls += _css_urls(data)


def _css_urls(css: str) -> list[str]:
    return [m.group(1) or m.group(2) for m in CSS_URL.finditer(css)]


def test_every_notebook_executes_with_its_defaults(built_book):
    msg = "\n\n".join(f"--- {stem}\n{err}" for stem, err in built_book.notebook_failures.items())
    assert not built_book.notebook_failures, f"notebooks failed under papermill:\n{msg}"


#: Dask's scratch folder: its workers' folders are purged as they close, and the folder with its two
#: lock files is reused by every later cluster (distributed's ``temporary-directory``), so it does not grow.
DASK_SCRATCH = {"dask-scratch-space", "dask-scratch-space/global.lock", "dask-scratch-space/purge.lock"}


def test_the_notebooks_leave_nothing_in_their_temporary_directory(built_book):
    """What a notebook puts under TMPDIR at its small defaults (07's and the sweep summary's tiny
    sweeps run in folders of their own) it removes: a user's /tmp does not fill run after run."""
    left = [p for p in built_book.temp_leftovers if p not in DASK_SCRATCH]
    assert left == [], f"left in the kernels' TMPDIR: {left[:10]}"


def test_the_notebooks_kernels_were_forked_pre_imported(built_book):
    """The suite's speed rests on the kernel server (conftest.py): a kernel started fresh instead,
    because its environment differed from the server's, would pass every other test slowly."""
    if built_book.kernels is None:
        pytest.skip("ENRS_TEST_FRESH_KERNELS=1: every kernel was started fresh")
    forked = [line for line in built_book.kernels if line.startswith("fork ")]
    fresh = [line for line in built_book.kernels if line.startswith("exec ")]
    assert len(forked) >= len(list((REPO / "notebooks").glob("*.ipynb")))
    # the sweep points' kernels that notebooks start under Dask too: its workers set these
    # variables to these values (conftest sets the same); only a caller's other value may differ
    import dask
    import distributed  # noqa: F401  (registers its configuration with dask's)

    dask_env = {k: str(v) for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()}
    mine = {k for k, v in dask_env.items() if os.environ.get(k) != v}
    unexplained = [line for line in fresh if not set(line.split()[2].split(",")) <= mine]
    assert not unexplained, f"started fresh: {unexplained}"


def test_strict_build_has_no_warnings(built_book):
    warnings = [line for line in built_book.log.splitlines() if "WARNING" in line or "ERROR" in line]
    assert built_book.returncode == 0, "jupyter-book build -W -n failed:\n" + "\n".join(warnings[:50])


def test_every_toc_page_is_built(built_book, toc_files):
    missing = [f for f in toc_files if not (built_book.html / f"{f}.html").is_file()]
    assert not missing, f"toc pages without HTML: {missing}"


def test_no_page_loads_anything_from_another_host(built_book, toc_files):
    html_files = sorted(built_book.html.rglob("*.html"))
    css_files = sorted(built_book.html.rglob("*.css"))
    assert len(html_files) >= len(toc_files)
    offenders = []
    for page in html_files:
        parser = _ResourceParser()
        parser.feed(page.read_text(errors="replace"))
        offenders += [f"{page.relative_to(built_book.html)}: {u}" for u in parser.urls if EXTERNAL.match(u)]
    for sheet in css_files:
        offenders += [
            f"{sheet.relative_to(built_book.html)}: {u}"
            for u in _css_urls(sheet.read_text(errors="replace"))
            if EXTERNAL.match(u)
        ]
    assert not offenders, "external resources:\n" + "\n".join(offenders[:40])


def test_mathjax_is_bundled_and_used(built_book):
    static_js = built_book.html / "_static" / "mathjax" / "tex-chtml.js"
    assert static_js.is_file() and static_js.stat().st_size > 100_000
    fonts = list((built_book.html / "_static" / "mathjax").rglob("*.woff"))
    assert fonts, "MathJax's CHTML fonts are not bundled"
    page = (built_book.html / "intro.html").read_text()
    assert 'src="_static/mathjax/tex-chtml.js"' in page


def test_equations_are_numbered_and_references_resolve(built_book):
    numbers: set[str] = set()
    refs: list[str] = []
    for page in sorted((built_book.html / "executed").glob("0*.html")):
        text = page.read_text()
        # a number, or a range of the thesis' equations shown as one block: (2.14-2.17)
        found = re.findall(r'<span class="eqno">\(([\d.]+(?:\u2013[\d.]+)?)\)', text)
        # Chapter-prefixed numbering as in the thesis ("(2.1)" in chapter 2): the part is numbered.
        chapter = str(int(page.name[:2]))
        assert all(n.split(".")[0] == chapter for n in found), (page.name, found)
        assert len(set(found)) == len(found), f"{page.name}: duplicate equation numbers {found}"
        numbers |= set(found)
        refs += re.findall(r'href="[^"]*#equation-[^"]+">\(([\d.]+(?:\u2013[\d.]+)?)\)</a>', text)
    assert len(numbers) >= 2, "the chapters have fewer than two numbered equations"
    # {eq} references render as links whose text is the referenced equation's number.
    assert refs and set(refs) <= numbers, (refs, sorted(numbers))


def test_bibliography_lists_every_entry_and_citations_link_to_it(built_book):
    keys = re.findall(r"^@\w+\{([^,\s]+),", (BOOK / "references.bib").read_text(), flags=re.M)
    assert len(keys) == len(set(keys)) == 23  # the thesis' 22 entries and the thesis itself
    page = (built_book.html / "bibliography.html").read_text()
    assert page.count('role="doc-biblioentry"') == len(keys)
    intro = (built_book.html / "intro.html").read_text()
    assert re.search(r'href="bibliography\.html#id\d+"', intro), "no citation links to the bibliography"


def test_reproduction_notes_render_every_fragment(built_book):
    """Every docs/notes fragment is a page of its own (notes/<stem>.html, titled as the fragment),
    listed on the notes page, whose summary links to each of the fragment's bullets."""
    summary = (built_book.html / "reproduction_notes.html").read_text()
    for fragment in sorted((REPO / "docs" / "notes").glob("*.md")):
        page = built_book.html / "notes" / f"{fragment.stem}.html"
        assert page.is_file(), f"{fragment.name} has no page"
        heading = next(line for line in fragment.read_text().splitlines() if line.startswith("# "))
        article = page.read_text().split("<article", 1)[1]
        h1 = re.search(r"<h1>(.*?)<a class=\"headerlink\"", article, flags=re.S).group(1)
        assert _plain(html.unescape(re.sub(r"<[^>]+>", "", h1))) == _plain(heading[2:]), fragment.name
        assert f'href="notes/{fragment.stem}.html"' in summary, f"{fragment.name} not on the notes page"
        bold_leads = len(re.findall(r"^- \*\*", fragment.read_text(), flags=re.M))
        links = len(re.findall(rf'href="notes/{fragment.stem}\.html#notes-', summary))
        assert links == bold_leads, f"{fragment.name}: {links} summary links for {bold_leads} notes"


def _plain(text: str) -> str:
    """Heading text without Markdown emphasis/code marks, typographic quotes or extra spaces."""
    return " ".join(re.sub(r"[`*_]", "", text.translate(SMART_QUOTES)).split())


# ---- how the notebooks show their code, and how the book numbers its objects ---------------------
#: The tags that say how a code cell appears in the book (myst-nb's, and the parameter cells that
#: book/_ext/enrs_cells.py drops); a cell with none of them would show its source to the reader.
SHOWN_AS = {"parameters", "remove-input", "remove-cell", "hide-input", "hide-cell", "show-input"}


@pytest.mark.parametrize("path", sorted((REPO / "notebooks").glob("*.ipynb")), ids=lambda p: p.stem)
def test_every_code_cell_says_how_the_book_shows_it(path):
    nb = nbformat.read(path, as_version=4)
    untagged = [i for i, c in enumerate(nb.cells)
                if c.cell_type == "code" and not SHOWN_AS & set(c.metadata.get("tags", []))]
    assert not untagged, (f"{path.name}: code cells {untagged} have none of the tags {sorted(SHOWN_AS)} "
                          "(remove-input for plumbing, hide-input where the code teaches something)")


def test_thesis_labels_give_thesis_numbers():
    assert enrs_numbers.thesis_number("table-5-4", "table") == ("5", "4")
    assert enrs_numbers.thesis_number("fig-d-8", "figure") == ("D", "8")
    assert enrs_numbers.thesis_number("equation-eq-2-14-17", "displaymath") == ("2", "14\u20132.17")
    assert enrs_numbers.thesis_number("fig-d-8", "table") is None  # the kind must match
    assert enrs_numbers.thesis_number("table-results-rank", "table") is None  # ours: numbered after


def test_book_numbers_follow_the_thesis(built_book):
    """Thesis objects keep the thesis' numbers; ours follow the thesis' last number of the chapter."""
    numbers = {}
    for page in built_book.html.rglob("*.html"):
        for kind, number in re.findall(r'<span class="caption-number">(Figure|Table) ([^<\s]+) </span>',
                                       page.read_text()):
            numbers.setdefault((kind, number), []).append(page.name)
    twice = {k: v for k, v in numbers.items() if len(v) > 1}
    assert not twice, f"numbers used twice: {twice}"
    for n in range(1, 14):
        assert ("Table", f"5.{n}") in numbers
    assert {("Table", "5.14"), ("Figure", "5.1"), ("Figure", "3.1"), ("Figure", "D.10"), ("Figure", "J.14"),
            ("Table", "A.9"), ("Table", "B.10")} <= set(numbers)
