"""attach.py: the PDF's summaries of the long per-row tables (issue 29.2). Each names every
flagged row, counts the rows, spreads the numbers; runs of one unflagged row each are
counted in one row only when there are many; the step fits show their flagged rows whole."""
from __future__ import annotations

import csv
import io

from pipeline.report.attach import (ATTACHED, MERGE_SINGLE_MIN, attachment_name, digest,
                                    table_csv)
from pipeline.report.cells import Column, Table

D = {d.key: d for d in ATTACHED}


def _strokes(runs: dict[str, list[tuple[str, bool]]]) -> Table:
    cols = [Column("run", "run"), Column("stroke", "#"), Column("direction", "direction"),
            Column("stall", "stall", cls=lambda s: "warn" if s else None),
            Column("peak_v", "peak |v| (m/s)"), Column("p_r_start_bar", "p_r at start (bar)"),
            Column("air_g", "air (g)")]
    t = Table("tab-strokes", "Per-stroke table", cols, number=8)
    for rid, strokes in runs.items():
        for i, (v, stall) in enumerate(strokes):
            t.add({"run": rid, "stroke": str(i), "direction": "extend" if i % 2 == 0 else "retract",
                   "stall": stall, "peak_v": v, "p_r_start_bar": "1.00", "air_g": "–"},
                  hrefs={"run": f"#run-{rid}"})
    return t


def test_strokes_summary_per_run_names_every_stalled_stroke():
    t = _strokes({"cyc": [("0.300", False), ("0.041", True), ("0.002", True)],
                  "step": [("0.171", False)]})
    s = digest(t, D["strokes"])
    assert s.id == t.id and s.number == 8 and "summary per run" in s.title
    rows = {r[0].text: {c.header: x.text for c, x in zip(s.columns, r)} for r in s.rows}
    assert list(rows) == ["cyc", "step"] and s.rows[0][0].href == "#run-cyc"
    assert rows["cyc"]["strokes"] == "3" and rows["cyc"]["direction"] == "extend 2, retract 1"
    assert rows["cyc"]["peak |v| (m/s), min – max"] == "0.002 – 0.300"       # as numbers
    assert rows["cyc"]["flagged column: # of the rows"] == "stall: 1, 2"
    assert rows["step"]["flagged column: # of the rows"] == "none"
    assert s.rows[0][-1].cls == "warn" and s.rows[1][-1].cls is None
    assert "All 4 rows are attached to this PDF as table-08-strokes.csv" in s.note
    assert attachment_name(t) == "table-08-strokes.csv"


def test_many_runs_of_one_unflagged_row_are_counted_in_one_row_a_flagged_one_keeps_its_own():
    many = {f"step{i}": [("0.1", False)] for i in range(MERGE_SINGLE_MIN + 1)}
    s = digest(_strokes({"cyc": [("0.3", False), ("0.2", False)], "bad": [("0.0", True)],
                         **many}), D["strokes"])
    assert [r[0].text for r in s.rows] == ["cyc", "bad",
                                           f"{MERGE_SINGLE_MIN + 1} others: one row each, none flagged"]
    assert s.rows[2][1].text == str(MERGE_SINGLE_MIN + 1) and s.rows[2][0].href is None
    few = digest(_strokes({f"step{i}": [("0.1", False)] for i in range(MERGE_SINGLE_MIN)}),
                 D["strokes"])
    assert len(few.rows) == MERGE_SINGLE_MIN                  # every run named


def test_step_fits_show_their_flagged_rows_whole_and_count_the_rest():
    cols = [Column("run", "run"), Column("origin", "origin"), Column("p_s_bar", "P_s (bar)"),
            Column("status", "status", cls=lambda s: None if s == "ok" else "warn"),
            Column("reason", "reason")]
    t = Table("tab-steps", "Step-response fits", cols, number=7, note="Fits.")
    for i, st in enumerate(["ok", "ok", "stalled", "ok"]):
        t.add({"run": f"r{i}", "origin": "simulation", "p_s_bar": "4" if i < 2 else "5",
               "status": st, "reason": "stopped at travel 0.27 m" if st != "ok" else ""})
    s = digest(t, D["steps"])
    assert s.columns == t.columns and [[c.text for c in r] for r in s.rows] == [
        ["r2", "simulation", "5", "stalled", "stopped at travel 0.27 m"]]
    assert "the 1 flagged of 4 fits" in s.note
    assert "simulation 4: 2 (ok 2); simulation 5: 2 (stalled 1, ok 1)" in s.note


def test_the_csv_holds_every_row_and_names_the_flagged_cells():
    t = _strokes({"cyc, with a comma": [("0.300", False), ("0.041", True)]})
    rows = list(csv.reader(io.StringIO(table_csv(t).decode("utf-8"))))
    assert rows[0] == t.headers + ["flagged"]
    assert rows[1:] == [["cyc, with a comma", "0", "extend", "no", "0.300", "1.00", "–", ""],
                        ["cyc, with a comma", "1", "retract", "yes", "0.041", "1.00", "–", "stall"]]
