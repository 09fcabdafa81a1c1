"""The report's tables of validation.json and of the nightly trends, each a function of
`Inputs` returning a `Table` of named `Column`s (cells.Column; rows added by column name):
the validation paper table, the failing out-of-sample comparisons, what the validation
skipped, the calibration and the trends (the decision tables: tables_decision.py)."""
from __future__ import annotations

from collections import Counter

import pandas as pd

from pipeline.report.cells import (DASH, PA_PER_BAR, Column, Table, absent_reason,
                                   comparison_label, fmt, fmt_interval, is_num, natural_key, num,
                                   param_label, plain_names, run_anchor, short, source_cls,
                                   source_text, status_cls_verdict, text)
from pipeline.report.data import Absent, Inputs
from pipeline.report.selection import (check_name, check_passed, check_reference, check_value,
                                       validation_checks)
from pipeline.report.summary import variant_text

STATUS_TEXT = {"ok": "ok", "recovered": "recovered", "rejected": "rejected",
               "ingest_rejected": "rejected at ingest", "t63_disagrees": "t63 disagrees",
               "too_few_points": "too few points", "no_knee": "no knee"}


def status_text(status: str) -> str:
    return STATUS_TEXT.get(status, status.replace("_", " "))


def or_dash(v) -> str:
    return text(v) or DASH


PAPER_COLUMNS = [
    Column("quantity", "paper's quantity", 22), Column("paper", "paper", 9),
    Column("simulation", "simulation", 10),
    Column("verdict_simulation", "verdict", 8, cls=status_cls_verdict),
    Column("experiment", "experiment", 10),
    Column("verdict_experiment", "verdict", 8, cls=status_cls_verdict),
    Column("allowed", "allowed", 7), Column("note", "note", 26)]
CHECK_COLUMNS = [Column("check", "check", 20), Column("value", "value", 12),
                 Column("reference", "reference", 12), Column("passed", "passed", 8),
                 Column("details", "details", 48)]


def validation_table(inputs: Inputs) -> Table:
    """The paper table of validation.json (paper.after): each reference number against the
    simulation and the experiment, with verdicts. Falls back to a generic list of checks."""
    t = Table("tab-validation", "Validation table: the paper's numbers against simulation and "
              "experiment", PAPER_COLUMNS, compact=True)
    if isinstance(inputs.validation, Absent):
        t.absent = inputs.validation.reason
        return t
    v = inputs.validation
    paper = v.get("paper") if isinstance(v.get("paper"), dict) else None
    rows = paper.get("rows", paper.get("after")) if paper else None
    if isinstance(rows, list) and rows:
        t.note = (f"From validation.json (paper.after): simulation model "
                  f"{variant_text(v.get('model_variant_after', ''))}. Experiment values of "
                  "source=emulated "
                  "runs are SYNTHETIC.")
        t.note += (" A claim of the paper's simulation counts its simulation verdict, one of "
                   "its experiment its experiment verdict (validation.json paper_summary); a "
                   "verdict in parentheses is shown for comparison and not counted.")
        # a note shared by several rows is said once, in the table's note, as [a], [b], ...
        shared = [n for n, c in Counter(text(r.get("note")) for r in rows
                                        if isinstance(r, dict)).items() if n and c > 2]
        marks = {n: f"[{chr(ord('a') + i)}]" for i, n in enumerate(shared)}
        if marks:
            t.note += " Notes shared by several rows: " + "; ".join(
                f"{m} {n}" for n, m in marks.items()) + "."
        for r in rows:
            if not isinstance(r, dict):
                continue
            if text(r.get("note")) in marks:
                r = {**r, "note": marks[text(r.get("note"))]}
            key = text(r.get("key"))
            vs, ve = text(r.get("verdict_simulation")), text(r.get("verdict_experiment"))
            counted = "simulation" if key.startswith("simulation.") else "experiment"
            shown = {w: (v if w == counted or v not in ("pass", "fail") else f"({v})")
                     for w, v in (("simulation", vs), ("experiment", ve))}
            t.add({"quantity": paper_key_text(key), "paper": short(r.get("paper"), 60),
                   "simulation": short(r.get("simulation"), 60),
                   "verdict_simulation": shown["simulation"],
                   "experiment": short(r.get("experiment"), 60),
                   "verdict_experiment": shown["experiment"],
                   "allowed": short(r.get("allowed")), "note": short(plain_names(r.get("note")))})
        return t
    checks = validation_checks(v)
    if not checks:
        t.absent = "validation.json holds neither a paper table nor checks"
        return t
    t.columns = CHECK_COLUMNS
    for i, c in enumerate(checks):
        p = check_passed(c)
        rest = {k: x for k, x in c.items() if k not in ("name", "id", "check", "quantity",
                                                         "value", "reference", "passed",
                                                         "status")}
        details = "; ".join(f"{k}: {short(x, 60)}" for k, x in sorted(rest.items()))
        t.add({"check": check_name(c, i), "value": short(check_value(c)),
               "reference": short(check_reference(c)),
               "passed": DASH if p is None else ("pass" if p else "FAIL"),
               "details": short(details, 300)},
              cls={"passed": None if p is None else ("ok" if p else "bad")})
    return t
def paper_key_text(key: str) -> str:
    """'experiment.reservoir.strokes_before_stop' -> 'experiment, reservoir: strokes before
    stop' (a reader's label for the paper-reference key)."""
    parts = key.split(".")
    if len(parts) < 2:
        return key.replace("_", " ")
    if parts[-2] == "table1":       # the paper's Table 1: model parameters, with their units
        return (", ".join(p.replace("_", " ") for p in parts[:-2]) + ", Table 1: "
                + param_label(parts[-1]))
    return ", ".join(param_label(p) for p in parts[:-1]) + ": " + param_label(parts[-1])


CALIBRATION_COLUMNS = [
    Column("parameter", "parameter", 16, param_label),
    Column("estimate", "estimate [interval]", 20), Column("stderr", "std. error", 9),
    Column("start", "start", 8), Column("bounds", "bounds", 12),
    Column("at_bound", "at bound", 6, fmt),
    Column("identifiable", "identifiable", 10, fmt, lambda ok: None if ok else "warn"),
    Column("reason", "reason", 19, short)]


def calibration_table(inputs: Inputs) -> Table:
    t = Table("tab-calibration", "Calibration estimates", CALIBRATION_COLUMNS, compact=True)
    cal = inputs.validation.get("calibration") if isinstance(inputs.validation, dict) else None
    if not isinstance(cal, dict) or not isinstance(cal.get("estimates"), list):
        t.absent = (absent_reason(inputs.validation) or
                    "validation.json has no calibration.estimates")
        return t
    t.note = (f"Model parameters fitted to the experiment runs {', '.join(map(str, cal.get('runs', [])))} "
              f"starting from {cal.get('start_model', '?')} (validation stage); scaled rms "
              f"{fmt(cal.get('rms_scaled_before'), '.3g')} before, "
              f"{fmt(cal.get('rms_scaled_after'), '.3g')} after"
              + ("; the runs are SYNTHETIC" if cal.get("synthetic") else "") + ".")
    for e in cal["estimates"]:
        if not isinstance(e, dict):
            continue
        t.add({"parameter": e.get("name"),
               "estimate": fmt_interval(e.get("value"), e.get("lo"), e.get("hi")),
               "stderr": fmt(e.get("stderr"), ".2g"), "start": fmt(e.get("initial"), ".4g"),
               "bounds": f"[{fmt(e.get('min'), '.3g')}, {fmt(e.get('max'), '.3g')}]",
               "at_bound": e.get("at_bound"), "identifiable": e.get("identifiable"),
               "reason": e.get("reason")})
    return t


TREND_QUANTITIES = {"tau_c_p0_s": ("τ_c at p_r0 = 0", "s", ".3f"),
                    "knee_gauge_pa": ("knee p_r0", "bar", ".2f"),
                    "c_re": ("C_re", "", ".3f"),
                    "peak_v_m_s": ("peak speed", "m/s", ".3f"),
                    "strokes_to_stall": ("full strokes to stall", "", ".1f")}
TREND_COLUMNS = [
    Column("rig", "rig", 12), Column("quantity", "quantity", 13),
    Column("condition", "condition", 15, text), Column("night", "night", 9, text),
    Column("value", "value", 8), Column("baseline", "baseline", 8), Column("drift", "drift", 6),
    Column("limit", "limit", 6), Column("alarm", "alarm", 6, cls=lambda a: "bad" if a else None),
    Column("runs", "runs", 4, text), Column("note", "note", 13, short)]


def trends_table(inputs: Inputs) -> Table:
    """Trends across nights per rig (aircap nightly), with the drift alarms; shown only once
    there are at least two nights (a single night has no trend and no baseline)."""
    t = Table("tab-trends", "Trends across nights, per rig", TREND_COLUMNS, compact=True)
    tr = inputs.trends
    if not isinstance(tr, pd.DataFrame):
        t.absent = absent_reason(tr)
        return t
    nights = sorted(tr["night"].dropna().astype(str).unique())
    # a trend is a series (origin, rig, quantity, condition) over nights: one with a single
    # night has no baseline and no drift, so it is left out (two rigs logged on two different
    # nights are two nights in all, but no trend)
    series = ["source", "rig_id", "quantity", "condition"]
    per_series = tr.groupby(series, dropna=False)["night"].transform("nunique")
    tr = tr[per_series >= 2]
    if tr.empty:
        t.absent = (f"trends need a series with at least two nights; every rig and quantity "
                    f"here has one night ({', '.join(nights) or 'none'})")
        return t
    alarms = 0
    order = {q: i for i, q in enumerate(TREND_QUANTITIES)}
    tr = tr.assign(_q=tr["quantity"].map(order).fillna(99)).sort_values(
        ["source", "rig_id", "_q", "condition", "night"], kind="stable")
    for rec in tr.to_dict("records"):
        label, unit, spec = TREND_QUANTITIES.get(rec.get("quantity"),
                                                 (text(rec.get("quantity")).replace("_", " "), "", ".4g"))
        scale = 1 / PA_PER_BAR if rec.get("quantity") == "knee_gauge_pa" else 1.0

        def numtxt(v):
            return fmt(float(v) * scale, spec) if is_num(v) else DASH
        alarm = str(rec.get("alarm")).lower() == "true"
        alarms += alarm
        synthetic = source_cls(text(rec.get("source"))) == "synthetic"     # the one rule
        drift = rec.get("drift_rel")
        t.add({"rig": f"{text(rec.get('rig_id'))} ({source_text(text(rec.get('source')))})",
               "quantity": f"{label}" + (f" ({unit})" if unit else ""),
               "condition": rec.get("condition"), "night": rec.get("night"),
               "value": numtxt(rec.get("value")), "baseline": numtxt(rec.get("baseline")),
               "drift": fmt(float(drift) * 100, "+.1f") + " %" if is_num(drift) else DASH,
               "limit": fmt(float(rec.get("limit_rel")) * 100, ".0f") + " %"
               if is_num(rec.get("limit_rel")) else DASH,
               "alarm": "ALARM" if alarm else "", "runs": rec.get("n_runs"),
               "note": rec.get("note")},
              cls={"rig": "synthetic" if synthetic else None})
    t.note = (f"{alarms} alarm(s). Baseline: median of a series' first nights; an alarm when a "
              "value drifts beyond its limit (nightly.drift_limits_rel): a leak shows as a "
              "falling knee, C_re and strokes to stall, rising friction as falling peak speeds "
              "and a rising τ_c at p_r0 = 0. Series with a single night are left out. Written by aircap nightly.")
    return t


def _verdict_counts(c) -> str:
    if not isinstance(c, dict):
        return DASH
    return f"{c.get('pass', 0)} pass, {c.get('fail', 0)} fail, {c.get('n/a', 0)} n/a"


TRACE_UNITS = {"m": ("mm", 1e3, ".3g"), "m/s": ("m/s", 1.0, ".3g"), "Pa": ("bar", 1 / PA_PER_BAR, ".3g")}


def _trace_reason(r: dict) -> str:
    """A failing trace comparison's reason in a reader's words: the normalized RMSE against the
    allowed value, and the largest deviation with its time and stroke (stroke -1 in
    validation.json: before the first stroke)."""
    unit, scale, spec = TRACE_UNITS.get(text(r.get("unit")), (text(r.get("unit")), 1.0, ".3g"))
    stroke = r.get("stroke_at_max_dev")
    where = ("before the first stroke" if not is_num(stroke) or num(stroke) < 0
             else f"stroke {int(num(stroke))}")
    dev = num(r.get("max_dev_signed"))
    return (f"normalized RMSE {fmt(r.get('nrmse'), '.3g')} above the allowed "
            f"{fmt(r.get('allowed'), '.3g')}; largest deviation "
            f"{fmt(dev * scale if is_num(dev) else dev, '+' + spec)} {unit} at t = "
            f"{fmt(r.get('t_max_dev_s'), '.2f')} s ({where})")


OOS_FAIL_COLUMNS = [
    Column("rig", "rig", 8, or_dash), Column("comparison", "comparison", 22),
    Column("run", "run", 20, lambda r: short(r, 60)), Column("value", "value (allowed)", 12),
    Column("verdict", "verdict", 7, cls=status_cls_verdict),
    Column("reason", "reason", 31, lambda r: short(r, 300))]


def out_of_sample_fails_table(inputs: Inputs) -> Table:
    """validation.json comparisons.after: every out-of-sample comparison (the calibration never
    saw its run) that fails, with its reason; in-sample rows are fit quality and not listed."""
    t = Table("tab-oos-fails", "Validation after calibration: out-of-sample comparisons that "
              "fail, with the reason", OOS_FAIL_COLUMNS, compact=True)
    v = inputs.validation
    after = ((v.get("comparisons") or {}).get("after") if isinstance(v, dict) else None)
    if not isinstance(after, dict):
        t.absent = (inputs.validation.reason if isinstance(v, Absent)
                    else "validation.json holds no comparisons after calibration")
        return t
    n_out = 0
    for group in ("traces", "scalars", "tau_c", "knee"):
        for r in after.get(group) or []:
            if not isinstance(r, dict) or r.get("in_sample"):
                continue
            n_out += 1
            if r.get("verdict") != "fail":
                continue
            value = r.get("nrmse") if group == "traces" else r.get("difference")
            t.add({"rig": r.get("calibration_rig"),
                   "comparison": comparison_label(f"{text(r.get('quantity'))} · "
                                                  f"{text(r.get('scenario'))}"),
                   "run": r.get("run_id"),
                   "value": f"{fmt(value, '.3g')} ({fmt(r.get('allowed'), '.3g')})",
                   "verdict": "fail",
                   "reason": _trace_reason(r) if group == "traces" else r.get("reason")})
    t.note = (f"{len(t.rows)} of {n_out} out-of-sample comparisons fail "
              f"({_verdict_counts(after.get('counts'))}). Value: normalized RMSE for traces, "
              "model minus experiment otherwise. Experiment values of source=emulated runs are "
              "SYNTHETIC.")
    if not t.rows:
        t.absent = f"no out-of-sample comparison fails ({_verdict_counts(after.get('counts'))})"
    return t


SKIPPED_COLUMNS = [
    Column("run", "run", 24, or_dash), Column("rig", "rig", 9, or_dash),
    Column("origin", "origin", 12, lambda s: source_text(text(s)) if s else DASH),
    Column("part", "part", 12, lambda p: text(p).replace("_", " ") or DASH),
    Column("reason", "reason", 43, or_dash)]


def validation_skipped_table(inputs: Inputs) -> Table:
    """validation.json `skipped`: what the validation could not compare or calibrate (a run
    the model cannot simulate, a rig without the runs a calibration needs), and why."""
    t = Table("tab-val-skipped", "Validation: runs and parts not compared, with reasons",
              SKIPPED_COLUMNS)
    v = inputs.validation
    if isinstance(v, Absent):
        t.absent = v.reason
        return t
    rows = v.get("skipped")
    rows = [r for r in rows if isinstance(r, dict)] if isinstance(rows, list) else []
    for r in sorted(rows, key=lambda r: (natural_key(text(r.get("rig_id"))),
                                         natural_key(text(r.get("run_id"))))):
        rid = text(r.get("run_id"))
        t.add({"run": rid, "rig": r.get("rig_id"), "origin": r.get("source"),
               "part": r.get("part"), "reason": r.get("reason")},
              hrefs={"run": f"#{run_anchor(rid)}"} if rid and rid in inputs.meta else None)
    t.note = ("Every run and part the validation compared is in the tables above; these it "
              "could not, each with its reason (validation.json skipped)." if t.rows else
              "The validation compared every run it was given (validation.json skipped is empty).")
    return t
