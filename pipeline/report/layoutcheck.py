"""Layout checks of the rendered report, as a reader would see it (tests/test_report.py and
docs/reports.md):

- `browser_check(html)`: the HTML in headless Chromium (Debian's chromium-headless-shell or
  chromium) at 1400 px: a copy of the HTML gets a Content-Security-Policy that allows nothing
  from outside and a checking script; `--dump-dom` prints the page after the script ran. The
  result lists table cells whose content is wider than the cell (scrollWidth > clientWidth),
  figure text (legends, labels) outside its SVG or smaller than MIN_TEXT_PX, blocks wider
  than the page (a table or figure in its own sideways-scrolling box counts by that box), a
  page that scrolls sideways, console errors and every attempted network request (a CSP
  violation). Tests run it at 390, 768 and 1400 px (a phone, a tablet, a desktop).
- `pdf_margin_ink(pdf)`: the PDF rasterised with pdftoppm: pages with ink in the outer
  bands of the side margins (text or drawing running off the page's text area) or at the
  very top / bottom edge.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from pipeline.errors import AircapError

CHROMIUM_NAMES = ("chromium-headless-shell", "chromium", "chromium-browser")
RESULT_ID = "aircap-layout-result"

CSP = ("default-src 'none'; style-src 'unsafe-inline'; script-src 'unsafe-inline'; "
       "img-src data:; font-src data:")

CHECK_JS = r"""
(function () {
  var R = {console: [], network: [], cells: [], figures: [], blocks: [], small: [], page: []};
  var oe = console.error;
  console.error = function () { R.console.push(Array.prototype.join.call(arguments, " ")); };
  window.addEventListener("error", function (e) {
    R.console.push("error: " + (e.message || (e.target && (e.target.src || e.target.href)) || "resource"));
  }, true);
  document.addEventListener("securitypolicyviolation", function (e) {
    R.network.push(e.blockedURI + " (" + e.violatedDirective + ")");
  });
  function where(el) {
    var b = el.closest("[id]");
    return b ? b.id : "?";
  }
  function scrolls(el) {
    var o = getComputedStyle(el).overflowX;
    return o === "auto" || o === "scroll";
  }
  function scrollBox(el) {      // el or its nearest ancestor that scrolls sideways, or null
    for (var a = el; a && a !== document.body; a = a.parentElement) {
      if (scrolls(a)) return a;
    }
    return null;
  }
  function check() {
    document.querySelectorAll("details").forEach(function (d) { d.open = true; });
    document.querySelectorAll("td, th").forEach(function (c) {
      if (c.scrollWidth > c.clientWidth + 1) {
        R.cells.push({where: where(c), text: c.textContent.slice(0, 60),
                      scroll: c.scrollWidth, client: c.clientWidth});
      }
    });
    document.querySelectorAll("svg").forEach(function (svg) {
      if (svg.parentElement && svg.parentElement.closest("svg")) return;
      var box = svg.getBoundingClientRect();
      svg.querySelectorAll("text, g[id$='legend_1']").forEach(function (t) {
        var r = t.getBoundingClientRect();
        if (r.width === 0 && r.height === 0) return;
        if (t.tagName === "text" && t.textContent.trim() && r.height < %(min_text)s) {
          R.small.push({where: where(svg), text: t.textContent.slice(0, 60),
                        height: Math.round(r.height * 10) / 10});
        }
        if (r.left < box.left - 1 || r.right > box.right + 1 || r.top < box.top - 1 ||
            r.bottom > box.bottom + 1) {
          R.figures.push({where: where(svg), text: t.textContent.slice(0, 60),
                          left: Math.round(r.left - box.left), right: Math.round(box.right - r.right)});
        }
      });
    });
    var page = document.documentElement.clientWidth;
    document.querySelectorAll("table, figure, .svg, pre, p").forEach(function (b) {
      if (b.id === "%(rid)s") return;
      // a table or figure inside its own scroll box may be wider: the box must fit the page
      var box = scrollBox(b);
      if (box) {
        if (box.getBoundingClientRect().right > page + 1) {
          R.blocks.push({where: where(b), tag: box.tagName, scroll: box.scrollWidth,
                         client: box.clientWidth});
        }
        return;
      }
      if ((b.tagName !== "TABLE" && b.scrollWidth > b.clientWidth + 1) ||
          b.getBoundingClientRect().right > page + 1) {
        R.blocks.push({where: where(b), tag: b.tagName, scroll: b.scrollWidth, client: b.clientWidth});
      }
    });
    if (document.documentElement.scrollWidth > page + 1) {
      R.page.push({scroll: document.documentElement.scrollWidth, client: page});
    }
    var pre = document.createElement("pre");
    pre.id = "%(rid)s";
    pre.textContent = JSON.stringify(R);
    document.body.appendChild(pre);
  }
  window.addEventListener("load", function () { setTimeout(check, 50); });
})();
"""
MIN_TEXT_PX = 7.0     # figure text shorter than this (its box, about 1.2 x the font) is illegible


def check_js(min_text_px: float = MIN_TEXT_PX) -> str:
    return CHECK_JS % {"rid": RESULT_ID, "min_text": min_text_px}


def find_chromium() -> str:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    raise AircapError("no headless Chromium found (" + ", ".join(CHROMIUM_NAMES) + "); "
                      "`make setup` installs Debian's chromium-headless-shell "
                      "(scripts/ensure-system-deps.sh)")


def instrument(html: str) -> str:
    """A copy of the HTML with the CSP meta tag and the checking script first in <head>."""
    head = (f'<meta http-equiv="Content-Security-Policy" content="{CSP}">'
            f"<script>{check_js()}</script>")
    i = html.index("<head>") + len("<head>")
    return html[:i] + head + html[i:]


def browser_check(html: str, *, width_px: int = 1400, chromium: str | None = None,
                  timeout_s: float = 60.0) -> dict:
    """Render `html` in headless Chromium at `width_px` and return what the checking script
    found: {"cells": [...], "figures": [...], "blocks": [...], "console": [...],
    "network": [...]}; every list empty means the layout passed."""
    exe = chromium or find_chromium()
    with tempfile.TemporaryDirectory(prefix="aircap-layout-") as tmp:
        page = Path(tmp) / "report.html"
        page.write_text(instrument(html), encoding="utf-8")
        cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
               "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--disable-extensions", "--disable-quic",
               "--host-resolver-rules=MAP * ~NOTFOUND", f"--user-data-dir={tmp}/profile",
               f"--window-size={width_px},1000", "--virtual-time-budget=3000",
               "--dump-dom", page.as_uri()]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    out = proc.stdout
    start = out.find(f'<pre id="{RESULT_ID}">')
    if start < 0:
        raise AircapError(f"the layout check did not run in {exe} (exit {proc.returncode}): "
                          f"{proc.stderr[-500:]}")
    body = out[start + len(f'<pre id="{RESULT_ID}">'):out.index("</pre>", start)]
    import html as _html

    return json.loads(_html.unescape(body))


def problems(result: dict) -> list[str]:
    """The browser check's findings as lines of text ([] when the layout passed)."""
    lines = []
    for c in result.get("cells", []):
        lines.append(f"cell overflows in {c['where']}: {c['text']!r} ({c['scroll']} > {c['client']} px)")
    for f in result.get("figures", []):
        lines.append(f"figure text outside its SVG in {f['where']}: {f['text']!r}")
    for b in result.get("blocks", []):
        lines.append(f"block wider than its box in {b['where']}: {b['tag']} ({b['scroll']} > {b['client']} px)")
    for t in result.get("small", []):
        lines.append(f"figure text too small to read in {t['where']}: {t['text']!r} ({t['height']} px)")
    for p in result.get("page", []):
        lines.append(f"the page scrolls sideways: {p['scroll']} > {p['client']} px")
    lines += [f"console: {m}" for m in result.get("console", [])]
    lines += [f"network request: {m}" for m in result.get("network", [])]
    return lines


def pdf_margin_ink(pdf: bytes, *, dpi: int = 40, side_band_mm: float = 10.0,
                   edge_band_mm: float = 4.0, ink_level: int = 200) -> list[str]:
    """Pages of the PDF with ink in the outer `side_band_mm` of the left / right edge, or the
    outer `edge_band_mm` of the top / bottom edge (the report's page margins are 13 mm at the
    sides; its running header and footer sit further in). [] when every page is clean."""
    exe = shutil.which("pdftoppm")
    if exe is None:
        raise AircapError("pdftoppm not found (Debian: poppler-utils)")
    out = []
    with tempfile.TemporaryDirectory(prefix="aircap-pdfpages-") as tmp:
        src = Path(tmp) / "r.pdf"
        src.write_bytes(pdf)
        subprocess.run([exe, "-r", str(dpi), "-gray", str(src), f"{tmp}/p"], check=True,
                       capture_output=True)
        for png in sorted(Path(tmp).glob("p-*.pgm")):
            img = _read_pgm(png)
            h, w = img.shape
            side = max(1, int(round(side_band_mm / 25.4 * dpi)))
            edge = max(1, int(round(edge_band_mm / 25.4 * dpi)))
            bands = {"left": img[:, :side], "right": img[:, w - side:],
                     "top": img[:edge, :], "bottom": img[h - edge:, :]}
            for name, band in bands.items():
                if (band < ink_level).any():
                    out.append(f"page {int(png.stem.split('-')[-1])}: ink in the {name} margin")
    return out


def _read_pgm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    parts, pos = [], 0
    while len(parts) < 4:                       # magic, width, height, maxval
        while data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos) + 1
            continue
        end = pos
        while not data[end:end + 1].isspace():
            end += 1
        parts.append(data[pos:end])
        pos = end
    pos += 1
    w, h = int(parts[1]), int(parts[2])
    return np.frombuffer(data, dtype=np.uint8, count=w * h, offset=pos).reshape(h, w)
