"""The built book in a real browser: headless Debian Chromium driven by Playwright, offline.

Every page of the session's strict build (fixture ``built_book``) is served from 127.0.0.1 and
opened once at 1300 px, the width a reader's laptop gives the page; requests to any other host are
blocked and recorded. The tests then check what a reader sees:

* the page loaded without console errors, MathJax typeset every equation, every image loaded;
* no raw Markdown or TeX is left in the text (a pipe table's ``|---|`` row, ``$...$``, ``\\delta``,
  ``**bold**``): notebook Markdown outputs are rendered as MyST;
* every displayed equation lies inside its column and clear of its number, and every table, image
  and printed output fits the column (no horizontal scrolling, no cell cut off);
* every image sits in a numbered, captioned figure and has alt text, and every table has a
  numbered caption;
* no code input is visible except in cells tagged ``show-input`` (``hide-input`` cells keep theirs
  behind a toggle, the rest are removed);
* every "Figure X.Y" / "Table X.Y" of the text is a link, and it leads to the object of that number.

Each check is shown to fail on a page that breaks it (``test_the_checks_catch_a_broken_page``), so a
check that silently stopped looking would be noticed. Chromium is Debian's /usr/bin/chromium
(installed by `make test`: scripts/ensure_chromium.sh); no browser is downloaded.
"""

from __future__ import annotations

import functools
import html
import http.server
import os
import queue
import re
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

pytestmark = [pytest.mark.book, pytest.mark.browser, pytest.mark.xdist_group("book")]

CHROMIUM = Path(os.environ.get("ENRS_CHROMIUM", "/usr/bin/chromium"))
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    # Every host but the test's server fails to resolve, at once and inside Chromium: no request
    # reaches another host (or waits for DNS); _inspect records them. A page.route would block them
    # too, but it turns Chromium's HTTP cache off (MathJax's 1.2 MB and the theme fetched and
    # compiled anew for every page) and stops every request until Python lets it go on.
    "--host-resolver-rules=MAP * ~NOTFOUND , EXCLUDE 127.0.0.1",
]
#: The reader's window: the book's column is what the theme leaves of it (about 700 px).
VIEWPORT = {"width": 1300, "height": 900}
PAGE_TIMEOUT_MS = 60_000
#: Chromiums opening pages at once. The pass ends the suite, when the other pytest worker is
#: usually done; with one tab per thread it took 18-47 s for the 44 pages in two Chromiums (load
#: 5-13), and one Chromium was not slower in the one comparison made (31.6 s against 46.6 s), so
#: this is not settled; two stay.
BROWSERS = 2
# Pages Sphinx generates besides the book's own (they carry no content of ours), and index.html,
# a redirect to the root page that is checked on its own.
SKIP_PAGES = {"genindex.html", "search.html", "index.html"}
#: What the reader-facing checks collect, per page (INSPECT_JS returns these keys).
FINDINGS = ("raw", "math_overflow", "overflow", "figures", "code", "unlinked", "reading")
#: The reproduction notes (a summary page and one page per docs/notes fragment): reference pages a
#: reader scans, so each stays short enough to scroll (the single notes page was 31,000 px tall).
NOTES_PAGES = re.compile(r"^(reproduction_notes\.html|notes/[^/]+\.html)$")
NOTES_MAX_HEIGHT_PX = 8000


@dataclass
class PageReport:
    """What one page did in the browser, and what a reader would see wrong on it."""

    console_errors: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    bad_responses: list[str] = field(default_factory=list)
    math_elements: int = 0
    untypeset_math: int = 0
    math_errors: int = 0
    images: int = 0
    broken_images: list[str] = field(default_factory=list)
    raw: list[str] = field(default_factory=list)
    math_overflow: list[str] = field(default_factory=list)
    overflow: list[str] = field(default_factory=list)
    figures: list[str] = field(default_factory=list)
    code: list[str] = field(default_factory=list)
    unlinked: list[str] = field(default_factory=list)
    links: list[dict] = field(default_factory=list)
    reading: list[str] = field(default_factory=list)
    height: int = 0


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the stdlib's signature
        pass

    def log_request(self, code="-", size="-"):
        self.server.paths.append(self.path)  # what reached the server (checked on the broken page)


def _serve(directory: Path):
    handler = functools.partial(_QuietHandler, directory=str(directory))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    httpd.paths = []
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd, f"http://127.0.0.1:{httpd.server_address[1]}"


@pytest.fixture(scope="module")
def server(built_book):
    httpd, url = _serve(built_book.html)
    yield url
    httpd.shutdown()
    httpd.server_close()


# Wait for MathJax (if the page loads it) to finish its first typeset, then inventory the page and
# look at it as a reader does. Geometry is measured in CSS pixels at the 1300-px viewport.
INSPECT_JS = r"""
async () => {
  if (window.MathJax && window.MathJax.startup && window.MathJax.startup.promise) {
    await window.MathJax.startup.promise;
  }
  const imgs = [...document.images];
  await Promise.all(imgs.map(img => { img.loading = 'eager'; return img.complete ? null
      : new Promise(r => { img.addEventListener('load', r); img.addEventListener('error', r); }); }));
  const math = [...document.querySelectorAll('.math')];
  const article = document.querySelector('article.bd-article') || document.body;
  const art = article.getBoundingClientRect();
  const where = el => `${el.tagName.toLowerCase()}#${el.id || (el.closest('[id]') || {}).id || ''}`;
  const snippet = s => s.replace(/\s+/g, ' ').trim().slice(0, 100);
  const visible = el => el.checkVisibility ? el.checkVisibility() : !!el.offsetParent;
  const scrolls = el => el.scrollWidth > el.clientWidth + 1;

  // text a reader reads: not math, not code, not the "Table 5.1" of a caption's own number
  const SKIP = 'mjx-container, code, pre, script, style, .caption-number, .headerlink';
  const texts = [];
  const walker = document.createTreeWalker(article, NodeFilter.SHOW_TEXT);
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    const p = n.parentElement;
    if (p && !p.closest(SKIP) && n.data.trim()) texts.push(n);
  }

  // raw Markdown or TeX that was not rendered
  const raw = [];
  for (const n of texts) {
    if (/\$/.test(n.data)) raw.push(`unrendered $: ${snippet(n.data)}`);
    if (/\\[a-zA-Z]{2,}/.test(n.data)) raw.push(`TeX source: ${snippet(n.data)}`);
    if (/\*\*\S/.test(n.data)) raw.push(`Markdown emphasis: ${snippet(n.data)}`);
  }
  for (const m of article.innerText.matchAll(/^.*\|\s*:?-{3,}:?\s*\|.*$/gm)) {
    raw.push(`Markdown table: ${snippet(m[0])}`);
  }

  // displayed equations: inside their column, clear of their number, not scrolling
  const mathOverflow = [];
  for (const div of article.querySelectorAll('div.math')) {
    const box = div.getBoundingClientRect();
    const content = div.querySelector('mjx-container > mjx-math') || div.querySelector('mjx-container');
    if (!content || box.width === 0 || !visible(div)) continue;
    const c = content.getBoundingClientRect();
    const eqno = div.querySelector('.eqno');
    const e = eqno ? eqno.getBoundingClientRect() : null;
    const label = `${where(div)} (${Math.round(c.width)} px in ${Math.round(box.width)} px)`;
    if (c.left < box.left - 1 || c.right > box.right + 1) mathOverflow.push(`outside its column: ${label}`);
    else if (e && e.width > 0 && c.right > e.left - 2 && c.top < e.bottom && c.bottom > e.top) {
      mathOverflow.push(`under its number: ${label}`);
    }
    const jax = div.querySelector('mjx-container');
    if (jax && scrolls(jax)) mathOverflow.push(`scrolls: ${label}`);
  }

  // tables, printed output and images: inside the column, nothing cut off, nothing scrolling
  const overflow = [];
  for (const t of article.querySelectorAll('table')) {
    const r = t.getBoundingClientRect();
    if (r.width === 0 || !visible(t)) continue;
    const box = t.closest('.pst-scrollable-table-container, div.cell_output, div.output') || t.parentElement;
    if (r.right > art.right + 1 || scrolls(box)) overflow.push(`table wider than its column: ${where(t)}`);
    for (const cell of t.querySelectorAll('td, th')) {
      if (scrolls(cell)) {
        overflow.push(`table cell cut off: ${where(t)}: ${snippet(cell.innerText)}`);
        break;
      }
    }
  }
  for (const pre of article.querySelectorAll('div.cell_output pre')) {
    if (visible(pre) && scrolls(pre)) overflow.push(`output line cut off: ${snippet(pre.innerText)}`);
  }
  for (const img of article.querySelectorAll('img')) {
    const r = img.getBoundingClientRect();
    if (r.width > 0 && (r.right > art.right + 1 || r.left < art.left - 1)) {
      overflow.push(`image wider than the column: ${img.src.split('/').pop()}`);
    }
  }

  // every image in a numbered, captioned figure with alt text; every table numbered and captioned
  const figures = [];
  for (const img of article.querySelectorAll('img')) {
    const fig = img.closest('figure');
    const num = fig && fig.querySelector('figcaption .caption-number');
    const text = fig && fig.querySelector('figcaption .caption-text');
    if (!fig) figures.push(`image not in a figure: ${img.src.split('/').pop().slice(0, 60)}`);
    else if (!num || !num.textContent.trim()) figures.push(`figure without a number: ${where(fig)}`);
    else if (!text || !text.textContent.trim()) figures.push(`figure without a caption: ${where(fig)}`);
    if (!(img.getAttribute('alt') || '').trim()) figures.push(`image without alt text: ${where(fig || img)}`);
  }
  for (const t of article.querySelectorAll('table')) {
    const num = t.querySelector('caption .caption-number');
    const text = t.querySelector('caption .caption-text');
    if (!num || !num.textContent.trim() || !text || !text.textContent.trim()) {
      figures.push(`table without a numbered caption: ${where(t)}`);
    }
  }

  // code input: visible only in cells tagged show-input
  const code = [];
  for (const input of article.querySelectorAll('.cell_input')) {
    const cell = input.closest('.cell');
    if (visible(input) && !(cell && cell.classList.contains('tag_show-input'))) {
      code.push(`visible code: ${snippet(input.innerText)}`);
    }
  }

  // "Figure X.Y" / "Table X.Y" in the text: a link (where it leads is checked afterwards)
  const REF = /\b(Figure|Fig\.|Table|Tab\.)\s+((?:\d+|[A-K])\.\d+)/g;
  const links = [];
  const unlinked = [];
  for (const n of texts) {
    for (const m of n.data.matchAll(REF)) {
      const a = n.parentElement.closest('a[href]');
      if (!a) unlinked.push(`${m[0]}: ${snippet(n.data)}`);
      else links.push({kind: m[1].startsWith('Fig') ? 'Figure' : 'Table', number: m[2], href: a.href});
    }
  }
  // formulas written as inline code (`C_t^c = I - [dtheta x]`, `omega_it_x`) instead of math, and
  // a page's own title repeated as one of its headings (h1/h2)
  const reading = [];
  const GREEK = 'phi|psi|omega|Omega|rho|theta|sigma|alpha|tau|gamma|beta|mu|nu|chi|lambda';
  const FORMULA = new RegExp(String.raw`\^|\bsqrt\b|\s[=+*/<>x]\s|\bd?(?:${GREEK})(?:_\w+)?\b|_dot\b`);
  // attribute, path, call, string, key=value, or a long snake_case name (tau_baro_rate_s)
  const PROGRAM = /[.\/:]\w|\w\(|^["']|[{}]|^[\w-]+=\S+$|_[a-z]{4,}(?:_|$)/;
  for (const c of article.querySelectorAll('code')) {
    if (c.closest('pre, div.highlight, div.cell_output') || !visible(c)) continue;
    const t = c.innerText.trim();
    if (FORMULA.test(t) && !PROGRAM.test(t)) reading.push(`formula as code: ${snippet(t)}`);
  }
  const seen = new Map();
  for (const h of article.querySelectorAll('h1, h2')) {
    const t = snippet(h.innerText.replace(/#\s*$/, '')).toLowerCase();
    if (seen.has(t)) reading.push(`heading repeated (${seen.get(t)} and ${h.tagName.toLowerCase()}): ${t}`);
    else seen.set(t, h.tagName.toLowerCase());
  }
  return {
    height: Math.round(document.documentElement.scrollHeight),
    math: math.length,
    untypeset: math.filter(el => !el.querySelector('mjx-container')).length,
    merror: document.querySelectorAll('mjx-merror').length,
    images: imgs.length,
    broken: imgs.filter(img => !(img.complete && img.naturalWidth > 0)).map(img => img.src),
    raw, math_overflow: mathOverflow, overflow, figures, code, unlinked, links, reading,
  };
}
"""


@pytest.fixture(scope="module")
def browser():
    """One headless Debian Chromium for the module's tests."""
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} not found: `make test` installs it (sudo apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def _inspect(page, url: str, host: str) -> PageReport:
    """Open ``url`` in ``page``, record what it loads and logs, and run INSPECT_JS on it.

    The listeners are the page's for this one visit, so one page can visit many URLs.
    """
    report = PageReport()
    ours = ("", host)  # data: and blob: URLs have no host; CHROMIUM_ARGS block every other host
    # Chromium's own request for /favicon.ico (the book declares no icon): answered 404 after a
    # page's load, it is logged on the tab's next page, and it is not a page's request.
    icon = f"http://{host}/favicon.ico"
    listeners = {
        "request": lambda r: report.blocked.append(r.url) if urlparse(r.url).netloc not in ours else None,
        "console": lambda m: report.console_errors.append(m.text)
        if m.type == "error" and m.location.get("url") != icon else None,
        "pageerror": lambda e: report.console_errors.append(str(e)),
        "response": lambda r: report.bad_responses.append(f"{r.status} {r.url}") if r.status >= 400 else None,
    }
    for event, listener in listeners.items():
        page.on(event, listener)
    try:
        page.goto(url, wait_until="load", timeout=PAGE_TIMEOUT_MS)
        info = page.evaluate(INSPECT_JS)
    finally:
        for event, listener in listeners.items():
            page.remove_listener(event, listener)
    report.math_elements = info["math"]
    report.untypeset_math = info["untypeset"]
    report.math_errors = info["merror"]
    report.images = info["images"]
    report.broken_images = info["broken"]
    report.height = info["height"]
    for key in (*FINDINGS, "links"):
        setattr(report, key, info[key])
    return report


def _inspect_all(pages: list[str], server: str, host: str, browsers: int = BROWSERS) -> dict[str, PageReport]:
    """:func:`_inspect` every page, ``browsers`` Chromium instances at a time (one per thread).

    Playwright's sync API belongs to the thread that started it, so each thread runs its own
    Chromium; the threads take the next page from one queue as they become free. Each thread
    opens all its pages in one tab: a new tab per page cost a renderer process and a new window
    (whose browser UI, in headless Chromium too, is drawn by renderers of its own) every time.
    """
    from playwright.sync_api import sync_playwright

    todo: queue.SimpleQueue = queue.SimpleQueue()
    for rel in pages:
        todo.put(rel)
    reports: dict[str, PageReport] = {}

    def work() -> None:
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
            try:
                context = b.new_context(viewport=VIEWPORT)
                page = context.new_page()
                while True:
                    try:
                        rel = todo.get_nowait()
                    except queue.Empty:
                        break
                    reports[rel] = _inspect(page, f"{server}/{rel}", host)
                context.close()
            finally:
                b.close()

    with ThreadPoolExecutor(max_workers=browsers) as pool:
        for fut in [pool.submit(work) for _ in range(max(1, browsers))]:
            fut.result()
    return {rel: reports[rel] for rel in pages}


@pytest.fixture(scope="module")
def browser_reports(built_book, server, browser) -> dict[str, PageReport]:
    """Open every built page once in headless Chromium and record what happened."""
    pages = sorted(
        p.relative_to(built_book.html).as_posix()
        for p in built_book.html.rglob("*.html")
        if p.name not in SKIP_PAGES and "_static" not in p.parts
    )
    host = urlparse(server).netloc
    reports = _inspect_all(pages, server, host)
    context = browser.new_context(viewport=VIEWPORT)
    page = context.new_page()
    page.goto(f"{server}/index.html", wait_until="load", timeout=PAGE_TIMEOUT_MS)
    page.wait_for_url("**/intro.html", timeout=PAGE_TIMEOUT_MS)
    reports["index.html"] = PageReport()
    page.close()
    context.close()
    return reports


def _failures(reports: dict[str, PageReport], attribute: str) -> dict[str, list]:
    return {page: getattr(rep, attribute) for page, rep in reports.items() if getattr(rep, attribute)}


def _message(failures: dict[str, list], limit: int = 6) -> str:
    return "\n".join(f"{page}: " + " | ".join(map(str, items[:limit]))
                     for page, items in sorted(failures.items()))


# A figure's or table's own number, right after the element with its id (Sphinx writes it first
# thing in the figcaption / caption).
_CAPTION_NUMBER = re.compile(r'<span class="caption-number">\s*(Figure|Table)\s+([^<\s]+)\s*</span>')


def unresolved_links(links: list[dict], root: Path) -> list[str]:
    """The links of :data:`INSPECT_JS` that do not lead to the figure or table their text names.

    A link resolves when its page exists under ``root``, holds an element with the link's
    fragment as id, and that element's caption number is the number the text gives
    ("Table 5.4" must lead to the table numbered 5.4).
    """
    bad, cache = [], {}
    for link in links:
        url = urlparse(link["href"])
        path = root / unquote(url.path).lstrip("/")
        what = f"{link['kind']} {link['number']} -> {url.path}#{url.fragment}"
        if path.is_dir():
            path = path / "index.html"
        if not path.is_file():
            bad.append(f"{what}: no such page")
            continue
        text = cache.setdefault(path, path.read_text(errors="replace"))
        at = text.find(f'id="{url.fragment}"') if url.fragment else -1
        if at < 0:
            bad.append(f"{what}: no element with that id")
            continue
        m = _CAPTION_NUMBER.search(text, at, at + 4000)
        if not m or (m.group(1), html.unescape(m.group(2))) != (link["kind"], link["number"]):
            found = f"{m.group(1)} {m.group(2)}" if m else "no caption number"
            bad.append(f"{what}: leads to {found}")
    return bad


# ---- the book -------------------------------------------------------------------------------------
def test_book_pages_were_opened(browser_reports):
    assert "index.html" in browser_reports  # and it redirected to the root page
    assert "intro.html" in browser_reports
    assert "bibliography.html" in browser_reports
    assert any(p.startswith("executed/") for p in browser_reports)


def test_no_console_errors(browser_reports):
    assert not _failures(browser_reports, "console_errors")


def test_nothing_requested_from_another_host(browser_reports):
    assert not _failures(browser_reports, "blocked")


def test_every_local_resource_exists(browser_reports):
    assert not _failures(browser_reports, "bad_responses")


def test_math_is_typeset_by_mathjax(browser_reports):
    with_math = {p: r for p, r in browser_reports.items() if r.math_elements}
    assert "intro.html" in with_math and "executed/02_ekf.html" in with_math
    untypeset = {p: f"{r.untypeset_math}/{r.math_elements}" for p, r in with_math.items() if r.untypeset_math}
    assert not untypeset, f"equations MathJax did not typeset: {untypeset}"
    assert not {p: r.math_errors for p, r in with_math.items() if r.math_errors}, "TeX errors on pages"


def test_every_image_loaded(browser_reports):
    assert sum(r.images for r in browser_reports.values()) > 0, "the book shows no image at all"
    assert not _failures(browser_reports, "broken_images")


def test_no_raw_markdown_or_tex_in_any_page(browser_reports):
    failures = _failures(browser_reports, "raw")
    assert not failures, "text the reader sees unrendered:\n" + _message(failures)


def test_every_displayed_equation_fits_its_column(browser_reports):
    failures = _failures(browser_reports, "math_overflow")
    assert not failures, "equations cut off or under their number at 1300 px:\n" + _message(failures)


def test_every_table_image_and_output_fits_its_column(browser_reports):
    failures = _failures(browser_reports, "overflow")
    assert not failures, "wider than the column at 1300 px:\n" + _message(failures)


def test_every_image_is_a_numbered_captioned_figure_with_alt_text(browser_reports):
    assert sum(r.images for r in browser_reports.values()) > 50  # the appendices alone have dozens
    failures = _failures(browser_reports, "figures")
    assert not failures, "figures and tables without number, caption or alt text:\n" + _message(failures)


def test_no_code_input_is_visible_unless_tagged_to_show(browser_reports):
    failures = _failures(browser_reports, "code")
    assert not failures, "code input on the page (tag the cell remove-input or hide-input):\n" + _message(
        failures)


def test_every_figure_and_table_mention_is_a_link_to_it(browser_reports, built_book):
    failures = _failures(browser_reports, "unlinked")
    assert not failures, '"Figure X.Y" / "Table X.Y" that is not a link:\n' + _message(failures)
    links = [link for r in browser_reports.values() for link in r.links]
    assert len(links) > 100, "the book links its figures and tables far more often than that"
    bad = unresolved_links(links, built_book.html)
    assert not bad, "links that do not lead to what they name:\n" + "\n".join(sorted(set(bad))[:40])


def too_tall(reports: dict[str, PageReport]) -> dict[str, list]:
    """The notes pages taller than :data:`NOTES_MAX_HEIGHT_PX` at 1300 px."""
    return {page: [f"{r.height} px tall"] for page, r in reports.items()
            if NOTES_PAGES.match(page) and r.height > NOTES_MAX_HEIGHT_PX}


def test_notes_pages_are_short_use_math_and_do_not_repeat_their_title(browser_reports):
    notes = [p for p in browser_reports if NOTES_PAGES.match(p)]
    assert "reproduction_notes.html" in notes and len(notes) > 5, notes  # the summary and its parts
    failures = too_tall(browser_reports)
    assert not failures, "notes pages too long to read:\n" + _message(failures)
    failures = _failures(browser_reports, "reading")
    assert not failures, "formulas as code, or repeated headings:\n" + _message(failures)


ROMAN = ("I", "II", "III", "IV", "V", "VI")
_SECNUM = re.compile(r'<(h[1-6])><span class="section-number">([^<]*)</span>')
_NAV = re.compile(r'class="reference internal" href="([^"#]+)">([IVX]+\.|[\d.]+\.)? ?([^<]{0,40})')


def numbering_problems(root: Path) -> list[str]:
    """Where the book's section numbers are not the thesis' way: the six chapters numbered I-VI
    (their titles and the sidebar), nothing else numbered (a sub-page "3.7" or a page's own "3.1"
    looks like a thesis section and is not)."""
    bad = []
    chapters = {f"executed/{stem}.html": ROMAN[i] for i, stem in enumerate(
        ("01_introduction", "02_ekf", "03_nrs", "04_enrs", "05_results", "06_conclusions"))}
    for page in sorted(root.rglob("*.html")):
        rel = page.relative_to(root).as_posix()
        if "_static" in rel:
            continue
        text = page.read_text(errors="replace")
        for tag, number in _SECNUM.findall(text):
            if not (tag == "h1" and chapters.get(rel) and number.strip() == chapters[rel] + "."):
                bad.append(f"{rel}: {tag} numbered {number.strip()!r}")
    nav = (root / "intro.html").read_text()
    nav = nav[nav.index("bd-docs-nav"):]  # the sidebar only, not the page's own links
    nav = nav[:nav.index("</nav>")]
    for href, number, title in _NAV.findall(nav):
        want = chapters.get(href)
        if (number or None) != (want + "." if want else None):
            bad.append(f"sidebar: {href} numbered {number!r} ({title.strip()})")
    return bad


def test_only_the_chapters_are_numbered_and_in_roman(built_book):
    bad = numbering_problems(built_book.html)
    assert not bad, "section numbers that are not the thesis' way:\n" + "\n".join(bad[:30])


def test_thesis_numbers_are_used(browser_reports, built_book):
    """The objects the thesis has keep its numbers (Table 5.4 is the 89-state ENRS table, ...)."""
    results = (built_book.html / "executed" / "05_results.html").read_text()
    for n in range(1, 14):
        assert f'id="table-5-{n}"' in results, f"Table 5.{n} is missing from Chapter V"
    numbers = set(_CAPTION_NUMBER.findall(results))
    assert {("Table", "5.4"), ("Table", "5.8"), ("Table", "5.13")} <= numbers
    appendix_d = (built_book.html / "executed" / "appendix_d_128nrs.html").read_text()
    assert ("Figure", "D.8") in set(_CAPTION_NUMBER.findall(appendix_d))
    ekf = (built_book.html / "executed" / "02_ekf.html").read_text()
    assert '<span class="eqno">(2.14\u20132.17)' in ekf


# ---- the checks themselves ------------------------------------------------------------------------
# One page that breaks every rule: taken from the built root page (same theme, same MathJax), with
# its article replaced. Each check above must report it.
_PNG = ("data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mP8z8BQDwAEhQGA"
        "hKmMIQAAAABJRU5ErkJggg==")
BROKEN_ARTICLE = f"""
<section id="broken">
<h1>Broken</h1>
<p>| a | b |<br>|---|---|<br>| 1 | 2 |</p>
<p>An unrendered $\\delta S_3$ and **bold** text.</p>
<div class="math notranslate nohighlight" id="equation-wide"><span class="eqno">(9.1)</span>
\\[ {" + ".join(f"a_{{{i}}} b_{{{i}}}" for i in range(60))} \\]</div>
<div class="pst-scrollable-table-container"><table class="table" id="table-wide">
<caption><span class="caption-number">Table 9.1 </span><span class="caption-text">Too wide.</span></caption>
<tr><td style="white-space: nowrap">{"wide " * 300}</td></tr></table></div>
<table class="table" id="table-bare"><tr><td>no caption</td></tr></table>
<p><img src="{_PNG}" alt="a lone image"></p>
<figure id="fig-noalt"><img src="{_PNG}"><figcaption><p><span class="caption-number">Figure 9.1 </span>
<span class="caption-text">No alt text.</span></p></figcaption></figure>
<div class="cell docutils container"><div class="cell_input docutils container">
<pre>print("visible code")</pre></div></div>
<p>See Table 5.4 here, and <a href="intro.html#no-such-id">Table 5.4</a> there.</p>
<h2>Broken</h2>
<p>Used <code>C_t^c = I - [dtheta x]</code> and <code>omega_it_z</code>,
not <code>enrs.stats.sigma_true</code>.</p>
<div style="height: 9000px"></div>
</section>
"""


@pytest.fixture(scope="module")
def broken_report(built_book, browser, tmp_path_factory) -> PageReport:
    root = tmp_path_factory.mktemp("broken-page")
    (root / "_static").symlink_to(built_book.html / "_static", target_is_directory=True)
    page = (built_book.html / "intro.html").read_text()
    start = page.index("<article")
    start = page.index(">", start) + 1
    end = page.index("</article>", start)
    httpd, url = _serve(root)
    # the server itself under another host name: were it not blocked, it would answer, network or not
    probe = f"http://localhost:{httpd.server_address[1]}/_static/basic.css?off-host-probe"
    (root / "intro.html").write_text(
        page[:start] + BROKEN_ARTICLE + f'<link rel="stylesheet" href="{probe}">' + page[end:])
    try:
        context = browser.new_context(viewport=VIEWPORT)
        report = _inspect(context.new_page(), f"{url}/intro.html", urlparse(url).netloc)
        context.close()
    finally:
        httpd.shutdown()
        httpd.server_close()
    report.links_unresolved = unresolved_links(report.links, root)
    report.served = list(httpd.paths)
    return report


def test_the_checks_catch_a_broken_page(broken_report):
    r = broken_report
    joined = {key: " | ".join(getattr(r, key)) for key in FINDINGS}
    assert "Markdown table" in joined["raw"] and "unrendered $" in joined["raw"], joined["raw"]
    assert "TeX source" in joined["raw"] and "Markdown emphasis" in joined["raw"], joined["raw"]
    assert "equation-wide" in joined["math_overflow"], joined["math_overflow"]
    assert "table-wide" in joined["overflow"], joined["overflow"]
    assert "image not in a figure" in joined["figures"], joined["figures"]
    assert "image without alt text: figure#fig-noalt" in joined["figures"], joined["figures"]
    assert "table without a numbered caption: table#table-bare" in joined["figures"], joined["figures"]
    assert "visible code" in joined["code"], joined["code"]
    assert "Table 5.4: See Table 5.4 here" in joined["unlinked"], joined["unlinked"]
    assert any("no element with that id" in b for b in r.links_unresolved), r.links_unresolved
    assert "formula as code: C_t^c = I - [dtheta x]" in joined["reading"], joined["reading"]
    assert "formula as code: omega_it_z" in joined["reading"], joined["reading"]
    assert "sigma_true" not in joined["reading"], joined["reading"]  # an API name is code
    assert "heading repeated (h1 and h2): broken" in joined["reading"], joined["reading"]
    assert too_tall({"notes/broken.html": r}), r.height
    assert [u for u in r.blocked if u.endswith("?off-host-probe")], r.blocked
    assert "/intro.html" in r.served and not [p for p in r.served if "off-host-probe" in p], r.served
