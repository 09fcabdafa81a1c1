"""Page 1 of the report: the findings table (per rig and supply pressure, each of our numbers
beside the paper's with a verdict), the abstract, the counts and the validation state.

Verdict rule (`verdict`): analysis.agreement.agrees_with_paper, the one rule the paper table
judges by: a number with an interval agrees when the interval meets the paper's value (or
range) widened by the allowed difference of its quoted digits (validate.paper.tolerances); a
number without one agrees when it lies in that; otherwise it "differs by" the signed distance
to the paper's nearest value (and in per cent of it).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.report.cells import (DASH, PA_PER_BAR, SYNTHETIC_SOURCES, fmt, fmt_interval,
                                   frame_or, is_num, natural_key, num, rig_text, say_rig,
                                   source_text, text)
from pipeline.report.data import Absent, Inputs, paper_rows, step_table
from pipeline.analysis.agreement import agrees_with_paper
from pipeline.schema import strokes_before_stall
from pipeline.report.selection import (check_passed, knee_rows, pair, ref, rigs, run_source,
                                    validation_checks)


@dataclass
class Finding:
    quantity: str
    where: str          # rig, supply pressure or run kind
    origin: str         # column label: "simulation" / "emu-01 emulated (SYNTHETIC)" / "rig-07 measured"
    value: str
    paper: str
    verdict: str
    cls: str | None = None      # agree / differ / warn (no result)
    synthetic: bool = False
    source: str = ""            # the data's source (schema.SOURCE_KIND) and rig
    rig: str = ""
    extra: str = ""             # shown after the value in the merged C_re row (C_re(s))


def verdict(value: float, paper_lo: float, paper_hi: float | None = None, *,
            lo: float | None = None, hi: float | None = None, allowed: float | None = None,
            spec: str = ".2f", unit: str = "") -> tuple[str, str]:
    """(text, css class) of our value against the paper's value or range [paper_lo, paper_hi].

    Agreement is analysis.agreement.agrees_with_paper, the rule the paper table judges by (our
    interval [lo, hi] when there is one, the paper's value widened by `allowed`, the tolerance
    of its quoted digits); this only words it."""
    paper_hi = paper_lo if paper_hi is None else paper_hi
    allowed = allowed if is_num(allowed) else 0.0
    interval = (lo, hi) if is_num(lo) and is_num(hi) else None
    ok = agrees_with_paper(value, paper_lo, paper_hi, interval=interval, allowed_lo=allowed)
    if ok is None or not is_num(value):
        return "no verdict", "warn"
    if agrees_with_paper(value, paper_lo, paper_hi, interval=interval):
        return "agrees", "agree"
    if ok:
        return f"agrees (±{fmt(allowed, '.3g')})", "agree"
    nearest = min(max(value, paper_lo), paper_hi)
    d = value - nearest
    shown = format(d, "+" + spec)
    if float(shown) == 0:               # closer than the digits shown: one more significant one
        shown = format(d, "+.2g")
    pct = 100 * d / nearest if nearest else math.nan
    rel = f" ({pct:+.0f}%)" if abs(pct) >= 1 else (f" ({pct:+.1g}%)" if is_num(pct) else "")
    return f"differs: {shown}{unit}{rel}", "differ"


@dataclass
class FindingRow:
    quantity: str
    condition: str
    paper: str
    cells: list            # per origin column: Finding or None


def pivot(findings: list[Finding], order: list[str] | None = None) -> tuple[list[str], list[FindingRow]]:
    """The findings as a table with one column per data origin (simulation first, then the
    rigs in `order`, else in order of appearance): rows are (quantity, condition) in order of
    appearance; the paper column joins the paper's values when they differ between origins
    ("0.34 (sim. 0.40)")."""
    origins: list[str] = []
    for f in findings:
        if f.origin not in origins and f.origin != DASH:
            origins.append(f.origin)
    rank = {o: i for i, o in enumerate(order or [])}
    origins.sort(key=lambda o: (o != "simulation", rank.get(o, len(rank)), natural_key(o)))
    origins = origins or [DASH]
    rows: dict[tuple[str, str], FindingRow] = {}
    for f in findings:
        key = (f.quantity, f.where)
        if key not in rows:
            rows[key] = FindingRow(f.quantity, f.where, "", [None] * len(origins))
        # a finding of no origin ("not available") goes in the first column
        rows[key].cells[origins.index(f.origin) if f.origin in origins else 0] = f
    for r in rows.values():
        papers = [(origins[i], c.paper) for i, c in enumerate(r.cells) if c is not None]
        main = [p for o, p in papers if o != "simulation"] or [p for _, p in papers]
        r.paper = main[0] if main else DASH
        sim = [p for o, p in papers if o == "simulation"]
        if sim and sim[0] != r.paper:
            r.paper += f" (sim. {sim[0]})"
    return origins, list(rows.values())


def strokes_to_stall(strokes: pd.DataFrame, run_id: str) -> tuple[int, bool]:
    """(full strokes before the stall, stalled at all) of one run: schema's one rule."""
    return strokes_before_stall(strokes[strokes["run_id"] == run_id])


def _rig(inputs: Inputs, run_id: str) -> str:
    return str(inputs.meta.get(run_id, {}).get("rig_id", "") or "")


def origin_of(inputs: Inputs, run_id: str) -> str:
    """Column label of a run's origin: "simulation", or "<rig> <source text>"."""
    return rig_text(run_source(inputs, run_id), _rig(inputs, run_id))


def _finding(quantity, where, source, rig, value, paper, v, cls) -> Finding:
    return Finding(quantity, where, rig_text(source, rig), value, paper, v, cls,
                   source in SYNTHETIC_SOURCES, source, rig)


def _where(ps_pa: float) -> str:
    return f"P_s {fmt(ps_pa, '.3g', PA_PER_BAR)} bar"


Q_CRE = "C_re (knee of τ_c(p_r0) / P_s)"
Q_CRE_PRED = "C_re predicted by the rig's calibrated model"
Q_STOP = "stop capture at p_r (bar)"
Q_CRE_STOP = "C_re; stop capture at p_r (bar)"
Q_STROKES = "full strokes before the stall"
Q_EVENTS = "stick-slip events (|v| < threshold)"
Q_PEAK = "peak speed, extend / retract (m/s)"


def paper_allowed(inputs: Inputs, key: str) -> float:
    """The allowed difference validation.json's paper table judges claim `key` with (its
    per-supply rows `key.ps<p>bar` share one tolerance); NaN when the table has no such row."""
    for k, r in paper_rows(inputs).items():
        if k == key or k.startswith(key + ".ps"):
            return num(r.get("allowed"))
    return math.nan


def knee_findings(inputs: Inputs, reference: dict) -> list[Finding]:
    """C_re and the knee per rig and supply (knee.csv)."""
    out = []
    k = knee_rows(inputs)
    c_re_paper = num(ref(reference, "experiment", "step", "c_re"))
    c_re_allowed = paper_allowed(inputs, "experiment.step.c_re")
    if k is None:
        return [Finding("C_re and knee", DASH, DASH, "not available", DASH, inputs.knee.reason,
                        "warn")]
    k = k.assign(_sim=(k["source"] != "sim").astype(int),
                 _rig=[natural_key(text(r)) for r in k.get("rig_id", [""] * len(k))])
    k = k.sort_values(["_sim", "_rig", "p_s_gauge_pa"], kind="stable")
    for rec in k.to_dict("records"):
        src, rig = text(rec.get("source")), text(rec.get("rig_id"))
        ps = num(rec["p_s_gauge_pa"])
        if rec["status"] != "ok":
            out.append(_finding(Q_CRE, _where(ps), src, rig, f"no knee ({text(rec['status'])})",
                                fmt(c_re_paper, ".2f"), text(rec.get("reason")) or "no verdict",
                                "warn"))
            continue
        c, clo, chi = num(rec["c_re"]), num(rec.get("c_re_lo")), num(rec.get("c_re_hi"))
        v, cls = verdict(c, c_re_paper, lo=clo, hi=chi, allowed=c_re_allowed)
        f = _finding(Q_CRE, _where(ps), src, rig, fmt_interval(c, clo, chi),
                     f"≈ {fmt(c_re_paper, '.2f')}", v, cls)
        f.extra = slowdown_text(inputs, src, rig, ps)
        out.append(f)
    # a rig without a step sweep: the C_re its calibrated model predicts (validation.json)
    with_knee = {text(r) for r in k.get("rig_id", [])}
    src_of = {r: s_ for s_, r in rigs(inputs)}
    for rec in decision_rows(inputs):
        rig, pred = text(rec.get("rig_id")), rec.get("c_re_predicted")
        if rig in with_knee or not isinstance(pred, dict):
            continue
        if pred.get("withheld"):  # a prediction the calibration cannot carry: shown, not hidden
            out.append(_finding(Q_CRE_PRED, _where(num(pred.get("p_s_gauge_pa"))),
                                src_of.get(rig, ""), rig, "withheld",
                                f"≈ {fmt(c_re_paper, '.2f')}",
                                text(pred.get("withheld_reason")) or "no verdict", "warn"))
            continue
        if not is_num(num(pred.get("c_re"))):
            continue
        c, clo, chi = num(pred["c_re"]), num(pred.get("c_re_lo")), num(pred.get("c_re_hi"))
        v, cls = verdict(c, c_re_paper, lo=clo, hi=chi, allowed=c_re_allowed)
        out.append(_finding(Q_CRE_PRED, _where(num(pred.get("p_s_gauge_pa"))), src_of.get(rig, ""),
                            rig, fmt_interval(c, clo, chi), f"≈ {fmt(c_re_paper, '.2f')}", v, cls))
    return out


def slowdown_text(inputs: Inputs, source: str, rig: str, ps_pa: float) -> str:
    """" · C_re(s) at s = 2/10/20 %: a / b / c" from knee_slowdown.csv (the rows other than
    the primary one, which is C_re itself); "" when fit wrote none."""
    ks = frame_or(inputs.knee_slowdown)
    if ks is None:
        return ""
    m = (ks["source"].fillna("") == source) & np.isclose(pd.to_numeric(ks["p_s_gauge_pa"],
                                                                       errors="coerce"), ps_pa)
    if source != "sim" and "rig_id" in ks.columns:
        m &= ks["rig_id"].fillna("").astype(str) == rig
    if "primary" in ks.columns:
        m &= ~ks["primary"].astype(str).str.lower().isin(("true", "1"))
    g = ks[m].sort_values("slowdown")
    if g.empty:
        return ""
    vals = [fmt(num(c), ".2f") if st == "ok" else DASH
            for c, st in zip(g["c_re"], g["status"].fillna(""))]
    pct = "/".join(f"{100 * num(x):g}" for x in g["slowdown"])
    return f" · C_re at {pct} %: {'/'.join(vals)}"


def decision_rows(inputs: Inputs) -> list[dict]:
    """validation.json `decision`: where to stop capturing, per rig and supply ([] if absent)."""
    v = inputs.validation
    d = v.get("decision") if isinstance(v, dict) else None
    return [r for r in d if isinstance(r, dict)] if isinstance(d, list) else []


def stop_value_text(rec: dict) -> str:
    """The stop pressure as every place of the report shows it: "1.927 [1.921, 1.932] (0.48 P_s)"."""
    txt = fmt_interval(num(rec.get("stop_gauge_pa")), num(rec.get("stop_lo_gauge_pa")),
                       num(rec.get("stop_hi_gauge_pa")), scale=PA_PER_BAR)
    r = num(rec.get("stop_over_supply"))
    return txt + (f" ({fmt(r, '.2f')} P_s)" if is_num(r) else "")


def stop_findings(inputs: Inputs, reference: dict) -> list[Finding]:
    """Where to stop capturing, per rig and supply: validation.json `decision` (the knee of a
    step sweep, or the speed drop of a capture run for a rig without one); for the
    simulation its knee (knee.csv)."""
    flat = num(ref(reference, "experiment", "step", "tau_c_flat_until_ratio"))
    src_of = {rig: src for src, rig in rigs(inputs)}
    out = []
    k = knee_rows(inputs)
    if k is not None:
        for rec in k[(k["source"] == "sim") & (k["status"] == "ok")].sort_values(
                "p_s_gauge_pa").to_dict("records"):
            ps = num(rec["p_s_gauge_pa"])
            kb = num(rec["knee_gauge_pa"]) / PA_PER_BAR
            pk = flat * ps / PA_PER_BAR if is_num(flat) else math.nan
            v, cls = verdict(kb, pk, spec=".2f", unit=" bar")
            out.append(_finding(Q_STOP, _where(ps), "sim", "", f"{fmt(kb, '.2f')} "
                                f"({fmt(num(rec['c_re']), '.2f')} P_s)",
                                f"{fmt(pk, '.2f')} ({fmt(flat, '.2f')} P_s)", v, cls))
    for rec in sorted(decision_rows(inputs), key=lambda r: (natural_key(text(r.get("rig_id"))),
                                                            num(r.get("p_s_gauge_pa")))):
        rig, ps = text(rec.get("rig_id")), num(rec.get("p_s_gauge_pa"))
        b, lo, hi = (num(rec.get(x)) / PA_PER_BAR for x in
                     ("stop_gauge_pa", "stop_lo_gauge_pa", "stop_hi_gauge_pa"))
        pk = flat * ps / PA_PER_BAR if is_num(flat) else math.nan
        v, cls = verdict(b, pk, lo=lo, hi=hi, spec=".2f", unit=" bar")
        out.append(_finding(Q_STOP, _where(ps), src_of.get(rig, ""), rig, stop_value_text(rec),
                            f"{fmt(pk, '.2f')} ({fmt(flat, '.2f')} P_s)", v, cls))
    return out


def _kin_row(inputs: Inputs, run_id: str) -> dict:
    kr = frame_or(inputs.kin_runs)
    if kr is None:
        return {}
    row = kr[kr["run_id"] == run_id]
    return row.iloc[0].to_dict() if len(row) else {}


def stroke_findings(inputs: Inputs, reference: dict) -> list[Finding]:
    """Per rig: peak speeds of the vented and the capture run (kinematics runs.csv, the
    numbers the validation judges too), full strokes before the stall and the stick-slip
    events of the capture run."""
    st = frame_or(inputs.strokes)
    if st is None:
        return [Finding("peak speed, strokes before slowdown", DASH, DASH, "not available", DASH,
                        inputs.strokes.reason, "warn")]
    out = []
    rows = paper_rows(inputs)
    allowed_v = num((rows.get("experiment.atmosphere.peak_speed_m_s.one_direction") or {}).get("allowed"))
    pe = ref(reference, "experiment", "atmosphere", "peak_speed_m_s") or {}
    for exhaust in ("atmosphere", "reservoir"):
        for rid in pair(inputs, "cyclic", exhaust):
            src, rig = run_source(inputs, rid), _rig(inputs, rid)
            kin = _kin_row(inputs, rid)
            vals, papers, verdicts = [], [], []
            for d, paper_v in (("extend", pe.get("one_direction")),
                               ("retract", pe.get("other_direction"))):
                if src == "sim":
                    paper_v = ref(reference, "simulation", "reservoir", "peak_speed_m_s")
                papers.append(fmt(num(paper_v), ".2f"))
                m = num(kin.get(f"peak_v_{d}_m_s"))
                if not is_num(m):
                    vals.append(DASH)
                    continue
                vals.append(fmt(abs(m), ".2f"))
                verdicts.append((d, *verdict(abs(m), num(paper_v), allowed=allowed_v, spec=".2f")))
            if not verdicts:
                continue
            bad = [(d, v) for d, v, c in verdicts if c != "agree"]
            if bad:
                vtext, cls = "; ".join(f"{d} {v}" for d, v in bad), "differ"
            else:
                vtext, cls = verdicts[0][1], "agree"
            out.append(_finding(Q_PEAK, "cyclic, vented" if exhaust == "atmosphere" else
                                "cyclic, capture", src, rig, " / ".join(vals),
                                " / ".join(dict.fromkeys(papers)), vtext, cls))
    for rid in pair(inputs, "cyclic", "reservoir"):
        src, rig = run_source(inputs, rid), _rig(inputs, rid)
        n, stalled = strokes_to_stall(st, rid)
        side = "simulation" if src == "sim" else "experiment"
        if src == "sim":
            p = num(ref(reference, "simulation", "reservoir", "strokes_before_stop"))
            plo, phi = p, p
        else:
            rng = ref(reference, "experiment", "reservoir", "strokes_before_stop") or [math.nan]
            plo, phi = num(min(rng)), num(max(rng))
        v, cls = verdict(float(n), plo, phi, spec=".0f", unit=" strokes",
                         allowed=paper_allowed(inputs, f"{side}.reservoir.strokes_before_stop"))
        out.append(_finding(Q_STROKES, "cyclic, capture", src, rig,
                            str(n) if stalled else f"{n} (no stall)",
                            f"{fmt(plo, '.0f')}–{fmt(phi, '.0f')}" if plo != phi else fmt(plo, ".0f"),
                            v, cls))
        ev = frame_or(inputs.stick_slip)
        if ev is not None and src != "sim":
            n_ev = int(((ev["run_id"] == rid) & (ev["kind"] == "stick-slip")).sum())
            out.append(_finding(Q_EVENTS, "cyclic, capture", src, rig, str(n_ev),
                                "observed (Fig. 12)",
                                "agrees (observed)" if n_ev else "differs: none found",
                                "agree" if n_ev else "differ"))
    return out


VALIDATION_FINDINGS = (
    ("experiment.reservoir.speed_independent_until_ratio",
     "speed constant up to p_r/P_s", ".2f", ""),
    ("experiment.reservoir.tank_rise_per_stroke_bar", "reservoir rise per stroke (bar)",
     ".2f", " bar"),
)


def paper_rig(inputs: Inputs) -> tuple[str, str] | None:
    """(source, rig_id) of the rig whose experiment claims validation.json's paper table
    judges (paper.rig_id), None when it names none."""
    v = inputs.validation
    rig = text((v.get("paper") or {}).get("rig_id")) if isinstance(v, dict) else ""
    for src, r in rigs(inputs):
        if r == rig:
            return src, r
    return None


def validation_findings(inputs: Inputs) -> list[Finding]:
    """Findings the validation stage computes (validation.json paper table), for the
    simulation and the rig the paper table judges."""
    rows = paper_rows(inputs)
    out = []
    prig = paper_rig(inputs)
    for key, label, spec, unit in VALIDATION_FINDINGS:
        r = rows.get(key)
        if r is None:
            out.append(Finding(label, DASH, DASH, "not available",
                               DASH, "not in validation.json (run the validate stage)", "warn"))
            continue
        paper = num(r.get("paper"))
        allowed = num(r.get("allowed"))
        for who, origin in (("simulation", ("sim", "")), ("experiment", prig)):
            val = num(r.get(who))
            if not is_num(val) or origin is None:
                continue
            # a bracket the paper table judges (the speed limit lies between the strokes on
            # either side, issue 25): judged and shown as that bracket, as the table does
            iv = r.get(f"interval_{who}")
            lo, hi = (num(iv[0]), num(iv[1])) if isinstance(iv, list) and len(iv) == 2 \
                else (math.nan, math.nan)
            v, cls = verdict(val, paper, lo=lo, hi=hi, allowed=allowed, spec=spec, unit=unit)
            shown = (f"{fmt(lo, spec)} to {fmt(hi, spec)} (strokes either side)"
                     if is_num(lo) and is_num(hi) and lo != hi else fmt(val, spec))
            out.append(_finding(label, "cyclic, capture", origin[0], origin[1], shown,
                                fmt(paper, spec), v, cls))
    return out


def abstract(findings: list[Finding], inputs: Inputs) -> str:
    """One sentence per rig (and the simulation) from the findings: no number that is not in
    Table 1."""
    parts = []
    by_origin: dict[str, list[Finding]] = {}
    for f in findings:
        if f.origin != DASH:
            by_origin.setdefault(f.origin, []).append(f)
    for origin, fs in by_origin.items():
        src, rig = fs[0].source, fs[0].rig
        said = []
        cre = [f for f in fs if f.quantity == Q_CRE and f.cls in ("agree", "differ")]
        if cre:
            vals = ", ".join(f.value.split(" [")[0] for f in cre)
            conds = ", ".join(f.where.replace("P_s ", "").replace(" bar", "") for f in cre)
            n_ag = sum(f.cls == "agree" for f in cre)
            said.append(f"C_re = {vals} at P_s = {conds} bar (paper ≈ "
                        f"{cre[0].paper.split(';')[0].strip('≈ ')}; agrees at {n_ag} of {len(cre)})")
        for f in fs:
            if f.quantity == Q_CRE_PRED and f.value == "withheld":
                said.append(f"the C_re its calibrated model predicts at {f.where} is withheld "
                            "(the calibration does not fit the run: Table 1)")
            elif f.quantity == Q_CRE_PRED:
                said.append(f"C_re predicted by its calibrated model {f.value} at {f.where}")
        stop = [f for f in fs if f.quantity == Q_STOP and not cre]
        for f in stop:
            said.append(f"stop capture at p_r = {f.value.replace(' (', ' bar (', 1)} at "
                        f"{f.where} (paper {f.paper.split(' ')[0]} bar)")
        for f in fs:
            if f.quantity == Q_STROKES:
                said.append(f"{f.value} full strokes before the stall (paper {f.paper})")
            elif f.quantity == Q_EVENTS:
                said.append(f"{f.value} stick-slip event{'s' if f.value != '1' else ''}")
        if said:
            parts.append(f"{say_rig(src, rig)[0].upper()}{say_rig(src, rig)[1:]}: "
                         + "; ".join(said) + ".")
    return " ".join(parts)


def validation_summary(inputs: Inputs) -> dict:
    """state PASS / FAIL / not available, with the counts behind it."""
    v = inputs.validation
    if isinstance(v, Absent):
        return {"state": "not available", "reason": v.reason, "cls": "warn", "groups": [],
                "failing": []}
    groups = []
    comp = v.get("comparisons")
    failing = []
    if isinstance(comp, dict) and isinstance(comp.get("after"), dict):
        c = comp["after"].get("counts") or {}
        groups.append(("experiment against the model " + variant_text(v.get("model_variant_after")),
                           c))
        failing = failing_comparisons(comp["after"])
    paper = v.get("paper")
    if isinstance(paper, dict) and isinstance(paper.get("counts_after"), dict):
        for who, c in sorted(paper["counts_after"].items()):
            groups.append((f"paper against the {who}", c))
    if not groups:
        checks = validation_checks(v)
        verdicts = [check_passed(c) for c in checks]
        groups.append(("checks", {"pass": verdicts.count(True), "fail": verdicts.count(False),
                                  "n/a": verdicts.count(None)}))
    n_fail = sum(int(c.get("fail", 0) or 0) for _, c in groups)
    n_pass = sum(int(c.get("pass", 0) or 0) for _, c in groups)
    state = "PASS" if n_fail == 0 and n_pass > 0 else "FAIL"
    reason = "; ".join(f"{name}: {c.get('pass', 0)} pass, {c.get('fail', 0)} fail, "
                       f"{c.get('n/a', 0)} n/a" for name, c in groups)
    prig = paper_rig(inputs)
    if prig is not None:
        reason += f" (experiment: {say_rig(*prig)})"
    return {"state": state, "reason": reason, "cls": "ok" if state == "PASS" else "bad",
            "groups": groups, "failing": failing}


def failing_comparisons(after: dict) -> list[str]:
    """The out-of-sample comparisons that fail (the ones the count holds), as "run: quantity"."""
    out: dict[str, list[str]] = {}
    for group in ("traces", "scalars", "tau_c", "knee"):
        for r in after.get(group) or []:
            if isinstance(r, dict) and r.get("verdict") == "fail" and not r.get("in_sample"):
                who = text(r.get("run_id")) or text(r.get("scenario")) or group
                out.setdefault(who, []).append(QUANTITY_TEXT.get(text(r.get("quantity")),
                                                                 text(r.get("quantity"))))
    return [f"{run}: {', '.join(q)}" for run, q in out.items()]


QUANTITY_TEXT = {"x_m": "position", "v_m_s": "velocity", "p_r_pa": "reservoir pressure",
                 "p_a_pa": "chamber A pressure", "p_b_pa": "chamber B pressure",
                 "tau_c_s": "τ_c", "c_re": "C_re"}


def counts(inputs: Inputs) -> dict:
    inv = frame_or(inputs.inventory)
    c = {}
    if inv is not None:
        c = {"files": len(inv), "ok": int((inv["status"] == "ok").sum()),
             "recovered": int((inv["status"] == "recovered").sum()),
             "rejected": int((inv["status"] == "rejected").sum())}
        by_source = inv[inv["status"] != "rejected"]["source"].fillna("").value_counts()
        c["by_source"] = [(source_text(s), int(n)) for s, n in sorted(by_source.items())]
        c["synthetic"] = int(inv["source"].isin(SYNTHETIC_SOURCES).sum())
    kr = frame_or(inputs.kin_runs)
    if kr is not None:
        c["kinematics_ok"] = int((kr["status"] == "ok").sum())
    s = step_table(inputs)
    if not isinstance(s, Absent):
        # the same rule as the steps table, Figure 1 and the knee (data.step_table `in_knee`)
        c["steps_in_knee"] = int(s["in_knee"].sum())
        c["steps_censored"] = int(((s["censored"] == True) & s["in_knee"]).sum())  # noqa: E712
        c["steps"] = len(s)
    return c


def merge_cre_stop(findings: list[Finding]) -> list[Finding]:
    """One row per rig and supply for C_re and the stop pressure (for a rig with a step sweep
    the stop is C_re * P_s; a rig without one has a predicted C_re and a measured stop): the
    value "C_re; stop", the verdict of each (one when they agree on the verdict class)."""
    cre = {(f.origin, f.where): f for f in findings if f.quantity in (Q_CRE, Q_CRE_PRED)}
    stop = {(f.origin, f.where): f for f in findings if f.quantity == Q_STOP}
    out, done = [], set()
    for f in findings:
        if f.quantity not in (Q_CRE, Q_CRE_PRED, Q_STOP) or f.origin == DASH:
            out.append(f)
            continue
        key = (f.origin, f.where)
        if key in done:
            continue
        done.add(key)
        c, p = cre.get(key), stop.get(key)
        parts = [x for x in (c, p) if x is not None]
        value = f"{c.value if c else 'no step sweep'}; {p.value if p else DASH}"
        if c is not None and c.quantity == Q_CRE_PRED:
            value = f"{c.value} (predicted); {p.value if p else DASH}"
        elif c is not None and p is not None:       # stop = C_re * P_s: its ratio said once
            value = f"{c.value}; {p.value.split(' (')[0]}"
        if c is not None and c.extra:
            value += c.extra
        paper = "; ".join(x.paper.split(" (")[0] for x in parts) if len(parts) == 2 else \
            (f"{c.paper}; –" if c else f"–; {p.paper.split(' (')[0]}")
        if len(parts) == 2 and (c.cls == p.cls or c.quantity == Q_CRE):
            verdict_text, cls = c.verdict, c.cls     # the stop's verdict is C_re's then
        else:
            verdict_text = "; ".join(f"{'C_re' if x is c else 'stop'} {x.verdict}" for x in parts)
            cls = "differ" if any(x.cls == "differ" for x in parts) else parts[0].cls
        out.append(Finding(Q_CRE_STOP, f.where, f.origin, value, paper, verdict_text, cls,
                           f.synthetic, f.source, f.rig))
    return out


PAGE1_RIGS = 3     # page 1 holds the findings of up to this many rigs; the others: appendix


def paper_summary(inputs: Inputs) -> dict | None:
    """validation.json `paper_summary` (the one count of the paper table's claims), or None."""
    v = inputs.validation
    ps = v.get("paper_summary") if isinstance(v, dict) else None
    if not isinstance(ps, dict) or not is_num(ps.get("claims")):
        return None
    def n(d, k):
        return int(d.get(k, 0) or 0) if isinstance(d, dict) else 0
    nc = ps.get("not_counted") or {}
    return {"claims": n(ps, "claims"), "pass": n(ps, "pass"), "fail": n(ps, "fail"),
            "na": n(ps, "n/a"),
            "sim": (n(ps.get("simulation_claims"), "pass"), n(ps.get("simulation_claims"), "fail")),
            "exp": (n(ps.get("experiment_claims"), "pass"), n(ps.get("experiment_claims"), "fail")),
            "not_counted": ", ".join(f"{int(c)} {k}{'s' if int(c) != 1 else ''}"
                                     for k, c in sorted(nc.items()) if is_num(c))}


def summary(inputs: Inputs, reference: dict, air_checks: list[dict]) -> dict:
    """Findings, abstract, counts, validation state and the air-balance check. Page 1
    (finding_origins / finding_rows) holds the simulation and the first PAGE1_RIGS rigs;
    the others are in more_origins / more_rows (an appendix table), named in more_rigs."""
    rows = knee_findings(inputs, reference) + stop_findings(inputs, reference) + \
        validation_findings(inputs) + stroke_findings(inputs, reference)
    order = [rig_text(s, r) for s, r in rigs(inputs)]
    first = [f for f in rows if f.origin not in order[PAGE1_RIGS:]]
    rest = [f for f in rows if f.origin in order[PAGE1_RIGS:]]
    origins, table = pivot(merge_cre_stop(first), order)
    more_origins, more_rows = pivot(merge_cre_stop(rest), order) if rest else ([], [])
    return {"findings": rows, "finding_origins": origins, "finding_rows": table,
            "more_origins": more_origins, "more_rows": more_rows,
            "more_rigs": [o.split(" ")[0] for o in order[PAGE1_RIGS:]],
            "abstract": abstract(first, inputs), "counts": counts(inputs),
            "paper_summary": paper_summary(inputs),
            "validation": validation_summary(inputs), "air_checks": air_checks}


def variant_text(variant) -> str:
    """validation.json's model variant in words: 'calibrated(paper-figures)' -> 'calibrated,
    starting from the parameter set paper-figures'."""
    m = re.fullmatch(r"\s*calibrated\((.+)\)\s*", text(variant))
    return f"calibrated, starting from the parameter set {m.group(1)}" if m else text(variant)
