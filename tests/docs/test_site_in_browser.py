"""The documentation site as a reader sees it: built as CI builds it (mkdocs, strict) and opened in a real
headless Chromium at 1280 px, where every table of every page fits without scrolling sideways.

Chromium is driven by Playwright's Python package with the machine's own Chromium (Debian's ``chromium``): one
pip package and one apt package, no browser download and no driver whose version must match the browser's (as
Selenium's chromium-driver must)."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from ..tools import need_tool

ROOT = Path(__file__).resolve().parents[2]
WIDTH, HEIGHT = 1280, 800
#: headless, as root, on a machine without internet: no sandbox, no GPU, and none of the background connections
#: (updates, sync, field trials) that Chromium would otherwise try at every start
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--disable-quic"]

#: every table of the page's content, measured against the box that scrolls it: the table itself (the theme makes
#: it a block with overflow: auto), or its nearest ancestor that scrolls, or the page; and the page's own width
MEASURE = """() => {
  const scrolls = e => ['auto', 'scroll', 'hidden'].includes(getComputedStyle(e).overflowX);
  const page = document.scrollingElement;
  return {
    page: {scroll: page.scrollWidth, client: page.clientWidth},
    tables: [...document.querySelectorAll('.rst-content table')].map(t => {
      let box = t;
      while (box && !scrolls(box)) box = box.parentElement;
      box = box || page;
      const heading = document.evaluate('preceding::*[self::h1 or self::h2 or self::h3 or self::h4][1]', t, null,
                                        XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
      const row = t.querySelector('tr');
      const text = e => e.textContent.replace(/\\s+/g, ' ').trim();
      return {scroll: box.scrollWidth, client: box.clientWidth, right: t.getBoundingClientRect().right,
              heading: heading ? text(heading) : '',
              head: row ? [...row.children].map(text).join(' | ').slice(0, 80) : ''};
    }),
  };
}"""


def _pages(site: Path):
    """Each page of docs/ and its built HTML file."""
    for md in sorted((ROOT / "docs").glob("*.md")):
        html = site / "index.html" if md.stem == "index" else site / md.stem / "index.html"
        assert html.exists(), f"{md.name} was not built into {html}"
        yield md.name, html


def test_every_table_of_every_page_fits_at_1280_px(tmp_path):
    """No table of the site needs a horizontal scrollbar in a 1280 px wide window, and no page is wider than the
    window; a failure names the page, the table (its number, the heading above it, its header row) and how many
    pixels it overflows by."""
    chromium = need_tool("chromium", "chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="needs playwright (pip install -e '.[test]')")
    pytest.importorskip("mkdocs", reason="needs mkdocs (pip install -e '.[test]')")
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(site)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    overflows, tables = [], 0
    with sync_api.sync_playwright() as pw:
        # a fresh profile in the test's own folder (Playwright refuses --user-data-dir among the flags)
        browser = pw.chromium.launch_persistent_context(
            tmp_path / "profile", executable_path=chromium, headless=True, args=CHROMIUM_FLAGS,
            viewport={"width": WIDTH, "height": HEIGHT})
        try:
            tab = browser.new_page()
            for name, html in _pages(site):
                tab.goto(html.as_uri(), wait_until="load")
                tab.evaluate("document.fonts.ready.then(() => true)")
                got = tab.evaluate(MEASURE)
                if got["page"]["scroll"] > got["page"]["client"]:
                    overflows.append(f"{name}: the page is {got['page']['scroll']} px wide in a "
                                     f"{got['page']['client']} px window")
                for i, t in enumerate(got["tables"], 1):
                    tables += 1
                    over = max(t["scroll"] - t["client"], round(t["right"]) - WIDTH)
                    if over > 0:
                        overflows.append(f"{name}: table {i} (under \"{t['heading']}\", header \"{t['head']}\") "
                                         f"overflows by {over} px ({t['scroll']} px in a {t['client']} px box)")
        finally:
            browser.close()
    assert tables >= 20, f"only {tables} tables found: is the content selector still right?"
    assert not overflows, "\n".join(overflows)

