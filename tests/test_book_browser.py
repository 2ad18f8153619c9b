"""The built book in a real browser: headless Debian Chromium driven by Playwright, offline.

Every page of the session's strict build (fixture ``built_book``) is served from 127.0.0.1 and
opened once; requests to any other host are blocked and recorded. The tests then check that each
page loaded without console errors, that MathJax typeset every equation, and that every image
loaded. Chromium is Debian's /usr/bin/chromium
(installed by `make test`: scripts/ensure_chromium.sh); no browser is downloaded.
"""

from __future__ import annotations

import functools
import http.server
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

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
]
PAGE_TIMEOUT_MS = 60_000
# Pages Sphinx generates besides the book's own (they carry no content of ours), and index.html,
# a redirect to the root page that is checked on its own.
SKIP_PAGES = {"genindex.html", "search.html", "index.html"}


@dataclass
class PageReport:
    """What one page did in the browser."""

    console_errors: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)
    bad_responses: list[str] = field(default_factory=list)
    math_elements: int = 0
    untypeset_math: int = 0
    math_errors: int = 0
    images: int = 0
    broken_images: list[str] = field(default_factory=list)


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format, *args):  # noqa: A002 - the stdlib's signature
        pass


@pytest.fixture(scope="module")
def server(built_book):
    handler = functools.partial(_QuietHandler, directory=str(built_book.html))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


# Wait for MathJax (if the page loads it) to finish its first typeset, then inventory the page.
INSPECT_JS = """
async () => {
  if (window.MathJax && window.MathJax.startup && window.MathJax.startup.promise) {
    await window.MathJax.startup.promise;
  }
  const imgs = [...document.images];
  await Promise.all(imgs.map(img => { img.loading = 'eager'; return img.complete ? null
      : new Promise(r => { img.addEventListener('load', r); img.addEventListener('error', r); }); }));
  const math = [...document.querySelectorAll('.math')];
  return {
    math: math.length,
    untypeset: math.filter(el => !el.querySelector('mjx-container')).length,
    merror: document.querySelectorAll('mjx-merror').length,
    images: imgs.length,
    broken: imgs.filter(img => !(img.complete && img.naturalWidth > 0)).map(img => img.src),
    mathjax: !!window.MathJax,
  };
}
"""


@pytest.fixture(scope="module")
def browser_reports(built_book, server) -> dict[str, PageReport]:
    """Open every built page once in headless Chromium and record what happened."""
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} not found: `make test` installs it (sudo apt-get install -y chromium)")
    from playwright.sync_api import sync_playwright

    pages = sorted(
        p.relative_to(built_book.html).as_posix()
        for p in built_book.html.rglob("*.html")
        if p.name not in SKIP_PAGES and "_static" not in p.parts
    )
    reports: dict[str, PageReport] = {}
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1280, "height": 900})
            host = urlparse(server).netloc
            for rel in pages:
                report = PageReport()
                reports[rel] = report
                page = context.new_page()

                def route(r, report=report):
                    if urlparse(r.request.url).netloc == host or r.request.url.startswith("data:"):
                        r.continue_()
                    else:
                        report.blocked.append(r.request.url)
                        r.abort()

                page.route("**/*", route)
                page.on(
                    "console",
                    lambda m, rep=report: rep.console_errors.append(m.text) if m.type == "error" else None,
                )
                page.on("pageerror", lambda e, rep=report: rep.console_errors.append(str(e)))
                page.on(
                    "response",
                    lambda r, rep=report: (
                        rep.bad_responses.append(f"{r.status} {r.url}") if r.status >= 400 else None
                    ),
                )
                page.goto(f"{server}/{rel}", wait_until="load", timeout=PAGE_TIMEOUT_MS)
                info = page.evaluate(INSPECT_JS)
                report.math_elements = info["math"]
                report.untypeset_math = info["untypeset"]
                report.math_errors = info["merror"]
                report.images = info["images"]
                report.broken_images = info["broken"]
                page.close()
            page = context.new_page()
            page.goto(f"{server}/index.html", wait_until="load", timeout=PAGE_TIMEOUT_MS)
            page.wait_for_url("**/intro.html", timeout=PAGE_TIMEOUT_MS)
            reports["index.html"] = PageReport()
            page.close()
        finally:
            browser.close()
    return reports


def _failures(reports: dict[str, PageReport], attribute: str) -> dict[str, list]:
    return {page: getattr(rep, attribute) for page, rep in reports.items() if getattr(rep, attribute)}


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
