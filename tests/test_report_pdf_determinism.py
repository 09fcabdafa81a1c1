"""The PDF is byte-identical whatever the clock and whether or not WeasyPrint subsets fonts
with the HarfBuzz subset library (without it, fontTools stamps the time into each font's
`head` table unless SOURCE_DATE_EPOCH is set; the renderer sets it from the HTML)."""
from __future__ import annotations

import os
import time

import pytest

from pipeline.report.render import pdf_source_date_epoch, render_pdf

HTML = ("<!doctype html><html><head><meta charset='utf-8'>"
        "<meta name='dcterms.created' content='2026-12-12T10:00:00Z'></head>"
        "<body><h1>aircap</h1><p>C_re 0.512 SYNTHETIC</p></body></html>")


def _clock_moves(monkeypatch, step_s: float):
    """time.time() as fontTools sees it: one step later at each call."""
    import fontTools.misc.timeTools as tt

    real = time.time
    calls = []

    def later():
        calls.append(1)
        return real() + step_s * len(calls)

    monkeypatch.setattr(tt.time, "time", later)
    return calls


@pytest.mark.parametrize("harfbuzz_subset", [True, False], ids=["harfbuzz", "fonttools"])
def test_pdf_bytes_do_not_depend_on_the_clock(monkeypatch, harfbuzz_subset):
    import weasyprint.pdf.fonts as wf

    if harfbuzz_subset and wf.harfbuzz_subset is None:
        pytest.skip("libharfbuzz-subset is not installed (scripts/ensure-system-deps.sh)")
    if not harfbuzz_subset:
        monkeypatch.setattr(wf, "harfbuzz_subset", None)  # the fresh-machine case
    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    _clock_moves(monkeypatch, 3600.0)
    first = render_pdf(HTML)
    second = render_pdf(HTML)
    assert first == second
    assert "SOURCE_DATE_EPOCH" not in os.environ  # restored after rendering


def test_source_date_epoch_comes_from_the_provenance_in_the_html():
    # 2026-12-12T10:00:00Z, the report's build time (SOURCE_DATE_EPOCH or HEAD's commit time)
    assert pdf_source_date_epoch(HTML) == 1797069600
    no_date = HTML.replace("<meta name='dcterms.created' content='2026-12-12T10:00:00Z'>", "")
    t = pdf_source_date_epoch(no_date)
    assert t == pdf_source_date_epoch(no_date)                # fixed, derived from the HTML
    assert 946684800 <= t < 946684800 + 20 * 365 * 86400      # 2000..2020: never the clock
    assert pdf_source_date_epoch(no_date + " ") != t


def test_attachments_are_dated_by_the_report_not_the_clock(monkeypatch):
    """The PDF's attached files (attach.py: the long tables as CSV) carry the report's build
    time (the HTML's dcterms.created) as their creation and modification dates, so the same
    report gives the same PDF bytes at any time; the /ID covers the attachments' bytes."""
    import io

    import pypdf

    monkeypatch.delenv("SOURCE_DATE_EPOCH", raising=False)
    files = [("table-08-strokes.csv", "Table 8. Per-stroke table: all 2 rows",
              b"run,stroke\nr1,0\nr1,1\n")]
    first = render_pdf(HTML, attachments=files)
    time.sleep(1.1)                                       # the dates' resolution: 1 s
    assert render_pdf(HTML, attachments=files) == first
    reader = pypdf.PdfReader(io.BytesIO(first))
    assert reader.attachments == {"table-08-strokes.csv": [b"run,stroke\nr1,0\nr1,1\n"]}
    names = reader.trailer["/Root"]["/Names"]["/EmbeddedFiles"]["/Names"]
    params = names[1].get_object()["/EF"]["/F"].get_object()["/Params"]
    assert params["/CreationDate"] == params["/ModDate"] == "D:20261212100000Z"
    other = render_pdf(HTML, attachments=[(files[0][0], files[0][1], b"run,stroke\nr1,0\n")])
    assert reader.trailer["/ID"][0] != pypdf.PdfReader(io.BytesIO(other)).trailer["/ID"][0]
