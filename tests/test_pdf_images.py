"""The PDF's figures: WeasyPrint takes each figure PNG's own IDAT data for its image XObject
(render.figure_images) instead of decoding and re-encoding the pixels; the PDF has the bytes
WeasyPrint's own way gives, and its images the figures' pixels."""
from __future__ import annotations

import base64
import io

import numpy as np
from PIL import Image

from pipeline.report import figures as F
from pipeline.report import render


def _figure_png(k: int) -> bytes:
    fig = F.new_figure(3.0, 1.5 + 0.25 * k, 9)
    ax = fig.subplots()
    F.plot_traces(ax, [F.Trace(f"run {k}", np.arange(50.0), np.sin(np.arange(50.0) / (k + 2)),
                               "sim")], xlabel="time t (s)", ylabel="x (m)")
    F.fix_layout(fig)
    uri = F.png_data_uri(fig, 80)
    return base64.b64decode(uri.split(",", 1)[1])


def _html(pngs: list[bytes]) -> str:
    imgs = "".join(f'<p>Figure {i}</p><img style="width: 12cm" '
                   f'src="data:image/png;base64,{base64.b64encode(p).decode()}">'
                   for i, p in enumerate(pngs))
    return ("<!doctype html><html><head><meta charset='utf-8'>"
            "<meta name='dcterms.created' content='2026-12-12T10:00:00Z'></head>"
            f"<body><h1>aircap</h1>{imgs}</body></html>")


def _count_png_encodes(monkeypatch) -> list:
    """The sizes of the images Pillow encodes as PNG from here on."""
    calls, real = [], Image.SAVE["PNG"]

    def counting(im, fp, filename, *args, **kwargs):
        calls.append(im.size)
        return real(im, fp, filename, *args, **kwargs)
    monkeypatch.setattr(Image, "SAVE", dict(Image.SAVE, PNG=counting))
    return calls


def test_figures_reach_the_pdf_as_their_own_idat_with_the_bytes_of_weasyprints_way(monkeypatch):
    import pypdf

    pngs = [_figure_png(k) for k in range(2)]
    html = _html(pngs)
    encodes = _count_png_encodes(monkeypatch)
    hooked = render.render_pdf(html)
    assert encodes == []                          # no figure decoded and encoded again
    monkeypatch.setattr(render, "figure_images", lambda pngs, cache: cache)
    plain = render.render_pdf(html)               # WeasyPrint fetches and re-encodes them
    assert len(encodes) == 2
    assert hooked == plain
    seen = []
    for page in pypdf.PdfReader(io.BytesIO(hooked)).pages:
        seen += [np.asarray(im.image.convert("RGB")) for im in page.images]
    want = [np.asarray(Image.open(io.BytesIO(p)).convert("RGB")) for p in pngs]
    assert len(seen) == 2 and all(np.array_equal(a, b) for a, b in zip(seen, want))


def test_png_idat_only_for_8bit_rgb_pngs():
    rgb = _figure_png(0)
    size, data = render.png_idat(rgb)
    assert size == Image.open(io.BytesIO(rgb)).size
    import zlib

    raw = zlib.decompress(data)                  # one filter byte per row, 3 bytes a pixel
    assert len(raw) == size[1] * (1 + 3 * size[0])
    for mode in ("RGBA", "L", "P"):
        out = io.BytesIO()
        Image.open(io.BytesIO(rgb)).convert(mode).save(out, format="PNG")
        assert render.png_idat(out.getvalue()) is None, mode
    assert render.png_idat(b"GIF89a" + rgb[6:]) is None
