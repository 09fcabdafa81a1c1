"""Page 1 of the report: the findings table (per rig and supply pressure, each of our numbers
beside the paper's with a verdict), the abstract, the counts and the validation state.

Verdict rule (`verdict`): a number with an interval agrees when the interval meets the
paper's value (or range); a number without one agrees when it lies within the validation's
allowed difference of it; otherwise it "differs by" the signed distance to the paper's
nearest value (and in per cent of it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.report.cells import (DASH, PA_PER_BAR, SYNTHETIC_SOURCES, fmt, fmt_interval,
                                   frame_or, is_num, num, source_text, text)
from pipeline.report.data import Absent, Inputs, paper_rows
from pipeline.report.selection import (check_passed, knee_rows, pair, ref, run_source,
                                    validation_checks)


@dataclass
class Finding:
    quantity: str
    where: str          # rig, supply pressure or run kind
    origin: str         # simulation / emulated (SYNTHETIC) / rig name
    value: str
    paper: str
    verdict: str
    cls: str | None = None      # agree / differ / warn (no result)
    synthetic: bool = False


def verdict(value: float, paper_lo: float, paper_hi: float | None = None, *,
            lo: float | None = None, hi: float | None = None, allowed: float | None = None,
            spec: str = ".2f", unit: str = "") -> tuple[str, str]:
    """(text, css class) of our value against the paper's value or range [paper_lo, paper_hi]."""
    paper_hi = paper_lo if paper_hi is None else paper_hi
    if not (is_num(value) and is_num(paper_lo)):
        return "no verdict", "warn"
    if is_num(lo) and is_num(hi) and lo <= paper_hi and hi >= paper_lo:
        return "agrees", "agree"
    nearest = min(max(value, paper_lo), paper_hi)
    d = value - nearest
    if d == 0:
        return "agrees", "agree"
    if is_num(allowed) and abs(d) <= allowed:
        return f"agrees (±{fmt(allowed, '.3g')})", "agree"
    if float(format(d, spec)) == 0:
        return "agrees (to the digits shown)", "agree"
    rel = f" ({d / nearest:+.0%})" if nearest else ""
    return f"differs: {format(d, '+' + spec)}{unit}{rel}", "differ"


@dataclass
class FindingRow:
    quantity: str
    condition: str
    paper: str
    cells: list            # per origin column: Finding or None


def pivot(findings: list[Finding]) -> tuple[list[str], list[FindingRow]]:
    """The findings as a table with one column per data origin (simulation first): rows are
    (quantity, condition) in order of appearance; the paper column joins the paper's values
    when they differ between origins ("0.34 (simulation: 0.40)")."""
    origins: list[str] = []
    for f in findings:
        if f.origin not in origins and f.origin != DASH:
            origins.append(f.origin)
    origins.sort(key=lambda o: (o != "simulation", o))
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


def peak_speed_stats(strokes: pd.DataFrame, run_id: str) -> dict[str, tuple[float, float, float, int]]:
    """direction -> (median, min, max, n) of |peak v| over the run's full, unstalled strokes."""
    sub = strokes[(strokes["run_id"] == run_id) & strokes["full"].astype(bool) &
                  ~strokes["stalled"].astype(bool)]
    out = {}
    for d in ("extend", "retract"):
        v = sub.loc[sub["direction"] == d, "peak_v_m_s"].abs().dropna().to_numpy()
        if v.size:
            out[d] = (float(np.median(v)), float(v.min()), float(v.max()), int(v.size))
    return out


def strokes_to_stall(strokes: pd.DataFrame, run_id: str) -> tuple[int, bool]:
    """(full strokes before the first stalled one, stalled at all) of one run."""
    sub = strokes[strokes["run_id"] == run_id].sort_values("stroke")
    n = 0
    for full, stalled in zip(sub["full"].astype(bool), sub["stalled"].astype(bool)):
        if stalled:
            return n, True
        n += int(full)
    return n, False


def _rig(inputs: Inputs, run_id: str) -> str:
    return str(inputs.meta.get(run_id, {}).get("rig_id", "") or DASH)


def origin_of(inputs: Inputs, run_id: str) -> str:
    """Column label of a run's origin: "simulation", or "<rig> <source text>"."""
    src = run_source(inputs, run_id)
    if src == "sim":
        return "simulation"
    return f"{_rig(inputs, run_id)} {source_text(src)}"


def knee_findings(inputs: Inputs, reference: dict) -> list[Finding]:
    out = []
    k = knee_rows(inputs)
    c_re_paper = num(ref(reference, "experiment", "step", "c_re"))
    flat = num(ref(reference, "experiment", "step", "tau_c_flat_until_ratio"))
    if k is None:
        return [Finding("C_re and knee", DASH, DASH, "not available", DASH, inputs.knee.reason,
                        "warn")]
    k = k.assign(_sim=(k["source"] != "sim").astype(int)).sort_values(
        ["_sim", "source", "p_s_gauge_pa"], kind="stable")
    for rec in k.to_dict("records"):
        src = text(rec.get("source"))
        ps = num(rec["p_s_gauge_pa"])
        where = f"P_s {fmt(ps, '.3g', PA_PER_BAR)} bar"
        syn = src in SYNTHETIC_SOURCES
        origin = "simulation" if src == "sim" else f"{text(rec.get('rig_id')) or DASH} {source_text(src)}"
        if rec["status"] != "ok":
            out.append(Finding("C_re; knee p_r0 (bar)", where, origin, f"no knee ({text(rec['status'])})",
                               fmt(c_re_paper, ".2f"), text(rec.get("reason")) or "no verdict",
                               "warn", syn))
            continue
        c, clo, chi = num(rec["c_re"]), num(rec.get("c_re_lo")), num(rec.get("c_re_hi"))
        v, cls = verdict(c, c_re_paper, lo=clo, hi=chi)
        kb, klo, khi = (num(rec.get(x)) / PA_PER_BAR for x in
                        ("knee_gauge_pa", "knee_lo_gauge_pa", "knee_hi_gauge_pa"))
        pk = flat * ps / PA_PER_BAR if is_num(flat) else math.nan
        out.append(Finding("C_re; knee p_r0 (bar)", where, origin,
                           f"{fmt_interval(c, clo, chi)}; {fmt_interval(kb, klo, khi)}",
                           f"≈ {fmt(c_re_paper, '.2f')}; {fmt(pk, '.2f')}", v, cls, syn))
        v, cls = verdict(klo, pk, spec=".2f", unit=" bar")
        out.append(Finding("stop capture at p_r (bar)", where, origin,
                           fmt(klo, ".2f"), fmt(pk, ".2f"), v, cls, syn))
    return out


def stroke_findings(inputs: Inputs, reference: dict) -> list[Finding]:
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
            src = run_source(inputs, rid)
            stats = peak_speed_stats(st, rid)
            vals, papers, verdicts = [], [], []
            for d, paper_v in (("extend", pe.get("one_direction")),
                               ("retract", pe.get("other_direction"))):
                if src == "sim":
                    paper_v = ref(reference, "simulation", "reservoir", "peak_speed_m_s")
                papers.append(fmt(num(paper_v), ".2f"))
                if d not in stats:
                    vals.append(DASH)
                    continue
                m = stats[d][0]
                vals.append(fmt(m, ".2f"))
                verdicts.append((d, *verdict(m, num(paper_v), allowed=allowed_v, spec=".2f")))
            if not verdicts:
                continue
            bad = [(d, v) for d, v, c in verdicts if c != "agree"]
            if bad:
                vtext, cls = "; ".join(f"{d} {v}" for d, v in bad), "differ"
            else:
                vtext, cls = verdicts[0][1], "agree"
            out.append(Finding("peak speed, extend / retract (m/s)",
                               "cyclic, vented" if exhaust == "atmosphere" else "cyclic, capture", origin_of(inputs, rid),
                               " / ".join(vals), " / ".join(dict.fromkeys(papers)), vtext, cls,
                               src in SYNTHETIC_SOURCES))
    for rid in pair(inputs, "cyclic", "reservoir"):
        src = run_source(inputs, rid)
        n, stalled = strokes_to_stall(st, rid)
        if src == "sim":
            p = num(ref(reference, "simulation", "reservoir", "strokes_before_stop"))
            plo, phi = p, p
        else:
            rng = ref(reference, "experiment", "reservoir", "strokes_before_stop") or [math.nan]
            plo, phi = num(min(rng)), num(max(rng))
        v, cls = verdict(float(n), plo, phi, spec=".0f", unit=" strokes")
        out.append(Finding("full strokes before the stall",
                           "cyclic capture", origin_of(inputs, rid),
                           str(n) if stalled else f"{n} (no stall)",
                           f"{fmt(plo, '.0f')}–{fmt(phi, '.0f')}" if plo != phi else fmt(plo, ".0f"),
                           v, cls, src in SYNTHETIC_SOURCES))
    return out


VALIDATION_FINDINGS = (
    ("experiment.reservoir.speed_independent_until_ratio",
     "speed constant up to p_r/P_s", ".2f", ""),
    ("experiment.reservoir.tank_rise_per_stroke_bar", "reservoir rise per stroke (bar)",
     ".2f", " bar"),
)


def validation_findings(inputs: Inputs) -> list[Finding]:
    """Findings the validation stage computes (validation.json paper table)."""
    rows = paper_rows(inputs)
    out = []
    exp_run = (pair(inputs, "cyclic", "reservoir") or [None])[-1]
    for key, label, spec, unit in VALIDATION_FINDINGS:
        r = rows.get(key)
        if r is None:
            out.append(Finding(label, DASH, DASH, "not available",
                               DASH, "not in validation.json (run the validate stage)", "warn"))
            continue
        paper = num(r.get("paper"))
        allowed = num(r.get("allowed"))
        for who, origin in (("simulation", "simulation"), ("experiment", None)):
            val = num(r.get(who))
            if not is_num(val):
                continue
            if origin is None:
                origin = origin_of(inputs, exp_run) if exp_run else "experiment"
            v, cls = verdict(val, paper, allowed=allowed, spec=spec, unit=unit)
            out.append(Finding(label, "cyclic capture",
                               origin, fmt(val, spec), fmt(paper, spec), v, cls,
                               "SYNTHETIC" in origin))
    return out


def _say(origin: str) -> str:
    """'emu-01 emulated (SYNTHETIC)' -> 'the emulated rig emu-01 (SYNTHETIC)'."""
    if origin == "simulation" or " " not in origin:
        return f"the {origin}"
    rig, what = origin.split(" ", 1)
    syn = " (SYNTHETIC)" if "SYNTHETIC" in what else ""
    return f"the {what.replace(' (SYNTHETIC)', '')} rig {rig}{syn}"


def abstract(findings: list[Finding], inputs: Inputs) -> str:
    """Two or three sentences from the findings (no number that is not in Table 1)."""
    parts = []
    exp = [f for f in findings if f.quantity.startswith("C_re") and f.origin != "simulation"
           and f.cls in ("agree", "differ")]
    if exp:
        vals = ", ".join(f.value.split(" [")[0] for f in exp)
        conds = ", ".join(f.where.replace("P_s ", "").replace(" bar", "") for f in exp)
        n_ag = sum(f.cls == "agree" for f in exp)
        parts.append(f"On {_say(exp[0].origin)} the knee of τ_c(p_r0) gives C_re = "
                     f"{vals} at P_s = {conds} bar (paper ≈ {exp[0].paper.split(';')[0].strip('≈ ')}); "
                     f"the paper's value lies inside the 95 % interval at {n_ag} of {len(exp)} "
                     "supply pressures.")
    s = [f for f in findings if f.quantity == "full strokes before the stall"]
    if s:
        parts.append("With capture the piston stalls after " + "; ".join(
            f"{f.value} full strokes {'in' if f.origin == 'simulation' else 'on'} "
            f"{_say(f.origin)} (paper {f.paper})" for f in s) + ".")
    r = [f for f in findings if f.quantity.startswith("speed constant") and f.origin != "simulation"]
    if r:
        parts.append(f"On {_say(r[0].origin)} the speed holds up to p_r/P_s = {r[0].value} "
                     f"(paper {r[0].paper}): "
                     + ("as in the paper." if r[0].cls == "agree" else
                        "the limit differs from the paper's."))
    return " ".join(parts)


def validation_summary(inputs: Inputs) -> dict:
    """state PASS / FAIL / not available, with the counts behind it."""
    v = inputs.validation
    if isinstance(v, Absent):
        return {"state": "not available", "reason": v.reason, "cls": "warn", "groups": []}
    groups = []
    comp = v.get("comparisons")
    if isinstance(comp, dict) and isinstance(comp.get("after"), dict):
        c = comp["after"].get("counts") or {}
        groups.append(("experiment against the model " + text(v.get("model_variant_after")), c))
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
    if v.get("synthetic"):
        reason += " (experiment SYNTHETIC)"
    return {"state": state, "reason": reason, "cls": "ok" if state == "PASS" else "bad",
            "groups": groups}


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
    s = frame_or(inputs.steps)
    if s is not None:
        s = s[s["status"] != "ingest_rejected"]
        c["steps_ok"] = int((s["status"] == "ok").sum())
        c["steps"] = len(s)
    return c


def summary(inputs: Inputs, reference: dict, air_checks: list[dict]) -> dict:
    """Findings, abstract, counts, validation state and the air-balance check."""
    rows = knee_findings(inputs, reference) + validation_findings(inputs) + \
        stroke_findings(inputs, reference)
    origins, table = pivot(rows)
    return {"findings": rows, "finding_origins": origins, "finding_rows": table,
            "abstract": abstract(rows, inputs), "counts": counts(inputs),
            "validation": validation_summary(inputs), "air_checks": air_checks}
