"""The report's tables, each a function of `Inputs` returning a `Table` of `Cell`s: inventory,
rejected files, step fits, knee, strokes, stick-slip events, the air-balance check, the
validation paper table, calibration and trends. Rows in numeric order (a sweep reads 0, 0.5,
1, ... bar), numbers rounded to their uncertainty, no code names as headers."""
from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd

from pipeline.analysis.airbalance import balance_check, cycle_balance
from pipeline.report.cells import (DASH, PA_PER_BAR, param_label, plain_names, comparison_label, Cell, Table, absent_reason, bar, cells, fmt,
                                   fmt_column,
                                   fmt_interval, frame_or, is_num, natural_key, num, run_anchor,
                                   file_anchor,
                                   short, source_cls, source_text, status_cls,
                                   status_cls_verdict, text)
from pipeline.report.data import Absent, Inputs, step_table
from pipeline.report.summary import stop_value_text, variant_text
from pipeline.report.params import ReportParams
from pipeline.report.selection import (knee_rows, meta_float, p_atm, run_index, run_source,
                                    threshold_m_s, validation_checks, check_name, check_passed,
                                    check_value, check_reference)

STATUS_TEXT = {"ok": "ok", "recovered": "recovered", "rejected": "rejected",
               "ingest_rejected": "rejected at ingest", "t63_disagrees": "t63 disagrees",
               "too_few_points": "too few points", "no_knee": "no knee"}


def status_text(status: str) -> str:
    return STATUS_TEXT.get(status, status.replace("_", " "))


def inventory_table(inputs: Inputs) -> Table:
    t = Table("tab-inventory", "Run inventory: every input file",
              ["#", "file", "run", "origin", "kind", "exhaust", "format", "status",
               "samples", "rate (Hz)", "length (s)", "sha256, first 8"],
              compact=True, widths=[3, 19, 17, 11, 5, 10, 8, 9, 8, 5, 6, 9],
              note="Every input file, in natural order of its name (pr0.5 after pr0, pr10 "
                   "after pr9); #: its place in ingest order. SYNTHETIC marks emulated data (not a "
                   "measurement), not an error. The run name links to its detail section; "
                   "sha256: the first 8 hex digits (the full hashes are in the provenance).")
    inv = frame_or(inputs.inventory)
    if inv is None:
        t.absent = inputs.inventory.reason
        return t
    recs = sorted(enumerate(inv.to_dict("records")), key=lambda ir: natural_key(text(ir[1].get("file"))))
    for i, rec in recs:
        rid = text(rec.get("run_id"))
        anchor = run_anchor(rid) if rid else file_anchor(i)
        st = text(rec.get("status"))
        src = text(rec.get("source"))
        t.rows.append(cells([str(i + 1), text(rec.get("file")), rid or "(no run id)",
                             source_text(src), text(rec.get("experiment")),
                             text(rec.get("exhaust")), text(rec.get("format")), st,
                             fmt(rec.get("n_samples"), ".0f"),
                             fmt(rec.get("sample_rate_hz"), ".0f"),
                             fmt(rec.get("duration_s"), ".1f"),
                             text(rec.get("sha256"))[:8] or DASH],
                            hrefs={2: f"#{anchor}"},
                            cls={7: status_cls(st), 3: source_cls(src), 0: "num", 8: "num",
                                 9: "num", 10: "num"}))
    return t


def rejected_table(inputs: Inputs) -> Table:
    t = Table("tab-rejected", "Rejected and partly recovered files, with reasons",
              ["#", "file", "status", "kept", "reason"], widths=[3, 30, 9, 7, 51],
              note="Files rejected at ingest are not analysed (and appear in no result "
                   "table); recovered files are analysed on the samples that could be read.")
    inv = frame_or(inputs.inventory)
    if inv is None:
        t.absent = inputs.inventory.reason
        return t
    for i, rec in enumerate(inv.to_dict("records")):
        st = text(rec.get("status"))
        if st == "ok":
            continue
        rid = text(rec.get("run_id"))
        t.rows.append(cells([str(i + 1), text(rec.get("file")), st,
                             fmt(rec.get("recovered_fraction"), ".1%"),
                             text(rec.get("reason"))],
                            hrefs={1: f"#{run_anchor(rid) if rid else file_anchor(i)}"},
                            cls={2: status_cls(st)}))
    if not t.rows:
        t.note = "Every input file was read completely."
    return t


STROKE_COLUMNS = ["run", "#", "direction", "start (s)", "end (s)", "travel (mm)", "full",
                  "stall", "peak |v| (m/s)", "mean |v| (m/s)", "t90 (s)", "p_r at start (bar)",
                  "Δp_r (bar)", "air (g)", "slip (s)"]


def stroke_rows(inputs: Inputs) -> list[tuple[str, list[Cell]]] | None:
    """(run_id, cells) of every stroke, in the strokes table's order, the run cell without its
    link; None when there is no strokes table. Built once per report, column by column (a
    night holds tens of thousands of strokes), and shared by the appendix table and the run
    sections (strokes_table(rows=...))."""
    st = frame_or(inputs.strokes)
    if st is None:
        return None
    if st.empty:
        return []
    rids = [text(v) for v in st["run_id"].tolist()]
    pa0 = [p_atm(inputs.meta.get(r, {})) for r in rids]
    def numeric(name):
        return pd.to_numeric(st[name], errors="coerce").replace([math.inf, -math.inf], math.nan)
    stalled = st["stalled"].tolist()
    slip = (st["stick_slip_s"].to_numpy() if "stick_slip_s" in st.columns
            else np.full(len(st), None, dtype=object))
    cols = [rids,
            fmt_column(st["stroke"].to_numpy(), ".0f"),
            [text(v) for v in st["direction"].tolist()],
            fmt_column(st["t_start_s"].to_numpy(), ".2f"),
            fmt_column(st["t_end_s"].to_numpy(), ".2f"),
            fmt_column(st["travel_m"].to_numpy(), ".1f", 1e-3),
            [fmt(bool(v)) for v in st["full"].tolist()],
            [fmt(bool(v)) for v in stalled],
            fmt_column(numeric("peak_v_m_s").abs().to_numpy(), ".3f"),
            fmt_column(numeric("mean_v_m_s").abs().to_numpy(), ".3f"),
            fmt_column(st["t90_s"].to_numpy(), ".2f"),
            fmt_column(numeric("p_r_start_pa").to_numpy() - np.asarray(pa0, dtype=float),
                       ".2f", PA_PER_BAR),
            fmt_column(st["p_r_rise_pa"].to_numpy(), ".2f", PA_PER_BAR),
            fmt_column(st["m_captured_kg"].to_numpy(), ".2f", 1e-3),
            fmt_column(slip, ".2f")]
    rows = []
    for i, values in enumerate(zip(*cols)):
        row = [Cell(v) for v in values]
        if stalled[i]:
            row[7] = Cell(values[7], None, "warn")
        rows.append((rids[i], row))
    return rows


def strokes_table(inputs: Inputs, run_id: str | None = None,
                  rows: list[tuple[str, list[Cell]]] | None = None) -> Table:
    """The per-stroke table: every stroke (run names link to their sections), or those of
    `run_id`; `rows` from stroke_rows(inputs) when the caller has them already."""
    t = Table("tab-strokes" if run_id is None else f"tab-strokes-{run_id}",
              "Per-stroke table", list(STROKE_COLUMNS),
              compact=True, widths=[21, 4, 8, 6, 6, 6, 4, 5, 6, 6, 5, 7, 6, 5, 5],
              note="From aircap kinematics (docs/kinematics.md). #: stroke number; p_r at "
                   "start: reservoir gauge pressure; air: captured, isothermal V_r Δp_r / (R T); "
                   "slip: time in stick-slip.")
    if rows is None:
        rows = stroke_rows(inputs)
    if rows is None:
        t.absent = inputs.strokes.reason
        return t
    if run_id is not None:
        t.rows = [row for rid, row in rows if rid == run_id]
    else:
        t.rows = [[Cell(row[0].text, f"#{run_anchor(rid)}", row[0].cls)] + row[1:]
                  for rid, row in rows]
    if not t.rows:
        t.note = "No strokes."
    return t


def stick_slip_table(inputs: Inputs, run_id: str | None = None) -> Table:
    t = Table("tab-stickslip" if run_id is None else f"tab-stickslip-{run_id}",
              "Stick-slip and stall events",
              ["run", "stroke", "kind", "start (s)", "end (s)", "duration (s)",
               "min |v| (m/s)", "position (mm)", "share of stroke"],
              widths=[26, 6, 9, 8, 8, 9, 9, 9, 9],
              note=f"Events where |v| fell below the threshold ({threshold_m_s(inputs):g} m/s) "
                   "inside the stroke's band (aircap kinematics).")
    ev = frame_or(inputs.stick_slip)
    if ev is None:
        t.absent = inputs.stick_slip.reason
        return t
    if run_id is not None:
        ev = ev[ev["run_id"] == run_id]
    for rec in ev.to_dict("records"):
        rid = text(rec["run_id"])
        t.rows.append(cells([rid, fmt(rec["stroke"], ".0f"), text(rec["kind"]).replace("_", "-"),
                             fmt(rec["t_start_s"], ".2f"), fmt(rec["t_end_s"], ".2f"),
                             fmt(rec["duration_s"], ".2f"), fmt(rec["v_min_m_s"], ".3f"),
                             fmt(rec["x_m"], ".0f", 1e-3), fmt(rec["fraction"], ".2f")],
                            hrefs={0: f"#{run_anchor(rid)}"} if run_id is None else None))
    if not t.rows:
        t.note += " None found."
    return t


def steps_table(inputs: Inputs, run_id: str | None = None) -> Table:
    """Step fits of the runs that were read (a file rejected at ingest is in the rejected
    table, not here), in numeric order of origin, supply and p_r0."""
    t = Table("tab-steps" if run_id is None else f"tab-steps-{run_id}",
              "Step-response fits: τ_c with intervals and flags",
              ["run", "origin", "P_s (bar)", "p_r0 (bar)", "τ_c (s) [interval]", "t63 (s)",
               "R²", "censored", "in the knee", "status", "flags", "reason"], compact=True,
              widths=[17, 12, 5, 5, 12, 5, 5, 7, 6, 9, 10, 11])
    s = step_table(inputs)
    if isinstance(s, Absent):
        t.absent = s.reason
        return t
    conf = num(s["confidence"].dropna().iloc[0]) if "confidence" in s and s["confidence"].notna().any() else math.nan
    t.note = ("First-order fits of aircap fit (docs/fits.md). In the knee: the runs whose τ_c "
              "the knee uses (steps.csv knee_role: a measured τ_c, a censored one as its lower "
              "bound). "
              f"Intervals: {fmt(conf, '.0%') if is_num(conf) else 'the'} confidence level of "
              "fit.step.confidence. Censored: " + (
                  "the response did not reach 63 % inside the record: τ_c is above the "
                  "lower bound shown (≥ T)."
                  if s["censored"].notna().any() else
                  "not available yet (steps.csv has no tau_c_censored column)."))
    if run_id is not None:
        s = s[s["run_id"] == run_id]
    for rec in s.to_dict("records"):
        rid = text(rec["run_id"])
        st = text(rec["status"])
        href = f"#{run_anchor(rid)}" if rid in inputs.meta and run_id is None else None
        src = text(rec.get("source"))
        cens = rec.get("censored")
        tau = (f"≥ {fmt(rec.get('tau_c_lower_bound_s'), '.2f')}" if str(cens) == "True" else
               fmt_interval(rec.get("tau_c_s"), rec.get("tau_c_lo_s"), rec.get("tau_c_hi_s")))
        t.rows.append(cells([rid, source_text(src), bar(rec.get("p_s_gauge_pa")),
                             bar(rec.get("p_r0_gauge_pa")), tau,
                             fmt(rec.get("t63_s"), ".2f"), fmt(rec.get("r2"), ".3f"),
                             {"True": "yes", "False": "no"}.get(str(cens), DASH),
                             fmt(bool(rec.get("in_knee"))), status_text(st), text(rec.get("flags")).replace(";", ", ").replace("_", " "),
                             text(rec.get("reason"))],
                            hrefs={0: href} if href else None,
                            cls={9: status_cls(st), 1: source_cls(src)}))
    return t


def knee_table(inputs: Inputs) -> Table:
    t = Table("tab-knee", "Knee of τ_c(p_r0) and C_re per rig and supply pressure",
              ["origin", "rig", "P_s (bar)", "status", "knee p_r0 (bar) [interval]",
               "C_re [interval]", "C_re, absolute pressures [interval]", "critical ratio C_r",
               "runs used / levels", "C_re hinge / Kneedle", "reason"],
              widths=[12, 7, 5, 6, 12, 12, 12, 7, 7, 9, 11],
              note="Knee: the p_r0 at which the monotone curve through the levels' τ_c first "
                   "exceeds its flat-region level by the primary slowdown, censored runs "
                   "counted; interval by Monte Carlo over the levels' τ_c, the measured p_r0 "
                   "and the interpolation error (only the last for the deterministic "
                   "simulation; docs/fits.md). C_re = p_r0(knee) / P_s, both "
                   "gauge (paper eq. 10); the absolute-pressure ratio is compared with the "
                   "critical ratio C_r of eq. 2. Hinge regression and Kneedle are cross-checks.")
    k = knee_rows(inputs)
    if k is None:
        t.absent = inputs.knee.reason
        return t
    k = k.sort_values(["source", "p_s_gauge_pa"], kind="stable")
    for rec in k.to_dict("records"):
        st = text(rec["status"])
        src = text(rec.get("source"))
        t.rows.append(cells([source_text(src), text(rec.get("rig_id")) or DASH,
                             bar(rec["p_s_gauge_pa"]), status_text(st),
                             fmt_interval(rec.get("knee_gauge_pa"), rec.get("knee_lo_gauge_pa"),
                                          rec.get("knee_hi_gauge_pa"), scale=PA_PER_BAR),
                             fmt_interval(rec.get("c_re"), rec.get("c_re_lo"), rec.get("c_re_hi")),
                             fmt_interval(rec.get("c_re_abs"), rec.get("c_re_abs_lo"),
                                          rec.get("c_re_abs_hi")),
                             fmt(rec.get("c_r"), ".3f"),
                             f"{fmt(rec.get('n_used'), '.0f')} / {fmt(rec.get('n_levels'), '.0f')}",
                             f"{fmt(rec.get('c_re_hinge'), '.3f')} / {fmt(rec.get('c_re_kneedle'), '.3f')}",
                             text(rec.get("reason"))],
                            cls={3: status_cls(st), 0: source_cls(src)}))
    return t


def validation_table(inputs: Inputs) -> Table:
    """The paper table of validation.json (paper.after): each reference number against the
    simulation and the experiment, with verdicts. Falls back to a generic list of checks."""
    t = Table("tab-validation", "Validation table: the paper's numbers against simulation and "
              "experiment", ["paper's quantity", "paper", "simulation", "verdict", "experiment",
                             "verdict", "allowed", "note"], compact=True,
              widths=[22, 9, 10, 8, 10, 8, 7, 26])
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
        from collections import Counter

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
            t.rows.append(cells([paper_key_text(key), short(r.get("paper"), 60),
                                 short(r.get("simulation"), 60), shown["simulation"],
                                 short(r.get("experiment"), 60), shown["experiment"],
                                 short(r.get("allowed")), short(plain_names(r.get("note")))],
                                cls={3: status_cls_verdict(shown["simulation"]),
                                     5: status_cls_verdict(shown["experiment"])}))
        return t
    checks = validation_checks(v)
    if not checks:
        t.absent = "validation.json holds neither a paper table nor checks"
        return t
    t.columns, t.widths = ["check", "value", "reference", "passed", "details"], [20, 12, 12, 8, 48]
    for i, c in enumerate(checks):
        p = check_passed(c)
        rest = {k: x for k, x in c.items() if k not in ("name", "id", "check", "quantity",
                                                         "value", "reference", "passed",
                                                         "status")}
        details = "; ".join(f"{k}: {short(x, 60)}" for k, x in sorted(rest.items()))
        t.rows.append(cells([check_name(c, i), short(check_value(c)), short(check_reference(c)),
                             DASH if p is None else ("pass" if p else "FAIL"),
                             short(details, 300)],
                            cls={3: None if p is None else ("ok" if p else "bad")}))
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


def calibration_table(inputs: Inputs) -> Table:
    t = Table("tab-calibration", "Calibration estimates",
              ["parameter", "estimate [interval]", "std. error", "start", "bounds",
               "at bound", "identifiable", "reason"], compact=True,
              widths=[16, 20, 9, 8, 12, 6, 10, 19])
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
        t.rows.append(cells([param_label(e.get("name")),
                             fmt_interval(e.get("value"), e.get("lo"), e.get("hi")),
                             fmt(e.get("stderr"), ".2g"), fmt(e.get("initial"), ".4g"),
                             f"[{fmt(e.get('min'), '.3g')}, {fmt(e.get('max'), '.3g')}]",
                             fmt(e.get("at_bound")), fmt(e.get("identifiable")),
                             short(e.get("reason"))],
                            cls={6: None if e.get("identifiable") else "warn"}))
    return t


TREND_QUANTITIES = {"tau_c_p0_s": ("τ_c at p_r0 = 0", "s", ".3f"),
                    "knee_gauge_pa": ("knee p_r0", "bar", ".2f"),
                    "c_re": ("C_re", "", ".3f"),
                    "peak_v_m_s": ("peak speed", "m/s", ".3f"),
                    "strokes_to_stall": ("full strokes to stall", "", ".1f")}


def trends_table(inputs: Inputs) -> Table:
    """Trends across nights per rig (aircap nightly), with the drift alarms; shown only once
    there are at least two nights (a single night has no trend and no baseline)."""
    t = Table("tab-trends", "Trends across nights, per rig",
              ["rig", "quantity", "condition", "night", "value", "baseline", "drift",
               "limit", "alarm", "runs", "note"], compact=True,
              widths=[12, 13, 15, 9, 8, 8, 6, 6, 6, 4, 13])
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
        rig = f"{text(rec.get('rig_id'))} ({source_text(text(rec.get('source')))})"
        drift = rec.get("drift_rel")
        t.rows.append(cells([rig, f"{label}" + (f" ({unit})" if unit else ""),
                             text(rec.get("condition")), text(rec.get("night")),
                             numtxt(rec.get("value")), numtxt(rec.get("baseline")),
                             fmt(float(drift) * 100, "+.1f") + " %" if is_num(drift) else DASH,
                             fmt(float(rec.get("limit_rel")) * 100, ".0f") + " %"
                             if is_num(rec.get("limit_rel")) else DASH,
                             "ALARM" if alarm else "", text(rec.get("n_runs")),
                             short(rec.get("note"))],
                            cls={8: "bad" if alarm else None,
                                 0: "synthetic" if synthetic else None}))
    t.note = (f"{alarms} alarm(s). Baseline: median of a series' first nights; an alarm when a "
              "value drifts beyond its limit (nightly.drift_limits_rel): a leak shows as a "
              "falling knee, C_re and strokes to stall, rising friction as falling peak speeds "
              "and a rising τ_c at p_r0 = 0. Series with a single night are left out. Written by aircap nightly.")
    return t


def air_balance(inputs: Inputs, params: ReportParams) -> tuple[Table, list[dict]]:
    """The air balance per cycle of the capture runs as a check (pipeline.analysis.airbalance):
    captured against the estimated supplied air, and per run whether the mean ratio lies
    within 1 ± report.air_balance_tolerance_rel."""
    tol = params.air_balance_tolerance_rel
    t = Table("tab-air", "Air balance check: captured against estimated supplied air, per cycle",
              ["run", "origin", "cycle", "strokes", "captured (g)", "supplied, estimate (g)",
               "captured / supplied", "p_r at end (bar)"], widths=[30, 12, 6, 8, 10, 12, 10, 10],
              note="A consistency check, not a result: every exhausted stroke goes through the "
                   "non-return valves into the reservoir, so captured ≈ supplied is expected. "
                   "Captured: Σ V_r Δp_r/(R T) (aircap kinematics). Supplied: isothermal "
                   "p V/(R T) of the driving chamber's swept volume (dead volumes and rod "
                   f"neglected, R = {params.gas_constant_j_kg_k:g} J/(kg K), "
                   f"T = {params.temperature_k:g} K), which underestimates the supply; the "
                   f"check passes when the mean ratio over unstalled cycles lies within "
                   f"1 ± {tol:g} (report.air_balance_tolerance_rel).")
    st = frame_or(inputs.strokes)
    if st is None:
        t.absent = inputs.strokes.reason
        return t, []
    inv = run_index(inputs)
    res_runs = [r for r in inv.loc[(inv["exhaust"] == "reservoir") &
                                   (inv["experiment"] == "cyclic"), "run_id"]
                if isinstance(r, str) and r in inputs.samples]
    checks = []
    for rid in res_runs:
        sub = st[st["run_id"] == rid]
        if sub.empty:
            continue
        samples, meta = inputs.samples[rid], inputs.meta[rid]
        pa0 = p_atm(meta)
        cyc = cycle_balance(sub, samples["x_m"].to_numpy(), samples["p_a_pa"].to_numpy(),
                            samples["p_b_pa"].to_numpy(), meta_float(meta, "bore_m"),
                            meta_float(meta, "stroke_m"), params.gas_constant_j_kg_k,
                            params.temperature_k)
        src = run_source(inputs, rid)
        for c in cyc:
            t.rows.append(cells([rid, source_text(src), str(c.cycle),
                                 ", ".join(str(s) for s in c.strokes),
                                 fmt(c.captured_kg, ".2f", 1e-3), fmt(c.supplied_kg, ".2f", 1e-3),
                                 fmt(c.ratio, ".2f"), fmt(c.p_r_end_pa - pa0, ".2f", PA_PER_BAR)],
                                hrefs={0: f"#{run_anchor(rid)}"},
                                cls={1: source_cls(src),
                                     6: "warn" if c.stalled else None}))
        chk = balance_check(cyc, tol)
        chk.update(run_id=rid, source=src)
        checks.append(chk)
    if not t.rows:
        t.absent = "no cyclic reservoir run with strokes"
    return t, checks


def _verdict_counts(c) -> str:
    if not isinstance(c, dict):
        return DASH
    return f"{c.get('pass', 0)} pass, {c.get('fail', 0)} fail, {c.get('n/a', 0)} n/a"


def decision_table(inputs: Inputs) -> Table:
    """validation.json `decision`: per rig and supply where to stop capturing, the stored
    share of the supplied air's exergy there, and the checks of a run stopped there."""
    t = Table("tab-decision", "Decision: where to stop capturing, per rig and supply pressure",
              ["rig", "P_s (bar)", "stop capture at p_r (bar gauge) [interval]", "from",
               "stored exergy share [interval]", "strokes captured / run",
               "worst peak-speed drop (check)", "mass balance error (check)"],
              widths=[8, 6, 17, 17, 15, 9, 14, 14])
    v = inputs.validation
    rows = v.get("decision") if isinstance(v, dict) else None
    if not isinstance(rows, list) or not rows:
        t.absent = (inputs.validation.reason if isinstance(v, Absent)
                    else "validation.json holds no decision rows")
        return t
    for r in sorted((r for r in rows if isinstance(r, dict)),
                    key=lambda r: (natural_key(text(r.get("rig_id"))), num(r.get("p_s_gauge_pa")))):
        sc, mc = text(r.get("peak_speed_check")), text(r.get("mass_balance_check"))
        drop = (f"{fmt(100 * num(r.get('peak_speed_worst_drop')), '.1f')} % of the first "
                f"(≤ {fmt(100 * num(r.get('peak_speed_tolerance')), '.0f')} %): {sc or DASH}")
        # the error is at the floating-point floor: shown as the bound it is below
        err, tol = num(r.get("mass_balance_error")), num(r.get("mass_balance_tolerance"))
        mass = (f"{'< 1e-12' if is_num(err) and abs(err) < 1e-12 else fmt(err, '.0e')} (allowed "
                f"{fmt(tol, 'g')}): {mc or DASH}")
        t.rows.append(cells([text(r.get("rig_id")) or DASH, bar(r.get("p_s_gauge_pa")),
                             stop_value_text(r),
                             text(r.get("stop_source")) or DASH,
                             fmt_interval(r.get("exergy_stored_share"),
                                          r.get("exergy_stored_share_lo"),
                                          r.get("exergy_stored_share_hi")),
                             f"{fmt(r.get('strokes_captured'), '.0f')} / {fmt(r.get('strokes'), '.0f')}",
                             drop, mass],
                            cls={6: status_cls_verdict(sc), 7: status_cls_verdict(mc)}))
    after = (v.get("comparisons") or {}).get("after") or {}
    t.note = ("Simulated with each rig's calibrated model: a cyclic run that captures until the "
              "stop pressure, then vents. Exergy relative to the atmosphere, as a share of the "
              "supplied air's flow exergy. Validation verdicts after calibration, out of sample: "
              f"{_verdict_counts(after.get('counts'))}; in sample (fit quality, not validation): "
              f"{_verdict_counts(after.get('counts_in_sample'))}. Experiment values of "
              "source=emulated runs are SYNTHETIC.")
    return t


def loso_table(inputs: Inputs) -> Table:
    """validation.json `leave_one_supply_out`: calibrate on two supplies, predict the third's
    knee and C_re (every row out of sample)."""
    t = Table("tab-loso", "Leave one supply out: C_re of a supply the calibration never saw",
              ["rig", "held-out P_s (bar)", "calibrated on (bar)", "C_re experiment",
               "C_re predicted", "difference (allowed)", "verdict", "τ_c of the held-out runs"],
              widths=[8, 9, 11, 11, 11, 16, 8, 26])
    v = inputs.validation
    loso = v.get("leave_one_supply_out") if isinstance(v, dict) else None
    folds = loso.get("folds") if isinstance(loso, dict) else None
    if not isinstance(folds, list) or not folds:
        t.absent = (inputs.validation.reason if isinstance(v, Absent)
                    else "validation.json holds no leave-one-supply-out folds (it needs step "
                         "sweeps at three or more supplies on one rig)")
        return t
    for f in folds:
        if not isinstance(f, dict):
            continue
        c = next((k for k in f.get("knee") or [] if k.get("quantity") == "c_re"), {})
        taus = [x for x in f.get("tau_c") or [] if isinstance(x, dict)]
        tc = {k: sum(1 for x in taus if x.get("verdict") == k) for k in ("pass", "fail", "n/a")}
        vd = text(c.get("verdict"))
        t.rows.append(cells([text(f.get("rig_id")) or DASH,
                             bar(f.get("held_out_supply_gauge_pa")),
                             ", ".join(bar(p) for p in f.get("trained_on_supply_gauge_pa") or []),
                             fmt(c.get("experiment"), ".3f"), fmt(c.get("simulation"), ".3f"),
                             f"{fmt(c.get('difference'), '+.3f')} (±{fmt(c.get('allowed'), '.2f')})",
                             vd or DASH, _verdict_counts(tc)],
                            cls={6: status_cls_verdict(vd)}))
    t.note = ("Per rig with step sweeps at three or more supplies: the model calibrated on the "
              "step runs of the other supplies predicts the held-out supply's τ_c of every step "
              "run and its knee and C_re; every row is out of sample.")
    return t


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


def _param_list(names: str) -> str:
    """'B_kg_s, hose_volume_r_m3' (comma or semicolon separated) -> human labels."""
    return ", ".join(param_label(n.strip()) for n in re.split(r"[;,]", names) if n.strip())


def whatif_table(inputs: Inputs) -> Table:
    """validation.json `whatif`: C_re of the calibrated model over reservoir volume and supply
    path area, per rig and supply pressure, each with its interval from the calibration's
    parameter draws (draws used / failed). Rows: as calibrated, the volumes, the areas."""
    t = Table("tab-whatif", "What-if: C_re against reservoir volume and supply path area "
              "(calibrated model, interval from the calibration's uncertainty)",
              ["rig", "P_s (bar)", "reservoir volume (L)", "supply path area (mm²)",
               "× calibrated area", "C_re [interval]", "draws used / failed", "knee p_r0 (bar)",
               "status"],
              widths=[8, 6, 12, 10, 9, 25, 10, 9, 11])
    v = inputs.validation
    rows = v.get("whatif") if isinstance(v, dict) else None
    if not isinstance(rows, list) or not rows:
        t.absent = (inputs.validation.reason if isinstance(v, Absent)
                    else "validation.json holds no what-if rows")
        return t
    rows = [r for r in rows if isinstance(r, dict)]
    for r in sorted(rows, key=lambda r: (text(r.get("rig_id")), num(r.get("p_s_gauge_pa")),
                                         not r.get("as_calibrated"),
                                         num(r.get("supply_area_factor")) != 1.0,
                                         num(r.get("supply_area_factor")),
                                         num(r.get("reservoir_volume_m3")))):
        st = text(r.get("status"))
        vol = fmt(num(r.get("reservoir_volume_m3")) * 1e3, ".2g")
        t.rows.append(cells([text(r.get("rig_id")) or DASH, bar(r.get("p_s_gauge_pa")),
                             f"{vol} (as calibrated)" if r.get("as_calibrated") else vol,
                             fmt(num(r.get("supply_area_m2")) * 1e6, ".3g"),
                             fmt(r.get("supply_area_factor"), ".2g"),
                             fmt_interval(r.get("c_re"), r.get("c_re_lo"), r.get("c_re_hi")),
                             f"{fmt(r.get('draws'), '.0f')} / {fmt(r.get('draws_failed'), '.0f')}",
                             bar(r.get("knee_gauge_pa")), status_text(st) if st else DASH],
                            cls={8: status_cls(st)}))
    rigs: dict[str, list[dict]] = {}
    for r in rows:
        rigs.setdefault(text(r.get("rig_id")) or DASH, []).append(r)
    parts = []
    for rig, rr in sorted(rigs.items()):
        if not any(is_num(r.get("c_re_lo")) for r in rr):
            why = next((text(r.get("interval_reason")) for r in rr if r.get("interval_reason")),
                       "")
            parts.append(f"{rig}: no interval ({why or 'not given'})")
            continue
        weak = next((text(r.get("knobs_not_identifiable")) for r in rr
                     if r.get("knobs_not_identifiable")), "")
        shared = any(r.get("jacobian") == "shared" for r in rr)
        parts.append(f"{rig}: {'one linearization per supply' if shared else 'one per row'}"
                     + (f"; not identifiable: {_param_list(weak)} (propagated linearly: "
                        "the interval may be too narrow)" if weak else ""))
    t.note = ("Step sweeps simulated with each rig's calibrated model (noise-free), the knee "
              "found as for the measured sweeps. Interval (95 %): the calibration's parameter "
              "draws propagated to C_re (τ_c linearized in the fitted parameters, the knee "
              "found for each draw's curve; a draw without a knee counts as failed). "
              + "; ".join(parts) + ". Synthetic where the calibration runs are.")
    return t


def out_of_sample_fails_table(inputs: Inputs) -> Table:
    """validation.json comparisons.after: every out-of-sample comparison (the calibration never
    saw its run) that fails, with its reason; in-sample rows are fit quality and not listed."""
    t = Table("tab-oos-fails", "Validation after calibration: out-of-sample comparisons that "
              "fail, with the reason",
              ["rig", "comparison", "run", "value (allowed)", "verdict", "reason"],
              widths=[8, 22, 20, 12, 7, 31], compact=True)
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
            t.rows.append(cells([text(r.get("calibration_rig")) or DASH,
                                 comparison_label(f"{text(r.get('quantity'))} · "
                                                  f"{text(r.get('scenario'))}"),
                                 short(r.get("run_id"), 60),
                                 f"{fmt(value, '.3g')} ({fmt(r.get('allowed'), '.3g')})",
                                 "fail", short(_trace_reason(r) if group == "traces"
                                               else r.get("reason"), 300)],
                                cls={4: status_cls_verdict("fail")}))
    t.note = (f"{len(t.rows)} of {n_out} out-of-sample comparisons fail "
              f"({_verdict_counts(after.get('counts'))}). Value: normalized RMSE for traces, "
              "model minus experiment otherwise. Experiment values of source=emulated runs are "
              "SYNTHETIC.")
    if not t.rows:
        t.absent = f"no out-of-sample comparison fails ({_verdict_counts(after.get('counts'))})"
    return t


def validation_skipped_table(inputs: Inputs) -> Table:
    """validation.json `skipped`: what the validation could not compare or calibrate (a run
    the model cannot simulate, a rig without the runs a calibration needs), and why."""
    t = Table("tab-val-skipped", "Validation: runs and parts not compared, with reasons",
              ["run", "rig", "origin", "part", "reason"], widths=[24, 9, 12, 12, 43])
    v = inputs.validation
    if isinstance(v, Absent):
        t.absent = v.reason
        return t
    rows = v.get("skipped")
    rows = [r for r in rows if isinstance(r, dict)] if isinstance(rows, list) else []
    for r in sorted(rows, key=lambda r: (natural_key(text(r.get("rig_id"))),
                                         natural_key(text(r.get("run_id"))))):
        rid = text(r.get("run_id"))
        t.rows.append(cells([rid or DASH, text(r.get("rig_id")) or DASH,
                             source_text(text(r.get("source"))) if r.get("source") else DASH,
                             text(r.get("part")).replace("_", " ") or DASH,
                             text(r.get("reason")) or DASH],
                            hrefs={0: f"#{run_anchor(rid)}"} if rid and rid in inputs.meta else None))
    t.note = ("Every run and part the validation compared is in the tables above; these it "
              "could not, each with its reason (validation.json skipped)." if t.rows else
              "The validation compared every run it was given (validation.json skipped is empty).")
    return t
