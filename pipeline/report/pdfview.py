"""The PDF's view of the report context: the same report with its appendix bounded, so the PDF
stays readable (main body at most about 12 A4 pages) and its rendering cost fixed however
many runs the project holds. Every cut is said where it is made; the HTML keeps everything."""
from __future__ import annotations

import dataclasses

from pipeline.report.attach import ATTACHED, attachment_name, pdf_attachments
from pipeline.report.cells import Cell, Table
from pipeline.report.params import ReportParams


def _run_priority(sec: dict) -> int:
    """0 rejected / recovered, 1 a problem reading it, 2 a flagged row (excluded fit, stalled
    stroke, ...), 3 stick-slip or stall events, 4 the rest."""
    if sec["status"] in ("rejected", "recovered"):
        return 0
    if sec["problem"]:
        return 1
    if any(c.cls in ("bad", "warn") for tab in sec["tables"] for row in tab.rows for c in row):
        return 2
    if any(tab.id.startswith("tab-stickslip") for tab in sec["tables"]):
        return 3
    return 4


#: longest cell text the PDF prints (the HTML holds every cell whole, escaped)
PDF_MAX_CELL_CHARS = 2000


def _bound_cell(c: Cell) -> Cell:
    if len(c.text) <= PDF_MAX_CELL_CHARS:
        return c
    cut = len(c.text) - PDF_MAX_CELL_CHARS
    return dataclasses.replace(c, text=c.text[:PDF_MAX_CELL_CHARS]
                               + f" ... [PDF: {cut} more characters; the HTML report holds the whole text]")


def _trim_table(tab: Table, max_rows: int) -> Table:
    """At most `max_rows` rows: the flagged ones (cells of class bad / warn) first, then the
    others in order; the rows kept stay in their order, and the note says what is left out.
    A cell's text is cut at PDF_MAX_CELL_CHARS, saying so."""
    if not tab.absent and any(len(c.text) > PDF_MAX_CELL_CHARS for row in tab.rows for c in row):
        tab = dataclasses.replace(tab, rows=[[_bound_cell(c) for c in row] for row in tab.rows])
    if tab.absent or len(tab.rows) <= max_rows:
        return tab
    flagged = [i for i, row in enumerate(tab.rows) if any(c.cls in ("bad", "warn") for c in row)]
    flagged_set = set(flagged)
    rest = [i for i in range(len(tab.rows)) if i not in flagged_set]
    keep = sorted((flagged + rest)[:max_rows])
    note = (f"PDF: {len(keep)} of {len(tab.rows)} rows ({'flagged rows first, then ' if flagged else ''}"
            f"in order); every row is in the HTML report of the same build.")
    return dataclasses.replace(tab, rows=[tab.rows[i] for i in keep],
                               note=f"{tab.note} {note}".strip())


def pdf_run_indices(runs: list[dict], params: ReportParams) -> list[int]:
    """Indices (in order) of the run sections the PDF holds: all, or the
    params.pdf_max_run_sections first by priority (see pdf_view)."""
    if len(runs) <= params.pdf_max_run_sections:
        return list(range(len(runs)))
    order = sorted(range(len(runs)), key=lambda i: (_run_priority(runs[i]), -i))
    return sorted(order[:params.pdf_max_run_sections])


def pdf_view(context: dict, params: ReportParams) -> dict:
    """The context of the PDF: the same report with its length bounded, so the PDF stays
    readable (and its rendering cost fixed) however many runs the project holds.

    Tables longer than params.pdf_max_table_rows keep their flagged rows first; run detail
    sections are kept for at most params.pdf_max_run_sections runs, by priority (rejected or
    recovered, problems, flagged rows, stick-slip events, then the most recent in inventory
    order); file lists of the provenance likewise. Every cut is said where it is made; the
    HTML (`context` itself) keeps everything.
    """
    k = params.pdf_max_table_rows
    ctx = dict(context)
    ctx["medium"] = "pdf"
    tables, ctx["attachments"] = pdf_attachments(context["tables"])
    ctx["tables"] = {name: _trim_table(tab, k) for name, tab in tables.items()}
    runs = context["runs"]
    ctx["runs"] = runs
    n_max = params.pdf_max_run_sections
    if len(runs) > n_max:
        kept = pdf_run_indices(runs, params)
        ctx["runs"] = [runs[i] for i in kept]
        ctx["runs_note"] = (
            f"The PDF shows the detail sections of {len(kept)} of {len(runs)} input files: "
            "first those rejected or partly recovered, with a problem, with a flagged fit or "
            "stroke, or with stick-slip or stall events, then the most recent. Every file has "
            "its section in the HTML report of the same build.")
        anchors = {r["anchor"] for r in ctx["runs"]}
        ctx["tables"] = {name: _unlink(tab, anchors) for name, tab in ctx["tables"].items()}
    ctx["runs"] = _without_attached(ctx["runs"], context["tables"], ctx["attachments"])
    prov = dict(context["provenance"])
    n_hash = params.pdf_max_hash_rows
    for key in ("files", "raw_files"):
        items = list(prov.get(key, []))
        if len(items) > n_hash:
            prov[key] = items[:n_hash]
            prov[f"{key}_note"] = (f"PDF: {n_hash} of {len(items)} files listed; every file "
                                   "and its sha256 is in the HTML report of the same build.")
    ctx["provenance"] = prov
    return ctx


def _without_attached(runs: list[dict], tables: dict[str, Table],
                      attachments: list[tuple[str, str, bytes]]) -> list[dict]:
    """The run sections with their per-run tables of a table the PDF attaches and summarises
    per run (per-stroke rows, events: tab-strokes-RUN holds rows of tab-strokes) left out,
    and a note that says where those rows are (attach.py). A step run keeps its one row
    (the PDF shows the flagged step fits themselves)."""
    attached = {name for name, _, _ in attachments}
    full = {}
    for d in ATTACHED:
        t = tables.get(d.key)
        if (not d.flagged_rows and t is not None and t.number is not None
                and attachment_name(t) in attached):
            full[t.id] = (t, attachment_name(t))
    out = []
    for sec in runs:
        keep, moved = [], []
        for tab in sec["tables"]:
            whole = next((full[i] for i in full if tab.id.startswith(i + "-")), None)
            if whole is None:
                keep.append(tab)
            else:
                moved.append((tab, *whole))
        if not moved:
            out.append(sec)
            continue
        said = "; ".join(f"{len(tab.rows)} row(s) of Table {whole.number} ({whole.title}) "
                         f"are in {name}" for tab, whole, name in moved)
        out.append(dict(sec, tables=keep,
                        attached_note=f"In the PDF, this run's {said}, attached to this PDF "
                                      "whole; the table's summary has a row for this run. The "
                                      "HTML report shows these rows here."))
    return out


def _unlink(tab: Table, anchors: set[str]) -> Table:
    """Drop links to run sections the PDF does not hold."""
    def cell(c: Cell) -> Cell:
        if c.href and c.href.startswith(("#run-", "#file-")) and c.href[1:] not in anchors:
            return dataclasses.replace(c, href=None)
        return c
    return dataclasses.replace(tab, rows=[[cell(c) for c in row] for row in tab.rows])
