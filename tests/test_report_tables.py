"""Report tables are lists of named columns (issue 28.4): a row is given by column name, never
by position, so reordering a table's columns moves its cells with their headers."""

import pandas as pd
import pytest

from pipeline.report import tables as T
from pipeline.report import tables_decision as TD
from pipeline.report import tables_validation as TV
from pipeline.report.cells import Cell, Column, Table, TableColumnError, status_cls
from pipeline.report.data import Absent, Inputs


def _inputs(**kw) -> Inputs:
    a = Absent("not in this test")
    base = dict(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                validation=a, metrics=a)
    base.update(kw)
    return Inputs(**base)


INVENTORY = pd.DataFrame([
    {"file": "raw/b.mcap", "run_id": "run-b", "status": "rejected", "source": "emulated",
     "experiment": "cyclic", "exhaust": "reservoir", "format": "mcap", "n_samples": 1200.0,
     "sample_rate_hz": 1000.0, "duration_s": 1.2, "sha256": "digestA_of_file_one",
     "recovered_fraction": 0.5, "reason": "truncated"},
    {"file": "raw/a.csv", "run_id": "run-a", "status": "ok", "source": "rig",
     "experiment": "step", "exhaust": "atmosphere", "format": "csv", "n_samples": 300.0,
     "sample_rate_hz": 100.0, "duration_s": 3.0, "sha256": "digestB_of_file_two",
     "recovered_fraction": 1.0, "reason": ""}])


def _by_header(tab: Table) -> list[dict[str, Cell]]:
    return [dict(zip(tab.headers, row)) for row in tab.rows]


def test_row_by_name_follows_the_column_order_and_is_loud():
    cols = [Column("a", "A", 1), Column("b", "B", 2, lambda v: f"<{v}>", status_cls)]
    t = Table("tab-x", "x", cols)
    t.add({"b": "ok", "a": 1.5}, hrefs={"a": "#here"})
    t2 = Table("tab-x", "x", cols[::-1])
    t2.add({"a": 1.5, "b": "ok"}, hrefs={"a": "#here"})
    assert t.rows == [[Cell("1.5", "#here", None), Cell("<ok>", None, "ok")]]
    assert t2.rows == [t.rows[0][::-1]]
    assert t.col_percent == ["33.3%", "66.7%"] and t.column("b") == [Cell("<ok>", None, "ok")]
    with pytest.raises(TableColumnError, match=r"tab-x: no column 'c'"):
        t.add({"a": 1, "b": 2, "c": 3})
    with pytest.raises(TableColumnError, match=r"tab-x: no value for 'b'"):
        t.add({"a": 1})
    with pytest.raises(TableColumnError, match=r"no column 'z'"):
        t.index("z")
    assert Table("tab-y", "y", [Column("a", "A")]).col_percent == []   # a column without width


@pytest.mark.parametrize("make, columns_attr", [
    (lambda: T.inventory_table(_inputs(inventory=INVENTORY)), "INVENTORY_COLUMNS"),
    (lambda: T.rejected_table(_inputs(inventory=INVENTORY)), "REJECTED_COLUMNS"),
])
def test_reordered_columns_keep_each_cell_under_its_header(monkeypatch, make, columns_attr):
    """The same table built with its columns reversed has, row for row, the same cell under
    each header: the table functions give their cells by name."""
    want = _by_header(make())
    assert want and all(len(r) == len(getattr(T, columns_attr)) for r in want)
    monkeypatch.setattr(T, columns_attr, getattr(T, columns_attr)[::-1])
    got = make()
    assert got.headers == [c.header for c in getattr(T, columns_attr)]
    assert _by_header(got) == want


def test_inventory_cells_by_name():
    t = T.inventory_table(_inputs(inventory=INVENTORY))
    rows = _by_header(t)
    a, b = rows          # natural order of the file names: a.csv first
    assert a["file"].text == "raw/a.csv" and a["#"] == Cell("2", None, "num")
    assert a["run"] == Cell("run-a", "#run-run-a", None)
    assert b["origin"] == Cell("emulated (SYNTHETIC)", None, "synthetic")
    assert b["status"] == Cell("rejected", None, "bad") and b["sha256, first 8"].text == "digestA_"
    assert b["samples"] == Cell("1200", None, "num") and b["length (s)"].text == "1.2"


def test_every_table_has_unique_column_names_and_widths():
    tables = [T.INVENTORY_COLUMNS, T.REJECTED_COLUMNS, T.STROKE_COLUMNS, T.STICK_SLIP_COLUMNS,
              T.STEP_COLUMNS, T.KNEE_COLUMNS, T.AIR_COLUMNS, TV.PAPER_COLUMNS, TV.CHECK_COLUMNS,
              TV.CALIBRATION_COLUMNS, TV.TREND_COLUMNS, TD.DECISION_COLUMNS, TD.LOSO_COLUMNS,
              TD.WHATIF_COLUMNS, TV.OOS_FAIL_COLUMNS, TV.SKIPPED_COLUMNS]
    for cols in tables:
        names = [c.name for c in cols]
        assert len(set(names)) == len(names), names
        assert all(c.width for c in cols), names


def test_validation_verdict_classes_by_name():
    rows = [{"key": "simulation.reservoir.c_re", "paper": 0.5, "simulation": 0.51,
             "verdict_simulation": "pass", "experiment": 0.6, "verdict_experiment": "fail",
             "allowed": 0.05, "note": ""}]
    t = TV.validation_table(_inputs(validation={"paper": {"rows": rows}}))
    (r,) = t.rows
    cells = {c.name: cell for c, cell in zip(t.columns, r)}
    assert cells["verdict_simulation"] == Cell("pass", None, "ok")
    assert cells["verdict_experiment"] == Cell("(fail)", None, None)     # not counted
    checks = TV.validation_table(_inputs(validation={"checks": [{"name": "x", "passed": False}]}))
    assert checks.names == [c.name for c in TV.CHECK_COLUMNS]
    assert checks.column("passed") == [Cell("FAIL", None, "bad")]


def test_pdf_markup_gives_weasyprint_break_opportunities_without_elements():
    """Issue 29.2: the PDF's HTML has no <wbr> elements (each was one more box to style and
    lay out); a zero-width space keeps the break opportunity, so a long name still wraps."""
    from pipeline.report.render import breakable, pdf_markup

    cell = str(breakable("a_very_long_folder_name_without_any_spaces/raw/emulated_file_name.mcap"))
    assert "<wbr>" in cell
    out = pdf_markup(f"<td>{cell}</td>")
    assert "<wbr>" not in out and out.count("\u200b") == cell.count("<wbr>")
    assert out.replace("\u200b", "") == f"<td>{cell.replace('<wbr>', '')}</td>"
