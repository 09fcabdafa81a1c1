"""The PDF's long per-row tables as attachments (issue 29.2): each is attached to the PDF
whole, as a CSV file of the cells the HTML shows, and the PDF's page shows a short summary
of it instead (per run, or per origin) that keeps every flagged row in view and says where
the full table is. The HTML shows every table in full, as before.

Why: those tables were most of the PDF's pages and of its rendering time (WeasyPrint lays
out every cell: about 1 ms each), and the PDF showed only their first 40 rows anyway
(report.pdf_max_table_rows); attached, the PDF holds every row.

Decided table by table (docs/reports.md, "The PDF's attachments"): attached are the run
inventory, the step fits, the per-stroke table, the stick-slip events and the air balance
per cycle (`ATTACHED`). Not attached: the rejected files (Table 6, whole: every file and
reason), the main body's tables and the validation, calibration and what-if tables
(results a reviewer reads row by row).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import math
from dataclasses import dataclass

from pipeline.report.cells import Cell, Column, Table

FLAGGED = ("bad", "warn")          # a cell of these classes flags its row (pdfview: first)


@dataclass(frozen=True)
class Digest:
    """How the PDF summarises one attached table: rows grouped by the texts of `by`
    (first-seen order), with their count (`rows_header`), the spread of the numeric `ranges`
    columns (min - max of the shown numbers), the counts of each text of `counts` (e.g.
    "extend 6, retract 6"), and the flagged rows named by their `label` column with the
    columns that flag them. `flagged_rows`: the PDF shows the flagged rows themselves,
    every column (the step fits: their flags and reasons), and the groups in its note."""

    key: str                               # the context's table key
    what: str                              # "per run", ...
    by: tuple[str, ...]
    rows_header: str
    label: str
    ranges: tuple[str, ...] = ()
    counts: str | None = None
    flagged_rows: bool = False


ATTACHED = (
    Digest("inventory", "per origin, kind and exhaust", ("origin", "kind", "exhaust"), "files",
           "index", ranges=("rate_hz", "length_s"), counts="status"),
    Digest("steps", "per origin and supply", ("origin", "p_s_bar"), "fits", "run",
           counts="status", flagged_rows=True),
    Digest("strokes", "per run", ("run",), "strokes", "stroke",
           ranges=("peak_v", "p_r_start_bar", "air_g"), counts="direction"),
    Digest("stick_slip", "per run", ("run",), "events", "stroke",
           ranges=("duration_s", "v_min"), counts="kind"),
    Digest("air", "per run", ("run", "origin"), "cycles", "cycle",
           ranges=("captured_g", "supplied_g", "ratio")),
)
ATTACHED_KEYS = tuple(d.key for d in ATTACHED)
#: more groups than this of one unflagged row each (a step run's one stroke) are counted in
#: one summary row; fewer keep a row each (every run named)
MERGE_SINGLE_MIN = 10


def attachment_name(tab: Table) -> str:
    """The file name of `tab` attached to the PDF: table-08-strokes.csv (its number, its id)."""
    if tab.number is None:
        raise ValueError(f"report table {tab.id} has no number: it cannot be attached by name")
    return f"table-{tab.number:02d}-{tab.id.removeprefix('tab-')}.csv"


def _flags(tab: Table, row: list[Cell]) -> list[str]:
    return [col.name for col, c in zip(tab.columns, row) if c.cls in FLAGGED]


def table_csv(tab: Table) -> bytes:
    """Every row of `tab` as CSV (UTF-8): its headers as the reader sees them, the cells' text
    as the HTML shows it, and a last column `flagged` naming the columns whose cell is flagged
    (the colour of a cell in the HTML and the PDF)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow([c.header for c in tab.columns] + ["flagged"])
    for row in tab.rows:
        w.writerow([c.text for c in row] + [" ".join(_flags(tab, row))])
    return out.getvalue().encode("utf-8")


def _number(text: str) -> float:
    try:
        v = float(text.replace("−", "-"))
    except ValueError:
        return math.nan
    return v if math.isfinite(v) else math.nan


def _spread(cells: list[Cell]) -> str:
    """min - max of the shown numbers (their own text), "–" when none is a number."""
    vals = [(v, c.text) for c in cells if not math.isnan(v := _number(c.text))]
    if not vals:
        return "–"
    lo, hi = min(vals)[1], max(vals)[1]
    return lo if lo == hi else f"{lo} – {hi}"


def _counted(texts: list[str]) -> str:
    seen: dict[str, int] = {}
    for t in texts:
        seen[t] = seen.get(t, 0) + 1
    return ", ".join(f"{t} {n}" for t, n in seen.items())


def _groups(tab: Table, d: Digest) -> list[list[list[Cell]]]:
    idx = [tab.index(n) for n in d.by]
    groups: dict[tuple, list] = {}
    for row in tab.rows:
        groups.setdefault(tuple(row[i].text for i in idx), []).append(row)
    return list(groups.values())


def _note(tab: Table, d: Digest, name: str, shown: str) -> str:
    return (f"{shown} All {len(tab.rows)} rows are attached to this PDF as {name} (with a "
            "column naming the flagged cells) and shown in the HTML report.")


def digest(tab: Table, d: Digest) -> Table:
    """The PDF's summary of the full table `tab` (numbered, with rows), as its `Digest` says."""
    name = attachment_name(tab)
    groups = _groups(tab, d)
    if d.flagged_rows:
        flagged = [row for row in tab.rows if _flags(tab, row)]
        by = ", ".join(tab.columns[tab.index(n)].header for n in d.by)
        parts = "; ".join(
            f"{' '.join(g[0][tab.index(n)].text for n in d.by)}: {len(g)}"
            + (f" ({_counted([r[tab.index(d.counts)].text for r in g])})" if d.counts else "")
            for g in groups)
        shown = (f"PDF: the {len(flagged)} flagged of {len(tab.rows)} {d.rows_header} "
                 f"(every column); {d.rows_header} per {by}: {parts}.")
        return dataclasses.replace(tab, rows=flagged, title=f"{tab.title}: the flagged rows",
                                   note=f"{tab.note} {_note(tab, d, name, shown)}".strip())
    cols = [tab.columns[tab.index(n)] for n in d.by]
    cols.append(Column("n_rows", d.rows_header, 5, cls="num"))
    if d.counts:
        cols.append(Column("counts", tab.columns[tab.index(d.counts)].header, 10))
    for n in d.ranges:
        cols.append(Column(f"range_{n}", f"{tab.columns[tab.index(n)].header}, min – max", 9))
    label = tab.columns[tab.index(d.label)].header
    cols.append(Column("flagged", f"flagged column: {label} of the rows", 14))
    out = Table(tab.id, f"{tab.title}: summary {d.what}", cols, compact=True,
                number=tab.number)
    li = tab.index(d.label)
    # groups of one unflagged row (a step run's one stroke) are counted together in one row
    single = [g[0] for g in groups if len(g) == 1 and not _flags(tab, g[0])]
    if len(single) > MERGE_SINGLE_MIN:
        shown_groups = [g for g in groups if len(g) > 1 or _flags(tab, g[0])] + [single]
    else:
        single, shown_groups = None, groups
    merged = f"{len(single or ())} others: one row each, none flagged"
    for g in shown_groups:
        first = g[0]
        if g is single:
            values = {n: (merged if i == 0 else "–") for i, n in enumerate(d.by)}
            hrefs = None
        else:
            values = {n: first[tab.index(n)].text for n in d.by}
            hrefs = {n: first[tab.index(n)].href for n in d.by}
        values["n_rows"] = str(len(g))
        if d.counts:
            values["counts"] = _counted([r[tab.index(d.counts)].text for r in g])
        for n in d.ranges:
            values[f"range_{n}"] = _spread([r[tab.index(n)] for r in g])
        named: dict[str, list[str]] = {}          # flagging columns -> the rows' labels
        for r in g:
            if fl := _flags(tab, r):
                named.setdefault(", ".join(tab.columns[tab.index(f)].header for f in fl),
                                 []).append(r[li].text)
        values["flagged"] = ("; ".join(f"{k}: {', '.join(v)}" for k, v in named.items())
                             if named else "none")
        out.add(values, hrefs=hrefs, cls={"flagged": "warn" if named else None,
                                          **{n: None if g is single else first[tab.index(n)].cls
                                             for n in d.by}})
    shown = (f"PDF: a summary {d.what} of the {len(tab.rows)} {d.rows_header}, every flagged "
             "row named.")
    out.note = f"{tab.note} {_note(tab, d, name, shown)}".strip()
    return out


def pdf_attachments(tables: dict[str, Table]) -> tuple[dict[str, Table], list[tuple[str, str, bytes]]]:
    """The PDF's tables with each table of ATTACHED that has rows replaced by its digest, and
    the attachments: (file name, description, CSV bytes) in table order."""
    out, files = dict(tables), []
    for d in ATTACHED:
        tab = tables.get(d.key)
        if tab is None or tab.absent or not tab.rows:
            continue
        out[d.key] = digest(tab, d)
        files.append((attachment_name(tab),
                      f"Table {tab.number}. {tab.title}: all {len(tab.rows)} rows",
                      table_csv(tab)))
    return out, files
