"""Every CSV the pipeline writes goes through here: cells safe for spreadsheets, bounded.

A lab engineer opens inventory.csv, steps.csv, knee.csv, trends.csv, decision.csv, ... in
Excel or LibreOffice, and their text cells carry metadata from the rigs' logs (rig_id,
operator, notes): a cell `=HYPERLINK(...)`, `@SUM(A1:A9)` or `+cmd|...` would be run as a
formula. So, per OWASP's "CSV injection" rule, a *text* cell that starts with `=`, `+`, `-`,
`@`, a TAB or a CR gets a leading single quote (the spreadsheet shows the text, not a formula).
A cell that already starts with a quote gets one more, so `read_csv` can take exactly one
away again: what the pipeline reads back is what it wrote. Numbers are never touched: numeric
columns are not text, and a text cell that is a plain number (`-1.5`, `+3e5`) stays a number.

A text cell longer than MAX_CELL_CHARS is cut there, ending in a marker that says how much
was cut (an MCAP with 100 000 channels gave a 768 912-character `notes` cell; Excel holds
32 767 characters per cell, Python's csv module reads 131 072 by default).
"""
from __future__ import annotations

import re
from typing import IO

import pandas as pd

from pipeline.formats.precision import FLOAT_FORMAT, csv_ready

#: characters a spreadsheet takes as the start of a formula (OWASP), plus the quote itself
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")
QUOTE = "'"
#: longest text cell written, marker included (under Excel's 32 767 and csv's 131 072)
MAX_CELL_CHARS = 32_000
_NUMBER = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")


def cut_marker(n_cut: int) -> str:
    return f" ... [cut: {n_cut} more characters; cells hold at most {MAX_CELL_CHARS}]"


def safe_cell(value):
    """One cell as written: a text cell quoted if a spreadsheet would read a formula in it,
    and cut to MAX_CELL_CHARS with a marker; anything that is not a str is returned as is."""
    if not isinstance(value, str) or not value:
        return value
    if len(value) > MAX_CELL_CHARS:
        marker = cut_marker(0)
        keep = MAX_CELL_CHARS - len(marker) - 8
        value = value[:keep] + cut_marker(len(value) - keep)
    if value[0] == QUOTE or (value.startswith(FORMULA_START) and not _NUMBER.fullmatch(value)):
        return QUOTE + value
    return value


def long_cells(df: pd.DataFrame, key: str) -> list[dict]:
    """The text cells of `df` that safe_cell cuts (longer than MAX_CELL_CHARS), in full:
    [{key: the row's `key` cell, "column": name, "text": the whole text}], for a side file
    beside the CSV, so that what the CSV cuts is not lost (the report shows it whole)."""
    out = []
    for col in df.columns:
        if not (df[col].dtype == object or pd.api.types.is_string_dtype(df[col].dtype)):
            continue
        for k, v in zip(df[key], df[col]):
            if isinstance(v, str) and len(v) > MAX_CELL_CHARS:
                out.append({key: k, "column": col, "text": v})
    return out


def restore_long_cells(df: pd.DataFrame, cells: list[dict], key: str) -> pd.DataFrame:
    """`df` (as read back from its CSV) with the cells of `long_cells` whole again."""
    if not cells:
        return df
    out = df.copy()
    for c in cells:
        col = c.get("column")
        if col not in out.columns:
            continue
        rows = out[key] == c.get(key)
        out[col] = out[col].astype(object)
        out.loc[rows, col] = c.get("text")
    return out


def unquote_cell(value):
    """The inverse of safe_cell's quote (not of the cut): one leading quote removed."""
    if isinstance(value, str) and value.startswith(QUOTE):
        return value[1:]
    return value


def safe_frame(df: pd.DataFrame) -> pd.DataFrame:
    """A copy of `df` whose text columns (object / string dtype) pass through safe_cell;
    numeric, boolean and date columns are left exactly as they are."""
    out = df.copy()
    for col in out.columns:
        if out[col].dtype == object or pd.api.types.is_string_dtype(out[col].dtype):
            out[col] = out[col].map(safe_cell, na_action="ignore")
    return out


def write_csv(fh: IO[str], df: pd.DataFrame, **kwargs) -> None:
    """`df.to_csv(fh, index=False, **kwargs)` with safe cells and floats at the project's
    stated precision (pipeline.formats.precision: FLOAT_FORMAT, also for floats held in object
    columns): the one way tables are written as CSV (inventory, steps, knee, strokes, runs,
    trends, decision, what-if, ...)."""
    kwargs.setdefault("index", False)
    kwargs.setdefault("float_format", FLOAT_FORMAT)
    safe_frame(csv_ready(df)).to_csv(fh, **kwargs)


def read_csv(path, **kwargs) -> pd.DataFrame:
    """`pd.read_csv(path, **kwargs)` of a table written by write_csv, the quotes taken off its
    text cells again."""
    df = pd.read_csv(path, **kwargs)
    for col in df.columns:
        if df[col].dtype == object or pd.api.types.is_string_dtype(df[col].dtype):
            df[col] = df[col].map(unquote_cell, na_action="ignore")
    return df
