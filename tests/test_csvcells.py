"""CSV cells safe for spreadsheets, in one home (issue 24, items 6 and 9)."""
from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.formats import csvcells
from pipeline.formats.csvcells import MAX_CELL_CHARS, read_csv, safe_cell, write_csv

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = {"rig_id": "=HYPERLINK(\"http://x\",\"click\")", "operator": "@SUM(A1:A9)",
           "notes": "+cmd|' /C calc'!A0", "minus": "-2+3+cmd|' /C calc'!A0",
           "tab": "\t=1+1", "cr": "\r=1+1", "quote": "'already", "plain": "rig-01"}
FORMULA = re.compile(r"^[=+\-@\t\r]")


@pytest.mark.parametrize("text", list(HOSTILE.values()))
def test_a_text_cell_a_spreadsheet_would_run_is_quoted_and_reads_back_the_same(text):
    cell = safe_cell(text)
    assert not FORMULA.match(cell)
    assert csvcells.unquote_cell(cell) == text


@pytest.mark.parametrize("number", ["-1.5", "+3e5", "-0.25E-3", "-7", ".5"])
def test_numbers_written_as_text_stay_numbers(number):
    assert safe_cell(number) == number


def test_numeric_columns_are_untouched_and_negative_numbers_stay_numbers(tmp_path):
    df = pd.DataFrame({"tau_c_s": [-1.5, 0.25], "n": [-3, 4], "ok": [True, False],
                       "rig_id": [HOSTILE["rig_id"], "-0.5"]})
    path = tmp_path / "t.csv"
    with open(path, "w", newline="") as fh:
        write_csv(fh, df)
    back = pd.read_csv(path)                     # a plain reader: numbers are numbers
    assert back["tau_c_s"].tolist() == [-1.5, 0.25] and back["n"].tolist() == [-3, 4]
    assert back["rig_id"][1] == -0.5 or back["rig_id"][1] == "-0.5"
    assert read_csv(path)["rig_id"][0] == HOSTILE["rig_id"]


def test_a_cell_longer_than_the_limit_is_cut_with_a_marker():
    """Item 9: 100 000 MCAP channels gave a notes cell of 768 912 characters."""
    text = "channel; " * 85_435
    cell = safe_cell(text)
    assert len(cell) <= MAX_CELL_CHARS < 32_767
    assert cell.endswith(f"more characters; cells hold at most {MAX_CELL_CHARS}]")
    assert str(len(text) - len(cell.split(" ... [cut")[0])) in cell
    buf = io.StringIO()
    write_csv(buf, pd.DataFrame({"notes": [text]}))
    rows = list(csv.reader(io.StringIO(buf.getvalue())))   # csv's default field limit
    assert len(rows[1][0]) == len(cell)


def _cells(text: str) -> list[str]:
    return [c for row in csv.reader(io.StringIO(text)) for c in row]


def test_every_csv_writer_of_the_pipeline_goes_through_csvcells():
    """One home: no `.to_csv(` anywhere in pipeline/ but csvcells itself (and the PLC CSV
    log writer of `aircap emulate`, which writes rig logs in the rigs' own format, not
    tables for a spreadsheet)."""
    found = [f"{p.relative_to(ROOT)}:{i}" for p in (ROOT / "pipeline").rglob("*.py")
             if p.name not in ("csvcells.py", "plc_csv.py")
             for i, line in enumerate(p.read_text().splitlines(), 1) if ".to_csv(" in line]
    assert found == []


def _hostile_frame() -> pd.DataFrame:
    return pd.DataFrame({"run_id": ["r1"], "rig_id": [HOSTILE["rig_id"]],
                         "note": [HOSTILE["notes"]], "value": [-1.5]})


def test_the_stage_writers_quote_hostile_cells(tmp_path):
    """Item 6: metadata was written as-is into inventory, steps, knee, trends, decision and
    what-if tables. Each writer's file: no cell starts like a formula, -1.5 stays."""
    from pipeline.nightly.job import write_trends
    from pipeline.stages.fit import write_tables
    from pipeline.stages.validate import write_outputs

    write_tables(tmp_path / "fit", _hostile_frame(), _hostile_frame())
    write_trends(tmp_path / "trends.csv", _hostile_frame())
    write_outputs(tmp_path / "val", {}, {}, {"decision.csv": _hostile_frame(),
                                            "whatif_c_re_long.csv": _hostile_frame()})
    files = [tmp_path / "fit/steps.csv", tmp_path / "fit/knee.csv", tmp_path / "trends.csv",
             tmp_path / "val/plots/decision.csv", tmp_path / "val/plots/whatif_c_re_long.csv"]
    for f in files:
        cells = _cells(f.read_text())
        assert [c for c in cells if FORMULA.match(c) and c != "-1.5"] == [], f
        assert "-1.5" in cells and read_csv(f)["rig_id"][0] == HOSTILE["rig_id"]


def test_the_inventory_quotes_hostile_metadata_and_reads_it_back(tmp_path):
    from pipeline.formats.plc_csv import write_plc_csv
    from pipeline.ingest import IngestParams, ingest_paths
    from pipeline.ingest.inventory import read_inventory, read_inventory_table
    from test_ingest_support import synthetic_run

    meta, cols = synthetic_run(1000, run_id="hostile")
    meta.update(rig_id=HOSTILE["rig_id"], operator=HOSTILE["operator"],
                notes=HOSTILE["notes"])
    raw = tmp_path / "raw"
    raw.mkdir()
    with open(raw / "h.csv", "w", newline="") as fh:
        write_plc_csv(fh, meta, cols)
    summary = ingest_paths([raw], tmp_path / "out", IngestParams())
    assert summary.inventory["status"].tolist() == ["ok"]
    text = (tmp_path / "out" / "inventory.csv").read_text()
    bad = [c for c in _cells(text) if FORMULA.match(c)]
    assert bad == [] and "'=HYPERLINK" in text and "'@SUM(A1:A9)" in text
    for inv in (read_inventory(tmp_path / "out" / "inventory.csv"),
                read_inventory_table(tmp_path / "out")):
        assert inv["meta_rig_id"][0] == HOSTILE["rig_id"]
        assert inv["meta_operator"][0] == HOSTILE["operator"]


def test_a_cut_cell_is_kept_whole_beside_the_csv_and_the_report_shows_it_escaped(tmp_path):
    """Item 9's other half: the CSV cuts a long cell, inventory_full_text.json beside it keeps
    it whole, the report's tables hold the whole text (the HTML template escapes it), and only
    the PDF view bounds it, saying so."""
    from pipeline.formats.plc_csv import write_plc_csv
    from pipeline.ingest import IngestParams, ingest_paths
    from pipeline.ingest.inventory import FULL_TEXT_NAME, write_inventory
    from pipeline.report.data import load_inputs
    from pipeline.report.params import ReportParams
    from pipeline.report.pdfview import PDF_MAX_CELL_CHARS, pdf_view
    from pipeline.report.tables import rejected_table
    from test_ingest_support import synthetic_run

    meta, cols = synthetic_run(1000, run_id="long")
    raw = tmp_path / "raw"
    raw.mkdir()
    with open(raw / "l.csv", "w", newline="") as fh:
        write_plc_csv(fh, meta, cols)
    out = tmp_path / "out"
    inv = ingest_paths([raw], out, IngestParams()).inventory.copy()
    long = "<b>channel</b> " * 8000 + "the end"                 # 120 007 characters
    inv["status"], inv["reason"] = "rejected", long
    inv["run_file"] = ""
    write_inventory(out / "inventory.csv", inv)
    cut = read_csv(out / "inventory.csv", dtype=str, keep_default_na=False)["reason"][0]
    assert len(cut) <= MAX_CELL_CHARS and "more characters" in cut
    side = __import__("json").loads((out / FULL_TEXT_NAME).read_text())
    assert side["cells"] == [{"file": inv["file"][0], "column": "reason", "text": long}]

    inputs = load_inputs(out, None, None, None)
    table = rejected_table(inputs)
    (row,) = table.rows
    assert row[-1].text == long                                  # whole
    from pipeline.report.render import rows_html
    html = str(rows_html(table.rows))
    assert "&lt;b&gt;channel" in html and "<b>" not in html and "the end" in html   # escaped
    ctx = pdf_view({"tables": {"rej": table}, "runs": [], "provenance": {}}, ReportParams())
    pdf_cell = ctx["tables"]["rej"].rows[0][-1].text
    assert pdf_cell.startswith(long[:PDF_MAX_CELL_CHARS]) and "HTML report holds the whole" in pdf_cell
    assert len(pdf_cell) < PDF_MAX_CELL_CHARS + 100
