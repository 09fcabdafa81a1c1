"""The report's tables of the runs, each a function of `Inputs` returning a `Table` of named
`Column`s (cells.Column: header, width, formatter, CSS class; rows added by column name,
never by position): inventory, rejected files, step fits, knee, strokes, stick-slip events
and the air-balance check. The validation's tables are in tables_validation.py and tables_decision.py
(re-exported here). Rows in numeric order (a sweep reads 0, 0.5, 1, ... bar), numbers rounded to their
uncertainty, no code names as headers."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.analysis.airbalance import balance_check, cycle_balance
from pipeline.report.cells import (DASH, PA_PER_BAR, Cell, Column, Table, bar, fmt, fmt_column,
                                   fmt_interval, frame_or, is_num, natural_key, num, run_anchor,
                                   file_anchor, source_cls, source_text, status_cls, text)
from pipeline.report.data import Absent, Inputs, step_table
from pipeline.report.params import ReportParams
from pipeline.report.selection import (knee_rows, meta_float, p_atm, run_index, run_source,
                                       threshold_m_s)
from pipeline.report.tables_decision import (  # noqa: F401 (re-exported: one import for build)
    decision_table, loso_table, whatif_table)
from pipeline.report.tables_validation import (  # noqa: F401 (re-exported)
    STATUS_TEXT, calibration_table, out_of_sample_fails_table, paper_key_text, status_text,
    trends_table, validation_skipped_table, validation_table, _trace_reason)


def spec(fmt_spec: str, scale: float = 1.0):
    """A column formatter: fmt(value, fmt_spec, scale)."""
    return lambda v: fmt(v, fmt_spec, scale)


ORIGIN = dict(fmt=source_text, cls=source_cls)        # a source column: its text and class
STATUS = dict(fmt=status_text, cls=status_cls)

INVENTORY_COLUMNS = [
    Column("index", "#", 3, cls="num"), Column("file", "file", 19), Column("run", "run", 17),
    Column("origin", "origin", 11, **ORIGIN), Column("kind", "kind", 5),
    Column("exhaust", "exhaust", 10), Column("format", "format", 8),
    Column("status", "status", 9, cls=status_cls),
    Column("samples", "samples", 8, spec(".0f"), "num"),
    Column("rate_hz", "rate (Hz)", 5, spec(".0f"), "num"),
    Column("length_s", "length (s)", 6, spec(".1f"), "num"),
    Column("sha256", "sha256, first 8", 9, lambda h: text(h)[:8] or DASH)]


def inventory_table(inputs: Inputs) -> Table:
    t = Table("tab-inventory", "Run inventory: every input file", INVENTORY_COLUMNS,
              compact=True,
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
        t.add({"index": str(i + 1), "file": text(rec.get("file")),
               "run": rid or "(no run id)", "origin": text(rec.get("source")),
               "kind": text(rec.get("experiment")), "exhaust": text(rec.get("exhaust")),
               "format": text(rec.get("format")), "status": text(rec.get("status")),
               "samples": rec.get("n_samples"), "rate_hz": rec.get("sample_rate_hz"),
               "length_s": rec.get("duration_s"), "sha256": rec.get("sha256")},
              hrefs={"run": f"#{anchor}"})
    return t


REJECTED_COLUMNS = [Column("index", "#", 3), Column("file", "file", 30),
                    Column("status", "status", 9, cls=status_cls),
                    Column("kept", "kept", 7, spec(".1%")), Column("reason", "reason", 51)]


def rejected_table(inputs: Inputs) -> Table:
    t = Table("tab-rejected", "Rejected and partly recovered files, with reasons",
              REJECTED_COLUMNS,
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
        t.add({"index": str(i + 1), "file": text(rec.get("file")), "status": st,
               "kept": rec.get("recovered_fraction"), "reason": text(rec.get("reason"))},
              hrefs={"file": f"#{run_anchor(rid) if rid else file_anchor(i)}"})
    if not t.rows:
        t.note = "Every input file was read completely."
    return t


STROKE_COLUMNS = [
    Column("run", "run", 21), Column("stroke", "#", 4), Column("direction", "direction", 8),
    Column("start_s", "start (s)", 6), Column("end_s", "end (s)", 6),
    Column("travel_mm", "travel (mm)", 6), Column("full", "full", 4),
    Column("stall", "stall", 5, cls=lambda stalled: "warn" if stalled else None),
    Column("peak_v", "peak |v| (m/s)", 6), Column("mean_v", "mean |v| (m/s)", 6),
    Column("t90_s", "t90 (s)", 5), Column("p_r_start_bar", "p_r at start (bar)", 7),
    Column("dp_r_bar", "Δp_r (bar)", 6), Column("air_g", "air (g)", 5),
    Column("slip_s", "slip (s)", 5)]


def stroke_rows(inputs: Inputs) -> list[tuple[str, list[Cell]]] | None:
    """(run_id, cells) of every stroke, in the strokes table's order (STROKE_COLUMNS), the run
    cell without its link; None when there is no strokes table. Built once per report, column
    by column (a night holds tens of thousands of strokes), and shared by the appendix table
    and the run sections (strokes_table(rows=...))."""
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
    texts = {"run": rids,
             "stroke": fmt_column(st["stroke"].to_numpy(), ".0f"),
             "direction": [text(v) for v in st["direction"].tolist()],
             "start_s": fmt_column(st["t_start_s"].to_numpy(), ".2f"),
             "end_s": fmt_column(st["t_end_s"].to_numpy(), ".2f"),
             "travel_mm": fmt_column(st["travel_m"].to_numpy(), ".1f", 1e-3),
             "full": [fmt(bool(v)) for v in st["full"].tolist()],
             "stall": [fmt(bool(v)) for v in stalled],
             "peak_v": fmt_column(numeric("peak_v_m_s").abs().to_numpy(), ".3f"),
             "mean_v": fmt_column(numeric("mean_v_m_s").abs().to_numpy(), ".3f"),
             "t90_s": fmt_column(st["t90_s"].to_numpy(), ".2f"),
             "p_r_start_bar": fmt_column(numeric("p_r_start_pa").to_numpy()
                                         - np.asarray(pa0, dtype=float), ".2f", PA_PER_BAR),
             "dp_r_bar": fmt_column(st["p_r_rise_pa"].to_numpy(), ".2f", PA_PER_BAR),
             "air_g": fmt_column(st["m_captured_kg"].to_numpy(), ".2f", 1e-3),
             "slip_s": fmt_column(slip, ".2f")}
    by_name = {c.name: c for c in STROKE_COLUMNS}
    classes = {"stall": [by_name["stall"].cls_of(bool(v)) for v in stalled]}
    none = [None] * len(rids)
    cols = [[Cell(v, None, c) for v, c in zip(texts[col.name], classes.get(col.name, none))]
            for col in STROKE_COLUMNS]
    return [(rid, list(row)) for rid, row in zip(rids, zip(*cols))]


def strokes_table(inputs: Inputs, run_id: str | None = None,
                  rows: list[tuple[str, list[Cell]]] | None = None) -> Table:
    """The per-stroke table: every stroke (run names link to their sections), or those of
    `run_id`; `rows` from stroke_rows(inputs) when the caller has them already."""
    t = Table("tab-strokes" if run_id is None else f"tab-strokes-{run_id}",
              "Per-stroke table", list(STROKE_COLUMNS), compact=True,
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
        i = t.index("run")
        t.rows = [row[:i] + [Cell(row[i].text, f"#{run_anchor(rid)}", row[i].cls)] + row[i + 1:]
                  for rid, row in rows]
    if not t.rows:
        t.note = "No strokes."
    return t


STICK_SLIP_COLUMNS = [
    Column("run", "run", 26), Column("stroke", "stroke", 6, spec(".0f")),
    Column("kind", "kind", 9, lambda k: text(k).replace("_", "-")),
    Column("start_s", "start (s)", 8, spec(".2f")), Column("end_s", "end (s)", 8, spec(".2f")),
    Column("duration_s", "duration (s)", 9, spec(".2f")),
    Column("v_min", "min |v| (m/s)", 9, spec(".3f")),
    Column("position_mm", "position (mm)", 9, spec(".0f", 1e-3)),
    Column("share", "share of stroke", 9, spec(".2f"))]


def stick_slip_table(inputs: Inputs, run_id: str | None = None) -> Table:
    t = Table("tab-stickslip" if run_id is None else f"tab-stickslip-{run_id}",
              "Stick-slip and stall events", STICK_SLIP_COLUMNS,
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
        t.add({"run": rid, "stroke": rec["stroke"], "kind": rec["kind"],
               "start_s": rec["t_start_s"], "end_s": rec["t_end_s"],
               "duration_s": rec["duration_s"], "v_min": rec["v_min_m_s"],
               "position_mm": rec["x_m"], "share": rec["fraction"]},
              hrefs={"run": f"#{run_anchor(rid)}"} if run_id is None else None)
    if not t.rows:
        t.note += " None found."
    return t


STEP_COLUMNS = [
    Column("run", "run", 17), Column("origin", "origin", 12, **ORIGIN),
    Column("p_s_bar", "P_s (bar)", 5, bar), Column("p_r0_bar", "p_r0 (bar)", 5, bar),
    Column("tau_c", "τ_c (s) [interval]", 12), Column("t63_s", "t63 (s)", 5, spec(".2f")),
    Column("r2", "R²", 5, spec(".3f")),
    Column("censored", "censored", 7, lambda c: {"True": "yes", "False": "no"}.get(str(c), DASH)),
    Column("in_knee", "in the knee", 6, lambda v: fmt(bool(v))),
    Column("status", "status", 9, **STATUS),
    Column("flags", "flags", 10, lambda f: text(f).replace(";", ", ").replace("_", " ")),
    Column("reason", "reason", 11, text)]


def steps_table(inputs: Inputs, run_id: str | None = None, steps=None) -> Table:
    """Step fits of the runs that were read (a file rejected at ingest is in the rejected
    table, not here), in numeric order of origin, supply and p_r0. `steps`: data.step_table
    (inputs) when the caller has it (the run sections build one table per step run: the
    view computed once, not once per run)."""
    t = Table("tab-steps" if run_id is None else f"tab-steps-{run_id}",
              "Step-response fits: τ_c with intervals and flags", STEP_COLUMNS, compact=True)
    s = step_table(inputs) if steps is None else steps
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
        href = f"#{run_anchor(rid)}" if rid in inputs.meta and run_id is None else None
        cens = rec.get("censored")
        tau = (f"≥ {fmt(rec.get('tau_c_lower_bound_s'), '.2f')}" if str(cens) == "True" else
               fmt_interval(rec.get("tau_c_s"), rec.get("tau_c_lo_s"), rec.get("tau_c_hi_s")))
        t.add({"run": rid, "origin": text(rec.get("source")),
               "p_s_bar": rec.get("p_s_gauge_pa"), "p_r0_bar": rec.get("p_r0_gauge_pa"),
               "tau_c": tau, "t63_s": rec.get("t63_s"), "r2": rec.get("r2"), "censored": cens,
               "in_knee": rec.get("in_knee"), "status": text(rec["status"]),
               "flags": rec.get("flags"), "reason": rec.get("reason")},
              hrefs={"run": href} if href else None)
    return t


def run_steps_table(full: Table, run_id: str) -> Table:
    """steps_table(inputs, run_id) from the whole table `full` (steps_table(inputs)): its
    rows of `run_id`, the run unlinked, the same note. The run sections need one per step
    run: filtering and formatting steps.csv once per run cost ~0.4 s of the stage's CPU."""
    i = full.index("run")
    rows = [row[:i] + [Cell(row[i].text, None, row[i].cls)] + row[i + 1:]
            for row in full.rows if row[i].text == run_id]
    return Table(f"tab-steps-{run_id}", full.title, full.columns, rows=rows, note=full.note,
                 absent=full.absent, compact=full.compact)


KNEE_COLUMNS = [
    Column("origin", "origin", 12, **ORIGIN),
    Column("rig", "rig", 7, lambda r: text(r) or DASH), Column("p_s_bar", "P_s (bar)", 5, bar),
    Column("status", "status", 6, **STATUS),
    Column("knee_bar", "knee p_r0 (bar) [interval]", 12), Column("c_re", "C_re [interval]", 12),
    Column("c_re_abs", "C_re, absolute pressures [interval]", 12),
    Column("c_r", "critical ratio C_r", 7, spec(".3f")),
    Column("runs_used", "runs used / levels", 7), Column("cross", "C_re hinge / Kneedle", 9),
    Column("reason", "reason", 11, text)]


def knee_table(inputs: Inputs) -> Table:
    t = Table("tab-knee", "Knee of τ_c(p_r0) and C_re per rig and supply pressure",
              KNEE_COLUMNS,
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
        t.add({"origin": text(rec.get("source")), "rig": rec.get("rig_id"),
               "p_s_bar": rec["p_s_gauge_pa"], "status": text(rec["status"]),
               "knee_bar": fmt_interval(rec.get("knee_gauge_pa"), rec.get("knee_lo_gauge_pa"),
                                        rec.get("knee_hi_gauge_pa"), scale=PA_PER_BAR),
               "c_re": fmt_interval(rec.get("c_re"), rec.get("c_re_lo"), rec.get("c_re_hi")),
               "c_re_abs": fmt_interval(rec.get("c_re_abs"), rec.get("c_re_abs_lo"),
                                        rec.get("c_re_abs_hi")),
               "c_r": rec.get("c_r"),
               "runs_used": f"{fmt(rec.get('n_used'), '.0f')} / {fmt(rec.get('n_levels'), '.0f')}",
               "cross": f"{fmt(rec.get('c_re_hinge'), '.3f')} / {fmt(rec.get('c_re_kneedle'), '.3f')}",
               "reason": rec.get("reason")})
    return t


AIR_COLUMNS = [
    Column("run", "run", 30), Column("origin", "origin", 12, **ORIGIN),
    Column("cycle", "cycle", 6), Column("strokes", "strokes", 8),
    Column("captured_g", "captured (g)", 10, spec(".2f", 1e-3)),
    Column("supplied_g", "supplied, estimate (g)", 12, spec(".2f", 1e-3)),
    Column("ratio", "captured / supplied", 10, spec(".2f")),
    Column("p_r_end_bar", "p_r at end (bar)", 10, spec(".2f", PA_PER_BAR))]


def air_balance(inputs: Inputs, params: ReportParams) -> tuple[Table, list[dict]]:
    """The air balance per cycle of the capture runs as a check (pipeline.analysis.airbalance):
    captured against the estimated supplied air, and per run whether the mean ratio lies
    within 1 ± report.air_balance_tolerance_rel."""
    tol = params.air_balance_tolerance_rel
    t = Table("tab-air", "Air balance check: captured against estimated supplied air, per cycle",
              AIR_COLUMNS,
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
            t.add({"run": rid, "origin": src, "cycle": str(c.cycle),
                   "strokes": ", ".join(str(s) for s in c.strokes),
                   "captured_g": c.captured_kg, "supplied_g": c.supplied_kg, "ratio": c.ratio,
                   "p_r_end_bar": c.p_r_end_pa - pa0},
                  hrefs={"run": f"#{run_anchor(rid)}"},
                  cls={"ratio": "warn" if c.stalled else None})
        chk = balance_check(cyc, tol)
        chk.update(run_id=rid, source=src)
        checks.append(chk)
    if not t.rows:
        t.absent = "no cyclic reservoir run with strokes"
    return t, checks
