"""pipeline/formats/csvcells.py with pandas' string dtype and mixed text columns (issue 28
item 5: kills what tests/test_csvcells.py let survive)."""
from __future__ import annotations

import io

import numpy as np
import pandas as pd

from pipeline.formats.csvcells import (MAX_CELL_CHARS, long_cells, read_csv, safe_cell,
                                       safe_frame, write_csv)


def test_string_dtype_columns_are_made_safe_and_read_back():
    df = pd.DataFrame({"rig_id": pd.array(["=cmd|x", "rig-1", "-1.5"], dtype="string"),
                       "n": [1, 2, 3]})
    safe = safe_frame(df)
    assert safe["rig_id"].tolist() == ["'=cmd|x", "rig-1", "-1.5"]
    buf = io.StringIO()
    write_csv(buf, df)
    assert "'=cmd|x" in buf.getvalue()
    back = read_csv(io.StringIO(buf.getvalue()), dtype={"rig_id": "string"})
    assert back["rig_id"].tolist() == ["=cmd|x", "rig-1", "-1.5"]
    assert back["n"].tolist() == [1, 2, 3]


def test_safe_cell_quotes_formulas_and_quotes_only():
    assert safe_cell("plain") == "plain" and safe_cell("") == ""
    assert safe_cell("'quoted") == "''quoted"
    assert safe_cell("=1+1") == "'=1+1" and safe_cell("@SUM(A1)") == "'@SUM(A1)"
    assert safe_cell("-abc") == "'-abc" and safe_cell("+3e5") == "+3e5"
    assert safe_cell(5) == 5 and safe_cell(None) is None


def test_long_cells_lists_only_long_text_cells():
    long = "x" * (MAX_CELL_CHARS + 1)
    df = pd.DataFrame({"run_id": ["a", "b", "c"], "notes": ["short", long, np.nan],
                       "n": [1, 2, 3]})
    assert long_cells(df, "run_id") == [{"run_id": "b", "column": "notes", "text": long}]
    ok = pd.DataFrame({"run_id": ["a"], "notes": ["x" * MAX_CELL_CHARS]})
    assert long_cells(ok, "run_id") == []


def test_the_documented_cell_limit_is_32000_characters():
    """docs/ingest.md: text cells longer than 32 000 characters (under Excel's 32 767) are cut
    to 32 000 with the marker '... [cut: N more characters; cells hold at most 32000]'
    (seed-2 survivor csvcells.py:29, 32000 -> 32001)."""
    assert safe_cell("x" * 32_000) == "x" * 32_000
    cut = safe_cell("x" * 32_001)
    assert len(cut) <= 32_000 and cut.endswith("more characters; cells hold at most 32000]")
    assert safe_cell("y" * 40_000).startswith("y" * 31_000)
