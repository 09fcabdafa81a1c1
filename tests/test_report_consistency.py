"""One source for every number (issue 27.1, 23.3): the report built on shipped logs of two rigs
(emu-01: capture run and the 6 bar step sweep; emu-02: the capture run that sticks, slips and
stalls) shows each headline number identically wherever it appears (page 1, the tables, the
figures' data and captions), its counts equal the tables' rows, and each rig is named with
its own source. A second variant relabels emu-02 as a measured rig (`rig-07`, source=rig) to
check that nothing calls it synthetic or attributes its numbers to emu-01."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from pipeline.formats.parquet import read_run, write_run
from pipeline.params import build
from pipeline.report.build import build_context
from pipeline.report.cells import fmt, fmt_interval
from pipeline.report.data import load_inputs
from pipeline.report.params import ReportParams
from pipeline.report.render import render_html
from pipeline.report.summary import Q_CRE_STOP, Q_EVENTS, Q_PEAK, Q_STROKES, strokes_to_stall

ROOT = Path(__file__).resolve().parents[1]
RAW = ROOT / "raw" / "emulated"
RUN1 = "emu-01_20261212T0302_cyclic_reservoir"
RUN2 = "emu-02_20261212T0402_cyclic_reservoir"
FILES = [f"{RUN1}.mcap", f"{RUN2}.mcap"] + [
    f"emu-01_20261212T03{m}_step_ps6_pr{p}.mcap" for m, p in
    (("40", "0"), ("42", "0.5"), ("44", "1"), ("46", "1.5"), ("48", "2"), ("50", "2.5"),
     ("52", "3"), ("54", "3.5"), ("56", "4"))]
PROVENANCE = {"commit": "0" * 40, "dirty": False, "built": "2026-12-13T00:00:00Z",
              "built_from": "test", "data_span": "test", "command": "pytest",
              "platform": "test", "params_path": "params.yaml", "params_sha256": "ab" * 32,
              "params_diffs": [], "params_other_blocks": [], "files": [], "raw_files": [],
              "packages": []}


def _validation(knee: pd.DataFrame, rig2: str) -> dict:
    """A validation.json of the validation stage's layout for the two rigs: the paper table
    (of emu-01), its count, the decision per rig and supply."""
    k = knee[(knee["status"] == "ok") & (knee["source"] != "sim")].iloc[0]
    rows = [{"key": "simulation.reservoir.strokes_before_stop", "paper": 8, "simulation": 6,
             "experiment": None, "verdict_simulation": "fail", "verdict_experiment": "n/a",
             "allowed": 0.5},
            {"key": "experiment.reservoir.strokes_before_stop", "paper": [7, 8],
             "simulation": 6, "experiment": 5, "verdict_simulation": "fail",
             "verdict_experiment": "fail", "allowed": 0.0},
            {"key": "experiment.atmosphere.speed_constant_over_cycles", "paper": True,
             "simulation": True, "experiment": True, "verdict_simulation": "pass",
             "verdict_experiment": "pass"},
            {"key": "experiment.reservoir.speed_independent_until_ratio", "paper": 0.5,
             "simulation": 0.6447, "experiment": 0.6449, "verdict_simulation": "fail",
             "verdict_experiment": "fail", "allowed": 0.005},
            {"key": "simulation.table1.R", "paper": 287, "verdict_simulation": "input",
             "verdict_experiment": "input"}]
    return {
        "synthetic": True, "model_variant_after": "calibrated(paper-figures)",
        "comparisons": {"after": {"counts": {"pass": 3, "fail": 1, "n/a": 0},
                                  "traces": [{"quantity": "x_m", "run_id": RUN2,
                                              "verdict": "fail", "in_sample": False}]}},
        "paper": {"rows": rows, "rig_id": "emu-01", "note": "test"},
        "paper_summary": {"claims": 4, "pass": 1, "fail": 3, "n/a": 0,
                          "simulation_claims": {"pass": 0, "fail": 1, "n/a": 0},
                          "experiment_claims": {"pass": 1, "fail": 2, "n/a": 0},
                          "not_counted": {"input": 1}},
        "decision": [
            {"rig_id": "emu-01", "p_s_gauge_pa": 6e5, "stop_gauge_pa": k["knee_gauge_pa"],
             "stop_lo_gauge_pa": k["knee_lo_gauge_pa"], "stop_hi_gauge_pa": k["knee_hi_gauge_pa"],
             "stop_over_supply": k["c_re"], "stop_source": "knee of tau_c(p_r0) (step sweep)",
             "strokes_captured": 4, "strokes": 12},
            {"rig_id": rig2, "p_s_gauge_pa": 5e5, "stop_gauge_pa": 82175.0,
             "stop_lo_gauge_pa": 82175.0, "stop_hi_gauge_pa": 163175.0,
             "stop_over_supply": 0.16435, "stop_source": "speed drop of the cyclic capture run",
             "strokes_captured": 1, "strokes": 12,
             "c_re_predicted": {"p_s_gauge_pa": 5e5, "c_re": 0.4231, "c_re_lo": 0.3838,
                                "c_re_hi": 0.5061}}],
    }


def _relabel(ing: Path, run_id: str, rig: str, source: str) -> None:
    """Make one ingested run another rig's (its parquet metadata and its inventory row)."""
    inv = pd.read_csv(ing / "inventory.csv", dtype=str, keep_default_na=False)
    row = inv.index[inv["run_id"] == run_id][0]
    path = ing / inv.loc[row, "run_file"]
    meta, samples = read_run(path)
    write_run(path, {**meta, "rig_id": rig, "source": source}, samples)
    inv.loc[row, ["meta_rig_id", "source"]] = [rig, source]
    inv.to_csv(ing / "inventory.csv", index=False)


@pytest.fixture(scope="module", params=["shipped", "measured-rig"])
def built(request, tmp_path_factory, params):
    from pipeline.ingest.api import ingest_paths
    from pipeline.ingest.params import IngestParams
    from pipeline.stages.fit import fit_ingest_dir, fit_params, write_tables
    from pipeline.stages.kinematics import kinematics_ingest_dir, kinematics_params

    root = tmp_path_factory.mktemp(request.param)
    ing, kin, fit, val = (root / n for n in ("ingest", "kinematics", "fit", "validation"))
    ingest_paths([RAW / f for f in FILES], ing, build(IngestParams, params["ingest"], "ingest"))
    rig2, src2 = ("emu-02", "emulated") if request.param == "shipped" else ("rig-07", "rig")
    if request.param != "shipped":
        _relabel(ing, RUN2, rig2, src2)
    strokes, events, runs, _ = kinematics_ingest_dir(ing, kin, kinematics_params(params))
    for name, table in (("strokes.csv", strokes), ("stick_slip.csv", events),
                        ("runs.csv", runs)):
        table.to_csv(kin / name, index=False)
    steps, knee, _ = fit_ingest_dir(ing, fit_params(params))
    write_tables(fit, steps, knee)
    val.mkdir()
    (val / "validation.json").write_text(json.dumps(_validation(knee, rig2)))
    import yaml

    reference = yaml.safe_load((ROOT / "reference" / "paper-reference.yaml").read_text())
    inputs = load_inputs(ing, kin, fit, val)
    ctx = build_context(inputs, ReportParams(step_supply_gauge_pa=6e5), PROVENANCE, reference)
    return {"ctx": ctx, "html": render_html(ctx), "inputs": inputs, "rig2": rig2,
            "src2": src2, "strokes": strokes, "events": events, "runs": runs, "knee": knee}


def _page1(ctx) -> dict[tuple[str, str, str], str]:
    """(quantity, condition, origin) -> the value shown in Table 1."""
    out = {}
    for r in ctx["summary"]["finding_rows"]:
        for origin, c in zip(ctx["summary"]["finding_origins"], r.cells):
            if c is not None:
                out[(r.quantity, r.condition, origin)] = c.value
    return out


def _col(table, header: str) -> int:
    return table.headers.index(header)


def test_each_rig_is_named_with_its_own_source(built):
    ctx, html, rig2 = built["ctx"], built["html"], built["rig2"]
    origins = ctx["summary"]["finding_origins"]
    label2 = f"{rig2} measured" if built["src2"] == "rig" else f"{rig2} emulated (SYNTHETIC)"
    assert origins == ["simulation", "emu-01 emulated (SYNTHETIC)", label2]   # sim: paper table
    abstract = ctx["summary"]["abstract"]
    assert "the emulated rig emu-01 (synthetic)" in abstract.lower()
    if built["src2"] == "rig":
        assert "the measured rig rig-07" in abstract.lower()
        # nothing calls the measured rig synthetic, in the text or the figures' legends
        assert not re.search(r"rig-07[^<]{0,20}(SYNTHETIC|emulated)", html)
        assert "emulated rig rig-07" not in html
        assert "measured rig rig-07" in ctx["fig"]["fig-cycle"].svg
    # the figures draw every rig's capture run, each named
    for fid in ("fig-cycle", "fig-peak-speed", "fig-overlay"):
        assert rig2 in ctx["fig"][fid].svg and "emu-01" in ctx["fig"][fid].svg, fid
    # the validation text names the paper table's rig, not "experiment SYNTHETIC"
    assert "(experiment: the emulated rig emu-01 (SYNTHETIC))" in ctx["summary"]["validation"]["reason"]


def test_every_headline_number_is_the_same_wherever_it_is_shown(built):
    ctx, inputs, rig2 = built["ctx"], built["inputs"], built["rig2"]
    p1 = _page1(ctx)
    origin2 = ctx["summary"]["finding_origins"][2]
    tables = ctx["tables"]
    # C_re of the step sweep: page 1 = the knee table = knee.csv rounded to its interval
    k = built["knee"]
    k = k[(k["status"] == "ok") & (k["source"] != "sim")].iloc[0]
    c_re = fmt_interval(k["c_re"], k["c_re_lo"], k["c_re_hi"])
    if "c_re_text" in k:          # the fit stage's own printed form: the same text
        assert c_re == k["c_re_text"]
    knee_t = tables["knee"]
    assert [r[_col(knee_t, "C_re [interval]")].text for r in knee_t.rows] == [c_re]
    v1 = p1[(Q_CRE_STOP, "P_s 6 bar", "emu-01 emulated (SYNTHETIC)")]
    # the stop pressure: page 1 = the decision table (both rigs); C_re(s) may follow
    dec = tables["decision"]
    stop_col = _col(dec, "stop capture at p_r (bar gauge) [interval]")
    stops = {r[0].text: r[stop_col].text for r in dec.rows}
    assert v1.startswith(c_re + "; " + stops["emu-01"].split(" (")[0]), (v1, stops)
    v2 = p1[(Q_CRE_STOP, "P_s 5 bar", origin2)]
    assert v2 == f"{fmt_interval(0.4231, 0.3838, 0.5061)} (predicted); {stops[rig2]}"
    assert stops[rig2] == "0.82 [0.82, 1.63] (0.16 P_s)"
    # per rig: strokes before the stall, stick-slip events and peak speeds = the
    # kinematics tables, the appendix tables and the figure captions
    runs, ev = built["runs"], built["events"]
    for rid, origin in ((RUN1, "emu-01 emulated (SYNTHETIC)"), (RUN2, origin2)):
        n, _ = strokes_to_stall(built["strokes"], rid)
        assert p1[(Q_STROKES, "cyclic, capture", origin)] == str(n)
        st_rows = [r for r in tables["strokes"].rows if r[0].text == rid]
        first_stall = next(i for i, r in enumerate(st_rows) if r[7].text == "yes")
        assert sum(r[6].text == "yes" for r in st_rows[:first_stall]) == n
        n_ev = sum(r[0].text == rid and r[2].text == "stick-slip"
                   for r in tables["stick_slip"].rows)
        assert n_ev == int((ev["run_id"] == rid).mul(ev["kind"] == "stick-slip").sum())
        assert p1[(Q_EVENTS, "cyclic, capture", origin)] == str(n_ev)
        kr = runs[runs["run_id"] == rid].iloc[0]
        peaks = f"{fmt(abs(kr['peak_v_extend_m_s']), '.2f')} / {fmt(abs(kr['peak_v_retract_m_s']), '.2f')}"
        assert p1[(Q_PEAK, "cyclic, capture", origin)] == peaks
        for d, p in zip(("extend", "retract"), peaks.split(" / ")):
            col = [float(r[8].text) for r in st_rows if r[2].text == d]
            assert fmt(max(col), ".2f") == p
    # Figure 3 (the stick-slip run) counts the same events as page 1 and the events table
    n2 = p1[(Q_EVENTS, "cyclic, capture", origin2)]
    assert int(n2) > 0 and f"(rig {rig2}): {n2} stick-slip events" in ctx["fig"]["fig-stickslip"].caption


def test_counts_in_the_text_equal_the_tables_rows(built):
    ctx, html = built["ctx"], built["html"]
    c = ctx["summary"]["counts"]
    steps_t = ctx["tables"]["steps"]
    col = _col(steps_t, "in the knee")
    assert c["steps"] == len(steps_t.rows)
    assert c["steps_in_knee"] == sum(r[col].text == "yes" for r in steps_t.rows)
    knee_t = ctx["tables"]["knee"]
    used = sum(int(r[_col(knee_t, "runs used / levels")].text.split(" / ")[0]) for r in knee_t.rows)
    assert used == c["steps_in_knee"]
    assert f"Step fits: {c['steps_in_knee']} of {c['steps']} enter the knee" in html
    # the paper-table count: page 1 says the validation's count, and the validation table's
    # counted verdicts (those not in parentheses) are that many
    ps = ctx["summary"]["paper_summary"]
    assert f"<b>{ps['claims']} counted, {ps['pass']} pass, {ps['fail']} fail</b>" in html
    vt = ctx["tables"]["validation"]
    verdicts = [r[i].text for r in vt.rows for i in (3, 5)]
    assert verdicts.count("pass") == ps["pass"] and verdicts.count("fail") == ps["fail"]
    # the failing comparison is named where the count is
    assert f"failing: {RUN2}: position" in html


def test_a_withheld_prediction_is_shown_with_its_reason_not_dropped(built):
    """validation.json withholds a rig's predicted C_re (its calibration misfits): page 1 says
    so with the reason instead of leaving the rig's C_re out."""
    import copy
    import dataclasses

    from pipeline.report.summary import Q_CRE_PRED, knee_findings

    inputs, rig2 = built["inputs"], built["rig2"]
    val = copy.deepcopy(inputs.validation)
    reason = "calibration misfits run x: p_b_pa 17.6 x its noise"
    for rec in val["decision"]:
        if rec["rig_id"] == rig2:
            rec["c_re_predicted"] = {"p_s_gauge_pa": 5e5, "c_re": None, "c_re_lo": None,
                                     "c_re_hi": None, "withheld": True,
                                     "withheld_reason": reason}
    import yaml

    reference = yaml.safe_load((ROOT / "reference" / "paper-reference.yaml").read_text())
    shown = [f for f in knee_findings(dataclasses.replace(inputs, validation=val), reference)
             if f.quantity == Q_CRE_PRED]
    assert [(f.rig, f.value, f.cls) for f in shown] == [(rig2, "withheld", "warn")]
    assert reason in shown[0].verdict
