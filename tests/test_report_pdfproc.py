"""The report's PDF in a process of its own, and kept by the content of its HTML (issue 29.2,
pipeline/report/pdfproc.py): the child renders the bytes render_pdf renders here; an error
there is raised here; the stage process itself never imports WeasyPrint; a PDF whose HTML
and attachments are unchanged comes from the report's cache, and one whose HTML changed is
rendered again."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.report import pdfproc, render

HTML = ("<!doctype html><html><head><meta charset='utf-8'>"
        "<meta name='dcterms.created' content='2026-12-12T10:00:00Z'></head>"
        "<body><h1>aircap</h1><p>C_re 0.512 SYNTHETIC</p></body></html>")
FILES = [("table-08-strokes.csv", "Table 8. Per-stroke table: all 2 rows",
          b"run,stroke\nr1,0\nr1,1\n")]
ROOT = Path(__file__).resolve().parents[1]


def test_the_child_renders_the_bytes_render_pdf_renders_here():
    with pdfproc.PdfProcess() as pdfs:
        first = pdfs.submit(HTML, FILES)
        second = pdfs.submit(HTML.replace("0.512", "0.513"))
        assert first() == render.render_pdf(HTML, attachments=FILES)
        assert second() == render.render_pdf(HTML.replace("0.512", "0.513"))
        assert first() is first()                              # read once


def test_the_pdf_is_rendered_in_the_child_and_its_errors_are_raised_here(monkeypatch):
    # the child is forked when PdfProcess starts: it runs the render_pdf of that moment
    monkeypatch.setattr(render, "render_pdf",
                        lambda html, attachments=(): str(os.getpid()).encode())
    with pdfproc.PdfProcess() as pdfs:
        child = int(pdfs.submit(HTML)())
    assert child != os.getpid() and child == pdfs.pid

    def broken(html, attachments=()):
        raise ValueError("no font")
    monkeypatch.setattr(render, "render_pdf", broken)
    with pdfproc.PdfProcess() as pdfs:
        with pytest.raises(pdfproc.PdfProcessError, match="ValueError: no font"):
            pdfs.submit(HTML)()


def test_pdf_job_takes_an_unchanged_pdf_from_the_memo(tmp_path):
    from pipeline.cache.runcache import DiskMemo

    memo = DiskMemo(tmp_path, "fp")
    with pdfproc.PdfProcess() as pdfs:
        made = pdfproc.pdf_job(HTML, FILES, memo, pdfs)()
        assert (memo.hits, memo.misses) == ({}, {"pdf": 1})
        again = pdfproc.pdf_job(HTML, FILES, memo, pdfs)           # nothing submitted
        assert pdfs._submitted == 1 and again() == made
        assert memo.hits == {"pdf": 1}
        other = [(FILES[0][0], FILES[0][1], b"run,stroke\nr1,0\n")]
        for html, files in ((HTML + " ", FILES), (HTML, other), (HTML, [])):
            assert pdfproc.pdf_job(html, files, memo, pdfs)() == render.render_pdf(
                html, attachments=files)
        assert memo.misses == {"pdf": 4}
    assert pdfproc.pdf_key(HTML, FILES) != pdfproc.pdf_key(HTML, FILES[:0])
    versions = dict(pdfproc.pdf_key(HTML)[1])
    assert versions["weasyprint"] and versions["pydyf"]      # what writes the bytes


def test_the_stage_renders_its_pdf_elsewhere_and_takes_an_unchanged_one_from_its_cache(
        tmp_path):
    """`aircap report --pdf` twice with one --cache: the stage process never imports
    WeasyPrint (the child renders), the second run's PDF is the first's bytes from the cache
    ("pdf 1/1"), and a changed title (other HTML) renders it again."""
    import yaml

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["report"] = {**params.get("report", {}), "run_figures": False}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    ingest = tmp_path / "ingest"
    ingest.mkdir()
    code = f"""
import json, sys
from pipeline.cli import main
out = []
for i, extra in enumerate([[], [], ["--set", "report.title=other"]]):
    argv = ["report", "--ingest", {str(ingest)!r}, "--html", f"{tmp_path}/r{{i}}.html",
            "--pdf", f"{tmp_path}/r{{i}}.pdf", "--params", {str(tmp_path / "params.yaml")!r},
            "--cache", {str(tmp_path / "cache")!r}, "--exit-zero", *extra]
    rc = main(argv)
    out.append(rc)
print(json.dumps([out, "weasyprint" in sys.modules]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rcs, imported = json.loads(proc.stdout.strip().splitlines()[-1])
    assert rcs == [0, 0, 0] and imported is False
    counts = [line for line in proc.stderr.splitlines() if line.strip().startswith("cache ")]
    assert [c.split("(")[-1].rstrip(")") for c in counts] == ["pdf 0/1", "pdf 1/1", "pdf 0/1"]
    pdfs = [(tmp_path / f"r{i}.pdf").read_bytes() for i in range(3)]
    assert pdfs[0] == pdfs[1] != pdfs[2]
