"""Reports (issue 7): the HTML has the sections, tables and figures with the analysis' numbers,
escapes untrusted metadata, says "not available" for missing inputs; the PDF opens with the
headline numbers in its text; HTML, SVG and PDF are byte-identical across renders."""
from __future__ import annotations

import argparse
import dataclasses
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import ParamsError
from pipeline.params import build
from pipeline.report import figures as F
from pipeline.report.build import build_context
from pipeline.report.cells import PA_PER_BAR, fmt, fmt_interval, frame_or
from pipeline.report.data import Absent, load_inputs
from pipeline.report.params import ReportParams
from pipeline.report.provenance import param_differences
from pipeline.report.render import breakable, render_html, render_pdf

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "raw" / "emulated"
EVIL = "<script>alert(1)</script>"
# a cyclic reservoir run, a rejected file and the 6 bar step sweep (9 levels: a knee)
FILES = ["emu-01_20261212T0302_cyclic_reservoir.mcap",
         "emu-01_20261212T0400_cyclic_atmosphere_unknown-unit.csv"] + [
    f"emu-01_20261212T03{m}_step_ps6_pr{p}.mcap" for m, p in
    (("40", "0"), ("42", "0.5"), ("44", "1"), ("46", "1.5"), ("48", "2"), ("50", "2.5"),
     ("52", "3"), ("54", "3.5"), ("56", "4"))]

RP = ReportParams(step_supply_gauge_pa=6.0e5)    # the sweep of FILES
PROVENANCE = {"commit": "0123456789abcdef" * 2 + "01234567", "dirty": False,
              "built": "2026-12-13T00:00:00Z", "built_from": "test", "data_span": "test",
              "command": "pytest", "platform": "test", "params_path": "params.yaml",
              "params_sha256": "ab" * 32, "params_diffs": [("fit.kappa", "1.3", "1.4")],
              "params_other_blocks": ["model"], "files": [("a.csv", "cd" * 32, 12)],
              "raw_files": [], "packages": [("numpy", np.__version__)]}

VALIDATION = {
    "synthetic": True, "model_variant_before": "paper-figures",
    "model_variant_after": "calibrated(paper-figures)",
    "comparisons": {
        "before": {"counts": {"pass": 1, "fail": 1, "n/a": 0},
                   "scalars": [{"quantity": "peak_v_extend_m_s", "scenario": "cyclic-reservoir",
                                "difference": 0.06, "allowed": 0.02, "verdict": "fail"}]},
        "after": {"counts": {"pass": 2, "fail": 0, "n/a": 0},
                  "scalars": [{"quantity": "peak_v_extend_m_s", "scenario": "cyclic-reservoir",
                               "difference": -0.01, "allowed": 0.02, "verdict": "pass"}],
                  "tau_c": [{"quantity": "tau_c_s", "scenario": "step ps6bar pr0bar",
                             "difference": 0.004, "allowed": 0.05, "verdict": "pass"}]}},
    "paper": {"after": [{"key": "experiment.step.c_re", "paper": 0.5, "simulation": 0.4775,
                         "experiment": 0.4783, "verdict_simulation": "pass",
                         "verdict_experiment": "pass", "allowed": 0.1, "note": EVIL}],
              "counts_after": {"experiment": {"pass": 1, "fail": 0, "n/a": 0}}},
    "calibration": {"runs": ["emu-01_20261212T0302_cyclic_reservoir"], "synthetic": True,
                    "start_model": "paper-figures", "rms_scaled_before": 22.4,
                    "rms_scaled_after": 0.43,
                    "estimates": [{"name": "coulomb_retract_n", "value": 22.709, "stderr": 0.197,
                                   "lo": 22.32, "hi": 23.10, "initial": 5.0, "min": 0.0,
                                   "max": 150.0, "at_bound": False, "identifiable": True,
                                   "reason": "ok"}]},
}


class _Collect(HTMLParser):
    """ids, tag counts, and the rows of each table (by the id of its enclosing block)."""

    def __init__(self):
        super().__init__()
        self.ids, self.svgs_in, self.rows = set(), {}, {}
        self._stack: list[str] = []
        self._block = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids.add(a["id"])
            if a["id"].startswith(("tab-", "fig-")) and tag in ("div", "figure"):
                self._block = a["id"]
        if tag == "svg" and self._block:
            self.svgs_in[self._block] = self.svgs_in.get(self._block, 0) + 1
        if tag == "tr" and self._block:
            self.rows[self._block] = self.rows.get(self._block, 0) + 1


@pytest.fixture(scope="module")
def processed(tmp_path_factory, params):
    """ingest -> kinematics -> fit of a few shipped (SYNTHETIC) logs, and a validation.json."""
    from pipeline.ingest.api import ingest_paths
    from pipeline.ingest.params import IngestParams
    from pipeline.stages.fit import fit_ingest_dir, fit_params, write_tables
    from pipeline.stages.kinematics import kinematics_ingest_dir, kinematics_params

    root = tmp_path_factory.mktemp("processed")
    ing, kin, fit, val = (root / n for n in ("ingest", "kinematics", "fit", "validation"))
    ingest_paths([RAW / f for f in FILES], ing, build(IngestParams, params["ingest"], "ingest"))
    inv = pd.read_csv(ing / "inventory.csv", dtype=str, keep_default_na=False)
    inv.loc[0, "meta_notes"] = EVIL          # untrusted metadata must appear as text
    inv.to_csv(ing / "inventory.csv", index=False)
    strokes, events, runs, _ = kinematics_ingest_dir(ing, kin, kinematics_params(params))
    for name, table in (("strokes.csv", strokes), ("stick_slip.csv", events),
                        ("runs.csv", runs)):
        table.to_csv(kin / name, index=False)
    steps, knee, _ = fit_ingest_dir(ing, fit_params(params))
    write_tables(fit, steps, knee)
    val.mkdir()
    (val / "validation.json").write_text(json.dumps(VALIDATION))
    return {"ingest": ing, "kinematics": kin, "fit": fit, "validation": val,
            "knee": knee, "steps": steps, "inventory": inv}


def _reference():
    import yaml

    return yaml.safe_load((ROOT / "reference" / "paper-reference.yaml").read_text())


@pytest.fixture(scope="module")
def rendered(processed):
    p = processed
    inputs = load_inputs(p["ingest"], p["kinematics"], p["fit"], p["validation"])
    ctx = build_context(inputs, RP, PROVENANCE, _reference())
    html = render_html(ctx)
    return inputs, ctx, html


def test_html_sections_tables_and_figures_carry_the_analysis(processed, rendered):
    inputs, ctx, html = rendered
    c = _Collect()
    c.feed(html)
    for sec in ("findings", "methods", "results", "appendix", "runs", "provenance", "contents"):
        assert sec in c.ids
    # page 1 / first screen: the findings come before the contents, the methods and the rest
    order = [html.index(f'id="{s}"') for s in ("findings", "tab-findings", "fig-tau", "contents",
                                               "methods", "results", "appendix")]
    assert order == sorted(order)
    # every figure that has data is an inline SVG (no <img>, no external reference)
    for fig in ("fig-overlay", "fig-chambers", "fig-cycle", "fig-peak-speed",
                "fig-steps", "fig-tau", "fig-fit", "fig-validation"):
        assert c.svgs_in.get(fig) == 1, fig
    assert c.svgs_in.get("fig-v-res", 0) >= 1   # (the run sections' figures follow it)
    # figures and tables are numbered in body order; the text refers to them by number
    nums = [int(n) for n in re.findall(r"<b>Figure (\d+)\. ", html)]
    assert nums == sorted(nums) and nums[0] == 1
    assert '<a href="#fig-tau">Figure 1</a>' in html and "Table 1. " in html
    # the appendix is collapsed in the HTML
    assert html.index("<details") < html.index('id="tab-inventory"') < html.index("</details>")
    assert "<img" not in html and "<link" not in html and "<metadata>" not in html
    assert re.findall(r'(?:src|href)="(?!#)', html) == []       # only links inside the page
    assert "not available: no readable cyclic atmosphere run" in html   # not in this subset
    assert "fig-stickslip" in c.ids      # the subset has no stick-slip run: said, not drawn
    # inventory: header + one row per file; rejected table names the unknown unit
    assert c.rows["tab-inventory"] == 1 + len(FILES)
    assert "column &#39;pA&#39; has unknown unit [psig]" in html
    # every run has a detail section reachable from the inventory
    for rid in processed["inventory"]["run_id"]:
        if rid:
            assert f'id="run-{rid}"' in html and f'href="#run-{rid}"' in html
    # knee / C_re numbers of the fit appear as computed (not placeholders)
    knee = processed["knee"]
    row = knee[(knee["status"] == "ok")].iloc[0]
    c_re = fmt_interval(row["c_re"], row["c_re_lo"], row["c_re_hi"])
    assert c_re in html and re.search(r"\d\.\d+ \[\d\.\d+, \d\.\d+\]", c_re)
    # the step table: no row for the rejected file, rows in numeric p_r0 order, tau rounded
    # to its interval
    steps = processed["steps"]
    read = steps[steps["status"] != "ingest_rejected"]
    assert len(read) == len(steps) - 1
    assert c.rows["tab-steps"] == 1 + len(read)
    step_rows = ctx["tables"]["steps"].rows
    p_r0 = [float(r[3].text) for r in step_rows]
    assert p_r0 == sorted(p_r0) and p_r0[:3] == [0.0, 0.5, 1.0]
    for rec in read.to_dict("records"):
        assert fmt_interval(rec["tau_c_s"], rec["tau_c_lo_s"], rec["tau_c_hi_s"]) in html
    # strokes of the cyclic run, stick-slip events, validation and calibration tables
    st = pd.read_csv(processed["kinematics"] / "strokes.csv")
    assert c.rows["tab-strokes"] == 1 + len(st)
    assert c.rows["tab-validation"] == 2 and "22.71 [22.32, 23.10]" in html
    assert "PASS" in html                                   # 3 pass, 0 fail after calibration
    # no share above 100 % as a result: the air balance is a check with its tolerance
    assert "of the supplied air" not in html and "Air balance check" in html
    # synthetic data labelled in the summary, tables and legends
    assert "emulated (SYNTHETIC)" in html and 'class="tag-synthetic">SYNTHETIC' in html
    assert "emulated rig emu-01 (SYNTHETIC)" in html        # figure legend text (SVG text)


def test_untrusted_metadata_is_escaped(rendered):
    _, _, html = rendered
    assert EVIL not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html.replace("<wbr>", "")
    assert str(breakable("a/b_" + EVIL)) == "a/<wbr>b_<wbr>&lt;script&gt;alert(1)&lt;/<wbr>script&gt;"


def test_missing_inputs_are_shown_not_available(processed, tmp_path):
    inputs = load_inputs(processed["ingest"], processed["kinematics"], tmp_path / "nofit", None)
    assert isinstance(inputs.steps, Absent) and not inputs.steps
    html = render_html(build_context(inputs, ReportParams(), PROVENANCE, {}))
    assert f"not available: {tmp_path / 'nofit' / 'steps.csv'} does not exist" in html
    assert "not available: no validation folder was given to `aircap report`" in html
    c = _Collect()
    c.feed(html)
    assert "fig-tau" in c.ids and "fig-tau" not in c.svgs_in
    # a malformed CSV is a reason, not a crash
    bad = tmp_path / "badfit"
    bad.mkdir()
    (bad / "steps.csv").write_text("run_id,oops\nx,1\n")
    (bad / "knee.csv").write_bytes(b"")
    inputs = load_inputs(None, None, bad, None)
    assert "lacks column(s) tau_c_s, status" in inputs.steps.reason
    assert inputs.knee.reason.endswith("knee.csv is empty")
    html = render_html(build_context(inputs, ReportParams(), PROVENANCE, {}))
    assert "not available: no ingest folder was given" in html


@pytest.fixture(scope="module")
def pdf_html(rendered):
    """The PDF's HTML (pdf_view, as the stage renders it) and the PDF, rendered once."""
    from pipeline.report.pdfview import pdf_view

    view = pdf_view(rendered[1], RP)
    html = render_html(view)
    return html, render_pdf(html, attachments=view["attachments"])


def test_pdf_opens_with_headline_numbers_and_is_deterministic(processed, rendered, pdf_html):
    import io

    import pypdf

    from pipeline.report.pdfview import pdf_view

    html, pdf = pdf_html
    assert pdf == render_pdf(html, attachments=pdf_view(rendered[1], RP)["attachments"])
    reader = pypdf.PdfReader(io.BytesIO(pdf))
    assert 8 <= len(reader.pages) <= 40
    text = " ".join(p.extract_text() for p in reader.pages)
    text = re.sub(r"\s+", " ", text)
    knee = processed["knee"]
    row = knee[knee["status"] == "ok"].iloc[0]
    # C_re as the report prints it: rounded to its interval (issue 25 widened the interval)
    from pipeline.report.cells import fmt_interval
    assert fmt_interval(row["c_re"], row["c_re_lo"], row["c_re_hi"]).split(" [")[0] in text
    assert "SYNTHETIC" in text and "page 1 of" in text
    assert "CreationDate" not in reader.metadata if reader.metadata else True


def test_pdf_shows_the_figures_as_png_drawn_with_the_html_svgs(rendered, pdf_html):
    """Issue 29.2: the PDF's HTML embeds each figure as a PNG (report.pdf_figure_dpi) and no
    inline SVG (WeasyPrint drawing SVG was most of the PDF's time); the HTML keeps the SVG
    and holds no PNG; the PNG of one figure is the same bytes when drawn again."""
    import base64
    import io

    from PIL import Image

    inputs, ctx, html = rendered
    pdf_html_text, _ = pdf_html
    drawn = [f for f in ctx["figures"] if f.svg]
    assert len(drawn) >= 8 and all(f.png for f in drawn)
    assert "<svg" not in pdf_html_text and "data:image/png" not in html
    pngs = re.findall(r'<img src="data:image/png;base64,([^"]+)"', pdf_html_text)
    run_pngs = [r for r in ctx["runs"] if r["figure"]]
    assert run_pngs and all(r["figure_png"] for r in run_pngs)
    assert len(pngs) == len(drawn) + len(run_pngs)
    img = Image.open(io.BytesIO(base64.b64decode(pngs[0])))
    assert img.mode == "RGB" and img.width == round(RP.figure_width_in * RP.pdf_figure_dpi)
    again = []
    for _ in range(2):
        fig = F.new_figure(4, 3, 9)
        F.plot_traces(fig.subplots(), [F.Trace("a", np.arange(5.0), np.arange(5.0) ** 2, "sim")],
                      xlabel="t (s)", ylabel="x (m)")
        again.append(F.drawn(fig, "f1", 150))
    assert again[0] == again[1] and again[0].png.startswith("data:image/png;base64,")
    assert F.drawn(fig, "f1", 150, png=False).png is None


def test_html_and_svg_are_byte_identical_across_builds(processed, rendered):
    p = processed
    inputs = load_inputs(p["ingest"], p["kinematics"], p["fit"], p["validation"])
    html2 = render_html(build_context(inputs, RP, PROVENANCE, _reference()))
    assert html2 == rendered[2]
    svgs = []
    for _ in range(2):
        fig = F.new_figure(4, 3, 9)
        ax = fig.subplots()
        F.plot_traces(ax, [F.Trace("a", np.arange(5.0), np.arange(5.0) ** 2, "sim")],
                      xlabel="t (s)", ylabel="x (m)")
        svgs.append(F.svg_text(fig, "f1"))
    assert svgs[0] == svgs[1] and svgs[0].startswith("<svg")
    assert "<dc:date>" not in svgs[0] and 'id="f1-' in svgs[0]


def test_png_first_and_svg_from_a_pickled_copy_give_the_bytes_of_svg_first():
    """figures.fix_layout computes the constrained layout as saving the SVG does and keeps it:
    the stage draws a figure's PNG first (the PDF's) and its SVG later from a pickled copy in
    another worker (figlist.PendingSVG), with the bytes of the SVG drawn first and the PNG
    after it (the order before)."""
    import pickle

    def fig():
        f = F.new_figure(4, 3, 9)
        axes = f.subplots(2, 1)
        for i, ax in enumerate(axes):
            F.plot_traces(ax, [F.Trace("a", np.arange(5.0), np.arange(5.0) ** (i + 2), "sim")],
                          xlabel="time t (s)", ylabel=f"a long label {i} (m)")
        F.legend_below(f, list(axes))
        return f
    f = fig()
    svg_first = F.svg_text(f, "f1")
    f.set_layout_engine("none")
    png_after = F.png_data_uri(f, 120)
    f = fig()
    F.fix_layout(f)
    png_first = F.png_data_uri(f, 120)
    copy = pickle.loads(pickle.dumps(f))
    assert F.svg_text(copy, "f1") == svg_first and png_first == png_after
    assert F.drawn(fig(), "f1", 120) == F.Drawn(svg_first, png_after)


def test_decimate_keeps_ends_and_bound():
    x = np.arange(10001.0)
    xd, yd = F.decimate(x, x * 2, 1000)
    assert xd[0] == 0 and xd[-1] == 10000 and len(xd) <= 1001 and np.all(yd == 2 * xd)


def test_report_params_check():
    assert build(ReportParams, {}, "report") == ReportParams()
    with pytest.raises(ParamsError, match=r"report.page_size = 'A5': expected one of"):
        build(ReportParams, {"page_size": "A5"}, "report")
    with pytest.raises(ParamsError, match=r"report.max_trace_points = 10 must be at least 100"):
        build(ReportParams, {"max_trace_points": 10}, "report")
    with pytest.raises(ParamsError, match=r"report.temperature_k = 0.0 must be positive"):
        build(ReportParams, {"temperature_k": 0.0}, "report")


def test_param_differences_against_code_defaults():
    diffs, others = param_differences(
        {"report": {"page_size": "letter", "font_size_pt": 9.0}, "model": {}},
        {"report": ReportParams, "fit": ReportParams})
    assert diffs == [("fit", "(block missing)", "defaults"),
                     ("report.page_size", "'letter'", "'A4'")]
    assert others == ["model"]


def test_stage_writes_html_and_exit_codes(processed, tmp_path, params):
    import yaml

    from pipeline.stages import report as stage

    params_path = tmp_path / "params.yaml"
    params_path.write_text(yaml.safe_dump({**params, "report": {"run_figures": False}}))
    args = argparse.Namespace(ingest=str(processed["ingest"]), kinematics=None,
                              fit=str(processed["fit"]), validation=None, trends=None,
                              reference=str(ROOT / "reference" / "paper-reference.yaml"),
                              html=str(tmp_path / "out" / "r.html"), pdf=None,
                              params=str(params_path), set=[], exit_zero=False, cache=None,
                              scheduler=None)
    assert stage.run(args) == 1                   # kinematics and validation not given
    html = (tmp_path / "out" / "r.html").read_text()
    assert "report.run_figures" in html           # differs from the default (true)
    assert "not available: no kinematics folder was given" in html
    args.exit_zero = True
    assert stage.run(args) == 0
    args.set = ["report.page_size=A5"]
    with pytest.raises(ParamsError, match="page_size"):
        stage.run(args)


def test_trends_table_shows_drift_alarms_and_synthetic_labels(tmp_path):
    import pandas as pd

    from pipeline.report.tables import trends_table
    from pipeline.report.data import load_inputs

    rows = [dict(night=f"2026-12-{d:02d}", source="emulated", rig_id="emu-01", synthetic=True,
                 quantity="c_re", unit="1", condition="p_s=5bar", p_s_gauge_pa=5e5,
                 direction="", value=v, n_runs=9, baseline=0.55 if d > 3 else None,
                 drift_rel=(v - 0.55) / 0.55 if d > 3 else None, limit_rel=0.15,
                 alarm=d > 3 and abs(v - 0.55) / 0.55 > 0.15, note="")
            for d, v in ((1, 0.55), (2, 0.56), (3, 0.54), (4, 0.40))]
    (tmp_path / "trends").mkdir()
    pd.DataFrame(rows).to_csv(tmp_path / "trends" / "trends.csv", index=False)
    inputs = load_inputs(None, None, None, None, tmp_path / "trends")
    table = trends_table(inputs)
    assert table.absent is None and len(table.rows) == 4
    last = [c.text for c in table.rows[-1]]
    assert "ALARM" in last and "-27.3 %" in last and "SYNTHETIC" in last[0]
    assert table.note.startswith("1 alarm(s)")
    missing = trends_table(load_inputs(None, None, None, None, tmp_path / "nope"))
    assert missing.absent and "trends.csv" in missing.absent
    # issue 27: a series of one night is no trend; the shipped data had the simulation on the
    # build's night and emu-01 on the logs' night: two nights in all, every baseline "-"
    one = dict(rows[0], source="sim", rig_id="sim", night="2026-12-22")
    pd.DataFrame(rows + [one]).to_csv(tmp_path / "trends" / "trends.csv", index=False)
    table = trends_table(load_inputs(None, None, None, None, tmp_path / "trends"))
    assert len(table.rows) == 4 and not any("sim" in r[0].text for r in table.rows)
    pd.DataFrame([rows[0], one]).to_csv(tmp_path / "trends" / "trends.csv", index=False)
    single = trends_table(load_inputs(None, None, None, None, tmp_path / "trends"))
    assert not single.rows and "two nights" in single.absent


def test_pdf_view_bounds_tables_and_run_sections_and_says_so(rendered):
    """The PDF's view: long tables keep flagged rows first and say what is left out; run
    sections are chosen by priority (the rejected file first), links to sections not in the
    PDF are dropped; the HTML's context is untouched."""
    import copy

    from pipeline.report.pdfview import pdf_view

    _, ctx, html = rendered
    before = copy.deepcopy(ctx["tables"]["steps"])
    p = build(ReportParams, {"step_supply_gauge_pa": 6.0e5, "pdf_max_table_rows": 8,
                             "pdf_max_run_sections": 2}, "report")
    view = pdf_view(ctx, p)
    assert ctx["tables"]["steps"] == before and view["medium"] == "pdf"
    assert len(ctx["tables"]["steps"].rows) == 9   # 9 step runs (the rejected file: no row)
    # the PDF attaches the long per-row tables and shows summaries of them (attach.py,
    # test_pdf_attaches_...); any table of the PDF longer than pdf_max_table_rows (the
    # summaries and the others) is bounded: flagged rows first, kept in their order, said
    from pipeline.report.pdfview import _trim_table

    strokes = ctx["tables"]["strokes"].rows        # 21 strokes (12 + step runs), stalls flagged
    assert len(strokes) == 21
    cut = _trim_table(ctx["tables"]["strokes"], 8)
    assert len(cut.rows) == 8 and "PDF: 8 of 21 rows (flagged rows first" in cut.note
    texts = [[c.text for c in r] for r in strokes]
    kept_rows = [texts.index([c.text for c in r]) for r in cut.rows]
    flagged = [i for i, r in enumerate(strokes) if any(c.cls in ("bad", "warn") for c in r)]
    assert 0 < len(flagged) < 8 and set(flagged) <= set(kept_rows)
    assert kept_rows == sorted(kept_rows)
    assert "PDF: 8 of 9 rows (in order)" in _trim_table(ctx["tables"]["steps"], 8).note
    # run sections: 11 files, 2 kept; the rejected CSV is one of them, in inventory order
    assert len(ctx["runs"]) == len(FILES) and len(view["runs"]) == 2
    assert "rejected" in [r["status"] for r in view["runs"]]
    assert "2 of 11 input files" in view["runs_note"]
    kept = {f"#{r['anchor']}" for r in view["runs"]}
    links = {c.href for tab in view["tables"].values() for row in tab.rows for c in row
             if c.href and c.href.startswith(("#run-", "#file-"))}
    assert links and links <= kept
    assert any(c.href for row in ctx["tables"]["strokes"].rows for c in row
               if c.href and c.href not in kept)     # (the HTML links them all)
    pdf_html = render_html(view)
    assert "2 of 11 input files" in pdf_html and "2 of 11 input files" not in html
    assert pdf_html.count('<section class="run"') == 2 and html.count('<section class="run"') == 11
    # bounds that cut nothing change nothing but the medium
    same = pdf_view(ctx, ReportParams(step_supply_gauge_pa=6.0e5, pdf_max_run_sections=20,
                                      pdf_max_table_rows=60))
    from pipeline.report.attach import ATTACHED_KEYS

    def unattached(tables):
        return {k: t for k, t in tables.items() if k not in ATTACHED_KEYS}
    assert unattached(same["tables"]) == unattached(ctx["tables"])
    assert [r["anchor"] for r in same["runs"]] == [r["anchor"] for r in ctx["runs"]]
    with pytest.raises(ParamsError, match="pdf_max_table_rows"):
        build(ReportParams, {"pdf_max_table_rows": 3}, "report")
    with pytest.raises(ParamsError, match="pdf_max_run_sections"):
        build(ReportParams, {"pdf_max_run_sections": 1.5}, "report")


def test_run_figures_from_the_cache_are_identical(processed, rendered, tmp_path):
    from pipeline.stages.report import report_memo

    p = processed
    inputs = load_inputs(p["ingest"], p["kinematics"], p["fit"], p["validation"])
    memo = report_memo(tmp_path / "cache")
    first = render_html(build_context(inputs, RP, PROVENANCE, _reference(), memo))
    assert memo.misses["fig_run"] == 1 and not memo.hits      # one cyclic run in FILES
    again = render_html(build_context(inputs, RP, PROVENANCE, _reference(), memo))
    assert memo.hits["fig_run"] == 1 and first == again == rendered[2]


def test_registry_figures_are_drawn_again_only_when_their_data_change(processed, tmp_path):
    """The registry's figures through the report's memo (issue 29.3): drawn from the cache they
    are the figures drawn without it; a second report draws none; a changed knee table draws
    again exactly the figures that read it, as drawn without a cache (a key without the
    fields a figure reads would keep the old figure)."""
    import dataclasses

    from pipeline.report import figlist
    from pipeline.stages.report import report_memo

    p = processed
    inputs = load_inputs(p["ingest"], p["kinematics"], p["fit"], p["validation"])
    ref = _reference()

    def all_figures(inp, memo=None):
        out = [figlist.draw(spec, inp, RP, ref, *([memo] if memo else []))
               for spec in figlist.FIGURES]
        return [(f.svg, f.png, f.absent) for f in out]
    memo = report_memo(tmp_path / "cache")
    fresh = all_figures(inputs, memo)                      # drawn: F.drawn of each
    drawn = sum(f[2] is None for f in fresh)
    # fig_fields: the names of the fields each builder read (the next report's key);
    # fig_knee_curve: Figure 1's curves (figlist.knee_curve_of)
    curves = memo.misses.pop(figlist.FIG_KNEE_CURVE)
    assert drawn >= 5 and curves >= 1
    assert memo.misses == {"fig_registry": drawn, "fig_fields": drawn}
    assert not memo.hits
    captions = [figlist.draw(spec, inputs, RP, ref).caption for spec in figlist.FIGURES]
    memo = report_memo(tmp_path / "cache")                 # another process: from disk
    # ... finds every drawing (and its caption) without running a builder that drew one
    real = list(figlist.FIGURES)

    def not_built(spec):
        def build(*a):
            raise AssertionError(f"{spec.id} was built although its drawing is cached")
        return dataclasses.replace(spec, build=build)
    figlist.FIGURES[:] = [not_built(s) if f[2] is None else s for s, f in zip(real, fresh)]
    try:
        assert all_figures(inputs, memo) == fresh
        assert [figlist.draw(spec, inputs, RP, ref, memo).caption
                for spec in figlist.FIGURES] == captions
    finally:
        figlist.FIGURES[:] = real
    assert memo.hits == {"fig_registry": 2 * drawn, "fig_fields": 2 * drawn}
    assert not memo.misses
    knee = inputs.knee.copy()
    knee["c_re"] = knee["c_re"] + 0.03
    knee["knee_gauge_pa"] = knee["knee_gauge_pa"] + 0.03 * knee["p_s_gauge_pa"]
    changed = dataclasses.replace(inputs, knee=knee)
    reads = []                 # the figures whose builder reads the knee table
    for i, spec in enumerate(figlist.FIGURES):
        rec = figlist._Recorded(changed)
        try:
            spec.build(rec, RP, ref)
        except figlist.NotAvailable:
            continue
        if "knee" in rec.used:
            reads.append(i)
    memo = report_memo(tmp_path / "cache")
    cached = all_figures(changed, memo)
    moved = [i for i, (a, b) in enumerate(zip(cached, fresh)) if a != b]
    assert moved and set(moved) <= set(reads)
    assert memo.misses == {"fig_registry": len(reads)}
    # fig_fields: looked up for every figure, kept again by each one built; Figure 1's
    # curves from the cache (its knees moved, its steps did not)
    assert memo.hits == {"fig_registry": drawn - len(reads), "fig_fields": drawn + len(reads),
                         figlist.FIG_KNEE_CURVE: curves}
    for i in reads:
        f = figlist.draw(figlist.FIGURES[i], changed, RP, ref)
        assert cached[i] == (f.svg, f.png, f.absent)


def test_lazy_frames_read_on_use_and_keep_only_a_few(tmp_path):
    from pipeline.report.data import LazyFrames

    reads = []

    def loader(path):
        reads.append(path.name)
        return pd.DataFrame({"x": [len(reads)]})
    lf = LazyFrames(loader, keep=2)
    for k in "abc":
        lf.add(k, tmp_path / f"{k}.parquet")
    assert "a" in lf and "z" not in lf and sorted(lf) == ["a", "b", "c"] and len(lf) == 3
    assert reads == []                           # membership and keys read nothing
    lf["a"], lf["b"], lf["a"]
    assert reads == ["a.parquet", "b.parquet"]   # "a" kept
    lf["c"]                                      # evicts "b", the least recently used
    lf["a"], lf["b"]
    assert reads == ["a.parquet", "b.parquet", "c.parquet", "b.parquet"]
    assert lf.get("z") is None
    with pytest.raises(KeyError):
        lf["z"]


# --------------------------------------------------------------------------- layout, as seen

def _narrow_inventory_column(html: str, col: int = 8, width: str = "0.5%") -> str:
    """The HTML with one column of the inventory table squeezed (a layout regression)."""
    start = html.index('id="tab-inventory"')
    cg = html.index("<colgroup>", start)
    end = html.index("</colgroup>", cg)
    cols = re.findall(r'<col style="width: [0-9.]+%">', html[cg:end])
    cols[col] = f'<col style="width: {width}">'
    return html[:cg] + "<colgroup>" + "".join(cols) + html[end:]


def test_browser_layout_has_no_overflow_console_error_or_network(rendered):
    """The HTML in headless Chromium at 390, 768 and 1400 px: no table cell whose content
    overflows it, no figure text (legend, label) outside its SVG or too small to read, no
    block or page wider than the screen (tables and figures scroll in their own box), no
    console error, no network request.
    The same check on a copy with one narrowed column, an error and an outside image must
    report each of them (the check can fail)."""
    from pipeline.report.layoutcheck import browser_check, problems

    _, _, html = rendered
    for width in (390, 768, 1400):      # a phone, a tablet, a desktop (issue 27.5)
        found = problems(browser_check(html, width_px=width))
        assert found == [], f"{width} px:\n" + "\n".join(found[:20])
    # without the screen rules (own scroll boxes, content-sized cells, legible figures) the
    # phone width overflows, and the check says so
    assert "@media screen and (max-width: 820px)" in html
    found = problems(browser_check(html.replace("@media screen and (max-width: 820px)",
                                                "@media not all"), width_px=390))
    assert any("cell overflows" in f for f in found), found[:5]
    assert any("figure text too small" in f for f in found), found[:5]
    bad = _narrow_inventory_column(html).replace(
        "</body>", '<img src="http://example.invalid/x.png"><script>console.error("boom")'
                   "</script></body>")
    r = browser_check(bad)
    assert any(c["where"] == "tab-inventory" for c in r["cells"]), r["cells"][:3]
    assert any("boom" in m for m in r["console"]) and r["network"], r


def test_pdf_pages_have_no_ink_outside_the_margins(pdf_html):
    """PDF pages rasterised with pdftoppm: no ink in the outer bands of the margins; a line
    that cannot wrap runs into the right margin and is found."""
    from pipeline.report.layoutcheck import pdf_margin_ink

    pdf = pdf_html[1]
    assert pdf_margin_ink(pdf) == []
    # page 1 holds the findings (Table 1 and Figure 1); the main body is at most 12 pages
    import io

    import pypdf

    pages = [re.sub(r"\s+", " ", p.extract_text()) for p in pypdf.PdfReader(io.BytesIO(pdf)).pages]
    assert "Findings" in pages[0] and "Table 1. Our numbers against the paper" in pages[0]
    assert "Figure 1. Time constant" in pages[0]
    first_appendix = next(i for i, t in enumerate(pages) if "Appendix: inventory" in t[:400])
    assert first_appendix <= 12, f"main body has {first_appendix} pages"
    wide = render_pdf('<html><head><style>@page { size: A4; margin: 16mm 13mm }</style></head>'
                      '<body><p style="white-space: nowrap">' + "overflowing " * 60 +
                      "</p></body></html>")
    assert pdf_margin_ink(wide) == ["page 1: ink in the right margin"]


def test_pdf_attaches_the_long_tables_whole_and_shows_their_summaries(rendered, pdf_html):
    """Issue 29.2: the long per-row tables (attach.ATTACHED) are in the PDF's EmbeddedFiles
    as CSV with every row the HTML shows (cell texts, and the flagged cells named); the PDF's
    pages show a summary per run that names each flagged row and the attachment; the HTML
    still shows every row."""
    import csv
    import io

    import pypdf

    from pipeline.report.attach import ATTACHED_KEYS, attachment_name
    from pipeline.report.pdfview import pdf_view

    _, ctx, html = rendered
    _, pdf = pdf_html
    reader = pypdf.PdfReader(io.BytesIO(pdf))
    files = {name: data[0] for name, data in reader.attachments.items()}
    expected = {attachment_name(ctx["tables"][k]) for k in ATTACHED_KEYS
                if ctx["tables"][k].rows}
    assert set(files) == expected and "table-08-strokes.csv" in files, sorted(files)
    for key in ATTACHED_KEYS:
        tab = ctx["tables"][key]
        if not tab.rows:
            continue
        rows = list(csv.reader(io.StringIO(files[attachment_name(tab)].decode("utf-8"))))
        assert rows[0] == tab.headers + ["flagged"]
        assert [r[:-1] for r in rows[1:]] == [[c.text for c in row] for row in tab.rows]
        flagged = [" ".join(col.name for col, c in zip(tab.columns, row) if c.cls in ("bad", "warn"))
                   for row in tab.rows]
        assert [r[-1] for r in rows[1:]] == flagged
    strokes = ctx["tables"]["strokes"]
    stalled = [row for row in strokes.rows if row[strokes.index("stall")].cls == "warn"]
    assert stalled and len(strokes.rows) == 21
    text = re.sub(r"\s+", " ", " ".join(p.extract_text() for p in reader.pages))
    assert "Per-stroke table: summary per run" in text and "table-08-strokes.csv" in text
    assert "All 21 rows are attached to this PDF as table-08-strokes.csv" in text
    # the summary names every stalled stroke of its run; the page no longer lists each stroke
    summary = pdf_view(ctx, RP)["tables"]["strokes"]
    named = " ".join(c.text for row in summary.rows for c in row)
    for row in stalled:
        assert row[strokes.index("stroke")].text in named
    assert len(summary.rows) < len(strokes.rows)
    # the HTML shows every row of every attached table
    assert html.count("<tr>") >= sum(len(ctx["tables"][k].rows) for k in ATTACHED_KEYS)


def test_a_step_runs_table_is_its_rows_of_the_whole_step_table(rendered):
    """The run sections' step tables come from the appendix's whole table (run_steps_table,
    built once): each is the table steps_table(inputs, run_id) makes for that run alone."""
    from pipeline.report import tables as T

    inputs, ctx, _ = rendered
    made = [(sec["run_id"], tab) for sec in ctx["runs"] for tab in sec["tables"]
            if tab.id.startswith("tab-steps-")]
    assert len(made) == 9
    for rid, tab in made:
        assert tab == T.steps_table(inputs, rid) and len(tab.rows) == 1


def test_numbers_are_rounded_to_their_uncertainty():
    assert fmt_interval(0.7123, 0.1461, 1.2787) == "0.71 [0.15, 1.28]"     # ±0.57 s: 2 digits
    assert fmt_interval(0.45400, 0.425, 0.4785) == "0.45 [0.42, 0.48]"    # ±0.027: 0.03
    assert fmt_interval(0.51044, 0.51010, 0.51081) == "0.5104 [0.5101, 0.5108]"  # ±0.0004
    assert fmt_interval(0.403, 0.403, 0.403) == "0.403"                    # no spread: no [a, a]
    assert fmt_interval(181602.0, 170000.0, 191000.0, scale=1e5) == "1.82 [1.70, 1.91]"
    assert fmt(-0.00001, ".4f") == "0.0000" and fmt(-0.5, ".1f") == "-0.5"


def test_verdict_against_the_paper():
    from pipeline.report.summary import verdict

    assert verdict(0.454, 0.5, lo=0.425, hi=0.4775) == ("differs: -0.05 (-9%)", "differ")
    assert verdict(0.551, 0.5, lo=0.454, hi=0.582) == ("agrees", "agree")
    assert verdict(5.0, 7.0, 8.0, spec=".0f", unit=" strokes") == \
        ("differs: -2 strokes (-29%)", "differ")
    assert verdict(7.5, 7.0, 8.0) == ("agrees", "agree")                     # inside the range
    # no leniency of the digits shown beyond the allowed difference: the paper table's rule
    assert verdict(0.3401, 0.34) == ("differs: +0.0001 (+0.03%)", "differ")
    assert verdict(0.3401, 0.34, allowed=0.005) == ("agrees (±0.005)", "agree")
    assert verdict(0.52, 0.5, lo=0.51, hi=0.53, allowed=0.005)[1] == "differ"
    assert verdict(0.52, 0.5, lo=0.504, hi=0.53, allowed=0.005) == ("agrees (±0.005)", "agree")
    assert verdict(0.645, 0.5, allowed=0.1)[1] == "differ"
    assert verdict(0.341, 0.34, allowed=0.02) == ("agrees (±0.02)", "agree")
    assert verdict(float("nan"), 0.5) == ("no verdict", "warn")


def test_findings_table_sets_each_number_beside_the_paper(rendered):
    _, ctx, html = rendered
    s = ctx["summary"]
    assert s["finding_origins"][0] == "simulation" or len(s["finding_origins"]) == 1
    quantities = {r.quantity for r in s["finding_rows"]}
    assert {"C_re; stop capture at p_r (bar)", "full strokes before the stall",
            "speed constant up to p_r/P_s", "stick-slip events (|v| < threshold)",
            "peak speed, extend / retract (m/s)"} <= quantities
    for r in s["finding_rows"]:
        for c in r.cells:
            if c is not None and c.cls in ("agree", "differ"):
                assert c.paper not in ("", "–") and ("agrees" in c.verdict or
                                                     "differs: " in c.verdict)
                assert not re.search(r"differs: [+-]0\.0*(?![0-9])", c.verdict), c.verdict
    # the 6 bar knee of the fixture, with its interval, beside the paper's 0.50
    row = [r for r in s["finding_rows"] if r.quantity.startswith("C_re") and "6 bar" in r.condition]
    assert row and row[0].paper.startswith("≈ 0.50")
    assert "The emulated rig emu-01 (SYNTHETIC): C_re = " in s["abstract"]


def test_air_balance_is_a_check_not_a_share():
    import pandas as pd

    from pipeline.analysis.airbalance import balance_check, cycle_balance, supplied_mass_kg

    x = np.array([0.0, 0.1, 0.2])
    p = np.array([2e5, 3e5, 4e5])
    area = np.pi * 0.05 ** 2 / 4
    m = supplied_mass_kg(x, p, 0, 2, "extend", 0.05, 0.2, 287.0, 293.0)
    assert m == pytest.approx(4e5 * area * 0.2 / (287.0 * 293.0))
    assert np.isnan(supplied_mass_kg(x, p, 0, 2, "extend", float("nan"), 0.2, 287.0, 293.0))
    strokes = pd.DataFrame({"stroke": [0], "direction": ["extend"], "i_start": [0],
                            "i_end": [2], "stalled": [False], "m_captured_kg": [1.05 * m],
                            "p_r_end_pa": [2e5]})
    cyc = cycle_balance(strokes, x, p, p, 0.05, 0.2, 287.0, 293.0)
    assert len(cyc) == 1 and cyc[0].ratio == pytest.approx(1.05)
    chk = balance_check(cyc, 0.15)
    assert chk["passed"] is True and chk["ratio"] == pytest.approx(1.05)
    assert balance_check(cyc, 0.01)["passed"] is False


def test_decision_and_leave_one_supply_out_tables_show_validation_json():
    """The decision and leave-one-supply-out sections of validation.json become report tables
    with their intervals, checks and verdicts; without them the tables say why they are empty."""
    from pipeline.report.data import Absent, Inputs
    from pipeline.report.tables import decision_table, loso_table

    def inputs(validation):
        a = Absent("not given")
        return Inputs(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                      validation=validation, metrics=a)

    decision = [{"rig_id": "emu-01", "p_s_gauge_pa": 5e5, "stop_gauge_pa": 2.55e5,
                 "stop_lo_gauge_pa": 2.50e5, "stop_hi_gauge_pa": 2.60e5,
                 "stop_source": "knee of tau_c(p_r0) (step sweep)", "exergy_stored_share": 0.4256,
                 "exergy_stored_share_lo": 0.42, "exergy_stored_share_hi": 0.43,
                 "strokes_captured": 4, "strokes": 12, "peak_speed_worst_drop": 0.017,
                 "peak_speed_tolerance": 0.05, "peak_speed_check": "pass",
                 "mass_balance_error": 3.4e-15, "mass_balance_tolerance": 1e-6,
                 "mass_balance_check": "fail"}]
    folds = [{"rig_id": "emu-01", "held_out_supply_gauge_pa": 4e5,
              "trained_on_supply_gauge_pa": [5e5, 6e5],
              "knee": [{"quantity": "c_re", "experiment": 0.4817, "simulation": 0.4862,
                        "difference": 0.0046, "allowed": 0.1, "verdict": "fail"}],
              "tau_c": [{"verdict": "pass"}, {"verdict": "pass"}, {"verdict": "n/a"}]}]
    v = {"decision": decision, "leave_one_supply_out": {"folds": folds, "note": "n"},
         "comparisons": {"after": {"counts": {"pass": 7, "fail": 1, "n/a": 0},
                                   "counts_in_sample": {"pass": 3, "fail": 0, "n/a": 0}}}}
    d = decision_table(inputs(v))
    row = [c.text for c in d.rows[0]]
    assert row[:3] == ["emu-01", "5", "2.55 [2.50, 2.60]"]
    assert "1.7 %" in row[6] and row[6].endswith("pass") and row[7].endswith("fail")
    assert d.rows[0][7].cls == "bad" and "out of sample: 7 pass, 1 fail" in d.note
    assert "in sample (fit quality, not validation): 3 pass" in d.note
    lo = [c.text for c in loso_table(inputs(v)).rows[0]]
    assert lo == ["emu-01", "4", "5, 6", "0.482", "0.486", "+0.005 (±0.10)", "fail",
                  "2 pass, 0 fail, 1 n/a"]
    assert decision_table(inputs({})).absent and loso_table(inputs({})).absent
    from pipeline.report.tables import whatif_table

    w = [{"rig_id": "emu-01", "p_s_gauge_pa": 5e5, "reservoir_volume_m3": 0.002,
          "supply_area_factor": 0.5, "supply_area_m2": 3e-6, "c_re": 0.4737, "c_re_lo": 0.4612,
          "c_re_hi": 0.4851, "draws": 198, "draws_failed": 2, "knee_gauge_pa": 2.37e5,
          "status": "ok", "interval_reason": "tau_c linearized", "jacobian": "shared",
          "knobs_not_identifiable": "B_kg_s"}]
    t = whatif_table(inputs({"whatif": w}))
    assert [c.text for c in t.rows[0]] == [
        "emu-01", "5", "2", "3", "0.5", "0.47 [0.46, 0.49]", "198 / 2", "2.37", "ok"]
    assert "emu-01: one linearization per supply; not identifiable: viscous friction B (kg/s)" in t.note
    assert whatif_table(inputs({})).absent


def test_fmt_column_is_fmt_cell_for_cell():
    """The long tables format whole columns at once; the text must be fmt's, value for value."""
    from pipeline.report.cells import fmt_column

    floats = np.array([0.0, -0.0, -1e-9, -0.004, 0.005, 1.5, -2.25, 1e300, np.nan, np.inf,
                       -np.inf, 123456.789, -0.0499])
    for spec, scale in ((".2f", 1.0), (".0f", 1.0), (".1f", 1e-3), (".3g", 1e5), (".4g", 1.0)):
        assert fmt_column(floats, spec, scale) == [fmt(v, spec, scale) for v in floats]
    ints = np.array([0, -3, 7, 2**40])
    assert fmt_column(ints, ".0f") == [fmt(v, ".0f") for v in ints]
    mixed = np.array([None, "x", "", 1.5, np.nan, True], dtype=object)
    assert fmt_column(mixed, ".2f") == [fmt(v, ".2f") for v in mixed]


def test_rows_html_is_the_template_loop_it_replaces(rendered):
    """rows_html writes a table body in Python; it must give the bytes of the jinja2 loop it
    replaced (escaping, links, classes, <wbr> breaks), on every table of a real report."""
    import jinja2

    from pipeline.report.cells import Cell
    from pipeline.report.render import environment, rows_html

    loop = jinja2.Environment(autoescape=True).from_string(
        "{%- for row in rows %}\n<tr>{% for c in row %}<td{% if c.cls %} class=\"{{ c.cls }}\""
        "{% endif %}>{% if c.href %}<a href=\"{{ c.href }}\">{{ c.text|breakable }}</a>"
        "{% else %}{{ c.text|breakable }}{% endif %}</td>{% endfor %}</tr>\n{%- endfor %}")
    loop.environment.filters["breakable"] = breakable
    _, ctx, _ = rendered
    tables = list(ctx["tables"].values()) + [t for s in ctx["runs"] for t in s["tables"]]
    tables.append(type(tables[0])("t", "t", ["a"], rows=[
        [Cell(EVIL, "#x\"><b>", "bad"), Cell("emu-01_20261212T0302_cyclic/reservoir;" + "f" * 40)],
        [Cell(""), Cell("1.5", None, "w\"x")]]))
    assert sum(len(t.rows) for t in tables) > 50
    for tab in tables:
        assert str(rows_html(tab.rows)) == loop.render(rows=tab.rows)
    assert "rows_html" in environment().filters


def test_stroke_rows_are_the_strokes_table_of_each_record(rendered):
    """The stroke rows built column by column equal a row built from each record the way the
    strokes table was before (fmt per value), and the run sections share them."""
    from pipeline.report import tables as T
    from pipeline.report.cells import PA_PER_BAR, Cell, num, run_anchor, text
    from pipeline.report.selection import p_atm

    inputs, ctx, _ = rendered
    st = inputs.strokes.copy()
    st.loc[st.index[0], "peak_v_m_s"] = np.nan          # a missing value, and a stalled row
    st.loc[st.index[1], "stalled"] = True
    inputs = dataclasses.replace(inputs, strokes=st)
    want = []
    for rec in st.to_dict("records"):
        rid = text(rec["run_id"])
        pa0 = p_atm(inputs.meta.get(rid, {}))
        pv, mv = num(rec["peak_v_m_s"]), num(rec["mean_v_m_s"])
        values = {"run": rid, "stroke": fmt(rec["stroke"], ".0f"), "direction": text(rec["direction"]),
                  "start_s": fmt(rec["t_start_s"], ".2f"), "end_s": fmt(rec["t_end_s"], ".2f"),
                  "travel_mm": fmt(rec["travel_m"], ".1f", 1e-3), "full": fmt(bool(rec["full"])),
                  "stall": fmt(bool(rec["stalled"])), "peak_v": fmt(abs(pv), ".3f"),
                  "mean_v": fmt(abs(mv), ".3f"), "t90_s": fmt(rec["t90_s"], ".2f"),
                  "p_r_start_bar": fmt(num(rec["p_r_start_pa"]) - pa0, ".2f", PA_PER_BAR),
                  "dp_r_bar": fmt(rec["p_r_rise_pa"], ".2f", PA_PER_BAR),
                  "air_g": fmt(rec["m_captured_kg"], ".2f", 1e-3),
                  "slip_s": fmt(rec.get("stick_slip_s"), ".2f")}
        want.append([Cell(values[c.name], f"#{run_anchor(rid)}" if c.name == "run" else None,
                          "warn" if c.name == "stall" and rec["stalled"] else None)
                     for c in T.STROKE_COLUMNS])
    assert len(want) > 10
    assert T.strokes_table(inputs).rows == want
    rid = text(st["run_id"].iloc[0])
    assert T.strokes_table(inputs, rid).rows == [
        [type(r[0])(r[0].text)] + r[1:] for r, v in zip(want, st["run_id"]) if v == rid]


def test_figure_items_in_data(processed, rendered):
    """Issue 27.2: Figure 4 has one series per run and stroke direction (no extend/retract
    sawtooth); Figure 7 counts each run's full strokes and draws the valve command; Figure 2
    names its run and supply."""
    from pipeline.report.figlist import full_strokes, peak_speed_series
    from pipeline.report.selection import pair

    inputs, ctx, html = rendered
    st = pd.read_csv(processed["kinematics"] / "strokes.csv")
    runs = [r for r in pair(inputs, "cyclic", "reservoir") if (st["run_id"] == r).any()]
    series = peak_speed_series(inputs, st, runs)
    assert series
    for s in series:
        sub = st[(st["run_id"] == s["run_id"]) & (st["direction"] == s["direction"])]
        assert len(s["peak_v_m_s"]) == len(sub) and s["label"].endswith(s["direction"])
    assert {(s["run_id"], s["direction"]) for s in series} == \
        set(map(tuple, st[st["run_id"].isin(runs)][["run_id", "direction"]].drop_duplicates()
                .to_numpy()))
    figs = ctx["fig"]
    ov = figs["fig-overlay"]
    for r in runs:
        n = full_strokes(inputs, r)
        assert n == int(st[st["run_id"] == r]["full"].astype(bool).sum())
        assert f": {n} full strokes" in ov.svg
    assert "valve command" in ov.svg
    cyc = figs["fig-cycle"]
    assert all(r in cyc.caption for r in runs) and "P_s = " in cyc.caption


def test_figure1_line_is_the_curve_the_knee_is_read_from(rendered, monkeypatch):
    """Issue 27.3: Figure 1's line is the fit's monotone curve (kneecurve.py), so it meets the
    threshold tau_c exactly at the knee and passes through the levels' isotonic values (the
    flat-then-straight guide passed above the points at 2.5 and 3 bar)."""
    from pipeline.report import figlist
    from pipeline.report import figures as F

    inputs, ctx, html = rendered
    drawn = []
    real = F.plot_tau_facet
    monkeypatch.setattr(F, "plot_tau_facet",
                        lambda ax, series, **kw: (drawn.extend(series), real(ax, series, **kw)))
    figlist.build_tau(inputs, RP, _reference())
    knee = frame_or(inputs.knee)
    checked = 0
    for s in drawn:
        if s.get("hinge_tau_s") is None:
            continue
        p_bar, curve = np.asarray(s["hinge_p_bar"]), np.asarray(s["hinge_tau_s"])
        row = knee[(knee["status"] == "ok") &
                   np.isclose(knee["knee_gauge_pa"] / PA_PER_BAR, s["knee_bar"])].iloc[0]
        at_knee = np.interp(s["knee_bar"], p_bar[np.isfinite(curve)], curve[np.isfinite(curve)])
        assert at_knee == pytest.approx(row["tau_threshold_s"], rel=2e-3)
        # never falls (monotone) and passes through the levels (the mean τ_c of the measured
        # runs at each p_r0 where the levels rise: there the isotonic fit is the level)
        c = curve[np.isfinite(curve)]
        assert np.all(np.diff(c) >= -1e-12)
        p_lv = np.unique(s["p_r0_bar"][s["used"] & ~s["censored"]])
        lv = np.array([np.mean(s["tau_c_s"][(s["p_r0_bar"] == q) & s["used"]]) for q in p_lv])
        rising = np.r_[np.diff(lv) > 0, True] & np.r_[True, np.diff(lv) > 0]
        on = np.interp(p_lv, p_bar[np.isfinite(curve)], c)
        assert np.allclose(on[rising], lv[rising], rtol=0.02), (s["label"], on, lv)
        checked += 1
    assert checked >= 1


def test_figures_are_drawn_while_the_tables_are_built_and_in_parallel_give_the_same_bytes(
        processed, rendered, monkeypatch):
    """Issue 29.2: the registry's figures are submitted before the tables are built and
    `idle` (the stage imports WeasyPrint there) is called once every figure is submitted,
    before any result is read; their SVGs (the HTML's) are drawn after their PNGs (the PDF's)
    and read after the PDF's early rendering; on two worker processes the HTML, and the PDF's
    HTML rendered early, are the bytes of the serial build."""
    from pipeline import executor
    from pipeline.report import build as B
    from pipeline.report.build import pdf_view

    p = processed
    inputs = load_inputs(p["ingest"], p["kinematics"], p["fit"], p["validation"])
    log = []

    def recording(fn, tasks):
        tasks = list(tasks)
        kind = tasks[0][0] if tasks else None
        log.append(("submit", kind))

        def results():
            for i, r in enumerate(map(fn, tasks)):
                if i == 0:
                    log.append(("read", kind))
                yield r
        return results()
    air = B.T.air_balance
    monkeypatch.setattr(B.T, "air_balance", lambda *a: (log.append(("tables",)), air(*a))[1])
    ctx = build_context(inputs, RP, PROVENANCE, _reference(), mapper=recording,
                        idle=lambda: log.append(("idle",)),
                        early=lambda c: log.append(("early",)))
    assert log[:3] == [("submit", "registry"), ("tables",), ("submit", "run")]
    # the registry's results, and those of the runs the PDF holds (first), carry caption and
    # PNG (all the PDF needs); their SVGs are submitted then and read only after the PDF's
    # early rendering (`early`)
    assert log[3:] == [("idle",), ("read", "registry"), ("submit", "svg"), ("read", "run"),
                       ("submit", "svg"), ("early",), ("read", "svg"), ("read", "svg")]
    assert render_html(ctx) == rendered[2]
    monkeypatch.setattr(B.T, "air_balance", air)
    early = []
    with executor.open_executor(executor.ParallelParams(workers=2)) as mapper:
        ctx = build_context(inputs, RP, PROVENANCE, _reference(), mapper=mapper,
                            early=lambda c: early.append(render_html(pdf_view(c, RP))))
    assert render_html(ctx) == rendered[2]
    assert early == [render_html(pdf_view(rendered[1], RP))]


def test_pdf_figures_reach_weasyprint_by_name_not_as_base64(pdf_html):
    """The PNG figures go to WeasyPrint as aircap-figure:N served from memory, not as 2.5 MB
    of data URIs in its markup (it tokenized and decoded them in Python); the PDF holds each
    figure's pixels."""
    import base64
    import io

    import pypdf
    from PIL import Image

    from pipeline.report.render import pdf_figures, pdf_markup

    html, pdf = pdf_html
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', html)
    markup, pngs = pdf_figures(pdf_markup(html))
    assert uris and "data:image" not in markup and len(pngs) == len(uris)
    assert list(pngs.values()) == [base64.b64decode(u) for u in uris]
    assert all(markup.count(f'src="{u}"') == 1 for u in pngs)
    reader = pypdf.PdfReader(io.BytesIO(pdf))
    got = {im.image.convert("RGB").tobytes() for page in reader.pages for im in page.images}
    want = {Image.open(io.BytesIO(b)).convert("RGB").tobytes() for b in pngs.values()}
    assert want and want <= got


def test_figure1_curves_come_from_the_cache_when_only_its_knees_change(rendered, tmp_path,
                                                                      monkeypatch):
    """Issue 29 (the exp-run case): Figure 1 is drawn again when a knee moves, but its
    curves (knee.knee_curve: the steps table alone gives them) come from the report's cache
    ("fig_knee_curve", keyed by their content and the knee code's fingerprint): the second
    drawing computes no curve and is the first's PNG; without a memo they are computed."""
    import dataclasses

    import pipeline.analysis.knee as K
    from pipeline.cache.runcache import DiskMemo
    from pipeline.report import figlist

    inputs = rendered[0]
    spec = next(s for s in figlist.FIGURES if s.id == "fig-tau")
    memo = DiskMemo(tmp_path, "fp")
    first, _ = figlist.draw_first(spec, inputs, RP, _reference(), memo)
    n_curves = memo.misses[figlist.FIG_KNEE_CURVE]
    assert n_curves >= 1 and figlist.FIG_KNEE_CURVE not in memo.hits
    # a knee moved (rise_fraction): knee.csv differs, steps.csv does not
    knee = frame_or(inputs.knee).copy()
    knee["knee_gauge_pa"] = knee["knee_gauge_pa"] * 1.01
    moved = dataclasses.replace(inputs, knee=knee)
    calls = []
    real = K.knee_curve
    monkeypatch.setattr(K, "knee_curve", lambda *a: (calls.append(1), real(*a))[1])
    again, pending = figlist.draw_first(spec, moved, RP, _reference(), memo)
    assert pending is not None                          # drawn again: the knees moved
    assert calls == [] and memo.hits[figlist.FIG_KNEE_CURVE] == n_curves
    assert again.png != first.png                       # the knee markers moved
    figlist.draw_first(spec, moved, RP, _reference())   # no memo: computed
    assert len(calls) == n_curves
