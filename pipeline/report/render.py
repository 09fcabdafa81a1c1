"""HTML from the one jinja2 template (autoescaped; figures inline as SVG, no external
resources), and PDF from that same HTML with WeasyPrint. Both deterministic: same context,
same bytes (the PDF has no clock date, its /ID is derived from the HTML)."""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import re

import jinja2
from markupsafe import Markup, escape

TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"
TEMPLATE = "report.html.j2"


_BREAK_AFTER = re.compile(r"(?<=[/_;,])(?=\S)")
# symbols and units that must not be broken at their _ / | (p_r, p_r0, τ_c, P_s, |v|, m/s):
# kept whole in a no-wrap span (a header "p_r at start" read "p_ r" in the PDF)
_SYMBOL = re.compile(r"\|[^\s|]{1,4}\||\b[^\W\d_]{1,3}_[^\W_]{1,3}\b|"
                     r"(?<![\w/])[^\W\d_]{1,3}/[^\W_]{1,3}(?![\w/])")


def breakable(value) -> Markup:
    """Escape `value` and allow line breaks (<wbr>) after / _ ; , and inside long letter/digit
    runs (hashes), so paths, run names and hashes wrap inside narrow table cells; cheap for
    the PDF layout, unlike CSS overflow-wrap: anywhere."""
    return _breakable_text(str(value))


def header(value) -> Markup:
    """`breakable` for a table header, with its symbols and units (p_r, τ_c, |v|, m/s) kept
    whole in a no-wrap span: narrow header cells broke them ("p_ r", "peak | v| (m/ s)")."""
    return _header_text(str(value))


@functools.lru_cache(maxsize=65536)
def _breakable_text(raw: str) -> Markup:
    # cached: a long table repeats its run names, flags and many of its numbers
    if len(raw) < 12:
        return escape(raw)
    return _wrappable(raw)


@functools.lru_cache(maxsize=4096)
def _header_text(raw: str) -> Markup:
    out, last = [], 0
    for m in _SYMBOL.finditer(raw):
        out.append(_wrappable(raw[last:m.start()]))
        out.append(Markup('<span class="nw">') + escape(m.group(0)) + Markup("</span>"))
        last = m.end()
    out.append(_wrappable(raw[last:]))
    return Markup("").join(out)


def _wrappable(raw: str) -> Markup:
    pieces = []
    for part in _BREAK_AFTER.split(raw):
        pieces.extend(_split_long(part))
    return Markup("<wbr>").join(escape(p) for p in pieces)


def rows_html(rows) -> Markup:
    """A table's body rows as HTML, one "\n<tr>...</tr>" per row: the cells' text through
    `breakable`, a cell's link and class escaped. Written here, not as a template loop, because
    the appendix of a night holds tens of thousands of rows (a loop of jinja2 macro calls per
    cell took seconds of the report stage); the bytes are the same."""
    out = []
    for row in rows:
        tds = []
        for c in row:
            open_td = f'<td class="{escape(c.cls)}">' if c.cls else "<td>"
            body = _breakable_text(str(c.text))
            if c.href:
                body = f'<a href="{escape(c.href)}">{body}</a>'
            tds.append(f"{open_td}{body}</td>")
        out.append(f"\n<tr>{''.join(tds)}</tr>")
    return Markup("".join(out))


def _split_long(part: str) -> list[str]:
    out, last = [], 0
    for m in re.finditer(r"[0-9A-Za-z]{24,}", part):
        for i in range(m.start() + 16, m.end() - 4, 16):
            out.append(part[last:i])
            last = i
    out.append(part[last:])
    return out


def environment() -> jinja2.Environment:
    """The report's jinja2 environment: autoescape on for every template, undefined names
    are errors (a misspelt field fails loudly instead of rendering empty)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
                              autoescape=True, undefined=jinja2.StrictUndefined,
                              trim_blocks=False, lstrip_blocks=False, keep_trailing_newline=True)
    env.filters["breakable"] = breakable
    env.filters["header"] = header
    env.filters["rows_html"] = rows_html
    return env


def render_html(context: dict) -> str:
    """The report as one self-contained HTML document (str)."""
    ctx = dict(context)
    prov = dict(ctx.get("provenance", {}))
    built = prov.get("built", "")
    prov.setdefault("built_w3c", built if built[:4].isdigit() else "")
    ctx["provenance"] = prov
    return environment().get_template(TEMPLATE).render(**ctx)


_CREATED = re.compile(r"""<meta\s+name=["']dcterms\.created["']\s+content=["']"""
                      r"""(\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2})Z["']""")
_EPOCH_2000 = 946684800
_SPAN_S = 20 * 365 * 86400


def pdf_source_date_epoch(html: str) -> int:
    """The time (s since 1970) stamped into the PDF's fonts: the report's build time from the
    HTML's provenance (``dcterms.created``: SOURCE_DATE_EPOCH or the time of the newest commit to code, parameters or inputs),
    else a fixed time in 2000..2020 derived from the sha256 of the HTML. Never the clock."""
    import datetime as dt

    m = _CREATED.search(html)
    if m:
        stamp = dt.datetime.fromisoformat(m.group(1)).replace(tzinfo=dt.timezone.utc)
        return int(stamp.timestamp())
    digest = hashlib.sha256(html.encode("utf-8")).digest()
    return _EPOCH_2000 + int.from_bytes(digest[:8], "big") % _SPAN_S


def pdf_markup(html: str) -> str:
    """The HTML as WeasyPrint is given it: each <wbr> (a break opportunity `breakable` puts in
    long cell texts) becomes U+200B ZERO WIDTH SPACE, the same opportunity without an element:
    every element splits a cell's text into one more box to style, shape and lay out."""
    return html.replace("<wbr>", "\u200b")


_PNG_URI = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]*)"')
FIGURE_URL = "aircap-figure:"      # an embedded figure as WeasyPrint fetches it (render_pdf)


def pdf_figures(markup: str) -> tuple[str, dict[str, bytes]]:
    """The PDF's markup with each embedded PNG (a data URI, `figures.png_data_uri`) replaced
    by a short name, aircap-figure:N, and N's bytes: WeasyPrint tokenized the 2.5 MB of
    base64 text and decoded each data URI in Python (about 1 s of the PDF's CPU here); the
    image and so the PDF's pixels are the same."""
    import base64

    pngs: dict[str, bytes] = {}

    def named(m: re.Match) -> str:
        url = f"{FIGURE_URL}{len(pngs)}"
        pngs[url] = base64.b64decode(m.group(1))
        return f'src="{url}"'
    return _PNG_URI.sub(named, markup), pngs


def png_idat(png: bytes) -> tuple[tuple[int, int], bytes] | None:
    """((width, height), the IDAT chunks joined) of an 8-bit RGB, non-interlaced PNG, else
    None. That data is what a PDF image XObject holds for it (FlateDecode, PNG predictors,
    3 colours, the width as columns): WeasyPrint makes it by decoding the PNG and encoding it
    again with Pillow; a figure's PNG (figures.png_data_uri: Pillow, default settings) holds
    those very bytes already."""
    import struct

    if png[:8] != b"\x89PNG\r\n\x1a\n":
        return None
    pos, idat, size = 8, [], None
    while pos + 8 <= len(png):
        length, kind = struct.unpack(">I4s", png[pos:pos + 8])
        body = png[pos + 8:pos + 8 + length]
        if kind == b"IHDR":
            width, height, depth, colour, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if (depth, colour, interlace) != (8, 2, 0):          # 8-bit truecolour, no Adam7
                return None
            size = (width, height)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if size is None or not idat:
        return None
    return size, b"".join(idat)


def figure_images(pngs: dict[str, bytes], cache: dict) -> dict:
    """WeasyPrint's image for each figure URL (aircap-figure:N), put in `cache` (the image
    cache `HTML.render(cache=...)` takes: WeasyPrint looks an URL up there before fetching
    it): RasterImage as WeasyPrint itself makes it, except that it hands the PDF the PNG's own
    IDAT data (`png_idat`) instead of decoding and re-encoding the pixels (0.6 s of CPU for
    the report's figures). The same PDF bytes (tested); any image that is not an 8-bit RGB
    PNG of its stated size goes WeasyPrint's own way."""
    import io
    from hashlib import md5

    from PIL import Image
    from weasyprint import DEFAULT_OPTIONS
    from weasyprint.images import RasterImage

    class FigureImage(RasterImage):
        def __init__(self, png: bytes, url: str):
            self._idat = png_idat(png)
            # the arguments of weasyprint.images.get_image_from_uri
            super().__init__(Image.open(io.BytesIO(png)),
                             md5(url.encode(), usedforsecurity=False).hexdigest(), png, None,
                             cache, "from-image", DEFAULT_OPTIONS)

        def _get_png_data(self, pillow_image):
            if (self._idat is not None and pillow_image.format == "PNG"
                    and pillow_image.mode == "RGB" and pillow_image.size == self._idat[0]):
                return self._idat[1]
            return RasterImage._get_png_data(pillow_image)

    for url, png in pngs.items():
        cache[url] = FigureImage(png, url)
    return cache


def prepare_pdf() -> None:
    """Import WeasyPrint (about 0.4 s of CPU) ahead of `render_pdf`: the stage calls it while
    the workers draw the figures, so the PDF's rendering starts without it."""
    import weasyprint  # noqa: F401


def render_pdf(html: str, *, base_url: str | None = None,
               attachments: list[tuple[str, str, bytes]] = ()) -> bytes:
    """PDF bytes of `html` rendered by WeasyPrint (print media; page size from the CSS).

    No network access is needed: the HTML references nothing external. The document's
    identifier is the sha256 of the HTML, so identical HTML gives an identical PDF. Fonts
    subset by fontTools (when the HarfBuzz subset library is missing) carry a time in their
    `head` table: SOURCE_DATE_EPOCH is set to `pdf_source_date_epoch(html)` while rendering
    (and restored after), so that time is the report's, not the clock's.

    `attachments`: (file name, description, bytes) embedded in the PDF (its EmbeddedFiles;
    attach.py: the long tables as CSV), dated like the fonts, never by the clock; the
    document's identifier then covers their bytes too.
    """
    import datetime
    import os

    import weasyprint

    from weasyprint.urls import URLFetcherResponse

    digest = hashlib.sha256(html.encode("utf-8"))
    for name, desc, data in attachments:
        for part in (name.encode(), desc.encode(), data):
            digest.update(len(part).to_bytes(8, "big") + part)
    ident = digest.hexdigest()[:32].encode()
    markup, pngs = pdf_figures(pdf_markup(html))

    class FigureFetcher(weasyprint.URLFetcher):
        """The figures from memory; anything else as WeasyPrint fetches it."""

        def fetch(self, url, headers=None):
            if url in pngs:
                return URLFetcherResponse(url, body=pngs[url],
                                          headers={"Content-Type": "image/png"})
            return super().fetch(url, headers)
    doc = weasyprint.HTML(string=markup, base_url=base_url or str(TEMPLATE_DIR),
                          media_type="print", url_fetcher=FigureFetcher())
    epoch = pdf_source_date_epoch(html)
    stamp = datetime.datetime.fromtimestamp(epoch, datetime.timezone.utc).replace(tzinfo=None)
    files = [weasyprint.Attachment(string=data, name=name, description=desc, created=stamp,
                                   modified=stamp) for name, desc, data in attachments]
    before = os.environ.get("SOURCE_DATE_EPOCH")
    os.environ["SOURCE_DATE_EPOCH"] = str(epoch)
    try:
        return doc.write_pdf(pdf_identifier=ident, uncompressed_pdf=False,
                             cache=figure_images(pngs, {}), attachments=files)
    finally:
        if before is None:
            del os.environ["SOURCE_DATE_EPOCH"]
        else:
            os.environ["SOURCE_DATE_EPOCH"] = before
