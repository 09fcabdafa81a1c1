"""The paper table: every number of reference/paper-reference.yaml, driven by PAPER_SPECS.

Each quoted number is one row of one kind:
- "claim": a result the paper reports. A claim of the paper's *simulation* is judged against
  the uncalibrated model (validate.model_set: the paper's model with its open choices); a
  claim of its *experiment* against the experiment runs. Only that verdict (`verdict`) counts;
  the other columns (the literal Table 1 set, the calibrated model, the model for an experiment
  claim) are shown with their own verdicts for information.
- "input": a number the paper gives as an input (Table 1, the reservoir volume, the step
  plan): listed with our value, never counted as a pass.
- "definition": how a quantity is defined: listed, not counted.
- "duplicate": the same number as another row (named in `duplicate_of`): listed, not counted.

Every claim has its own tolerance (params.yaml validate.paper, keyed by the reference key, with
the reason: the paper's quoted precision or the quantum of the measurement; docs/validation.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import pandas as pd

from pipeline.analysis.agreement import agrees_with_paper, finite
from pipeline.analysis.validate.common import Tolerance
from pipeline.model.params import ModelParams
from pipeline.schema import PA_PER_BAR

SIDES = ("simulation", "simulation_table1", "calibrated", "experiment")
TABLE1_FIELDS = {"R": "R_J_kgK", "T": "T_K", "Cr": "Cr", "Av_m2": "Av_m2", "A_m2": "A_m2",
                 "M_kg": "M_kg", "Ps_pa": "Ps_pa", "Vr_m3": "Vr_m3", "B_kg_s": "B_kg_s",
                 "Cf": "Cf", "k": "k"}


def _g(side: dict, part: str, q: str) -> Any:
    return (side.get(part) or {}).get(q, math.nan)


def _half(v: Any) -> float:
    return v / 2 if finite(v) else math.nan


def _bar(v: Any) -> float:
    return v / PA_PER_BAR if finite(v) else math.nan


def _stop_ratio(side: dict) -> float:
    pr, ps = _g(side, "reservoir", "p_r_final_gauge_pa"), _g(side, "reservoir", "supply_gauge_pa")
    return pr / ps if finite(pr) and finite(ps) and ps else math.nan


def _peak(side: dict) -> float:
    a, b = _g(side, "reservoir", "peak_v_extend_m_s"), _g(side, "reservoir", "peak_v_retract_m_s")
    vals = [v for v in (a, b) if finite(v)]
    return max(vals) if vals else math.nan


def _peak_low_high(side: dict, i: int) -> float:
    vals = sorted(v for v in (_g(side, "reservoir", "peak_v_extend_m_s"),
                              _g(side, "reservoir", "peak_v_retract_m_s")) if finite(v))
    return vals[i] if len(vals) == 2 else math.nan


@dataclass(frozen=True)
class PaperSpec:
    """One row kind of the paper table: reference key, whose claim, kind, our value of a side
    (a function of {"atmosphere", "reservoir": run_scalars dicts}), what we measure."""

    key: str
    claim_of: str                      # "simulation" | "experiment"
    kind: str                          # "claim" | "input" | "definition" | "duplicate"
    value: Callable[[dict], Any] | None
    note: str
    duplicate_of: str = ""


PAPER_SPECS: tuple[PaperSpec, ...] = (
    PaperSpec("simulation.atmosphere.keeps_cycling", "simulation", "claim",
              lambda d: _g(d, "atmosphere", "all_strokes_full"),
              "every commanded stroke of the 36 s run is full"),
    PaperSpec("simulation.reservoir.strokes_before_stop", "simulation", "claim",
              lambda d: _g(d, "reservoir", "full_strokes_before_stop"),
              "full strokes before the first short one"),
    PaperSpec("simulation.reservoir.full_cycles_before_stop", "simulation", "duplicate",
              lambda d: _half(_g(d, "reservoir", "full_strokes_before_stop")),
              "full strokes before the first short one, / 2",
              duplicate_of="simulation.reservoir.strokes_before_stop"),
    PaperSpec("simulation.reservoir.stop_time_s", "simulation", "claim",
              lambda d: _g(d, "reservoir", "stop_time_s"),
              "start of the first stroke that is not full"),
    PaperSpec("simulation.reservoir.peak_speed_m_s", "simulation", "claim", _peak,
              "largest peak speed of the first strokes"),
    PaperSpec("simulation.reservoir.constant_speed_until_s", "simulation", "claim",
              lambda d: _g(d, "reservoir", "speed_fall_time_s"),
              "start of the first stroke 5 % slower than the first of its direction (or the "
              "end of the last full stroke before the stop)"),
    PaperSpec("simulation.reservoir.tank_pressure_at_constant_speed_end_bar", "simulation",
              "claim", lambda d: _bar(_g(d, "reservoir", "p_r_at_8s_gauge_pa")),
              "reservoir gauge pressure at t = 8 s"),
    PaperSpec("simulation.reservoir.stop_cause", "simulation", "claim", _stop_ratio,
              "compared as final p_r / P_s (gauge) against 1 (pressure equalized)"),
    PaperSpec("experiment.atmosphere.peak_speed_m_s.one_direction", "experiment", "claim",
              lambda d: _g(d, "atmosphere", "peak_v_extend_m_s"),
              "peak_v_extend_m_s (the faster direction is extending)"),
    PaperSpec("experiment.atmosphere.peak_speed_m_s.other_direction", "experiment", "claim",
              lambda d: _g(d, "atmosphere", "peak_v_retract_m_s"), "peak_v_retract_m_s"),
    PaperSpec("experiment.atmosphere.speed_constant_over_cycles", "experiment", "claim",
              lambda d: (d.get("atmosphere") or {}).get("speed_constant", math.nan),
              "peak speeds of all full strokes within 5 % of their direction's mean"),
    PaperSpec("experiment.reservoir.reservoir_volume_m3", "experiment", "input",
              lambda d: _g(d, "reservoir", "reservoir_volume_m3"),
              "a rig input: our effective volume includes the hoses"),
    PaperSpec("experiment.reservoir.tank_rise_per_stroke_bar", "experiment", "claim",
              lambda d: _bar(_g(d, "reservoir", "rise_per_stroke_pa")),
              "median reservoir rise per full stroke"),
    PaperSpec("experiment.reservoir.strokes_before_stop", "experiment", "claim",
              lambda d: _g(d, "reservoir", "full_strokes_before_stop"),
              "full strokes before the first short one"),
    PaperSpec("experiment.reservoir.residual_oscillation_cycles", "experiment", "claim",
              lambda d: _half(_g(d, "reservoir", "moving_strokes_after_stop")),
              "strokes after the stop that move > 1 % of the stroke, / 2"),
    PaperSpec("experiment.reservoir.stick_slip_below_m_s", "experiment", "definition",
              lambda d: _g(d, "reservoir", "threshold_m_s"),
              "the kinematics stick-slip threshold we use"),
    PaperSpec("experiment.reservoir.peak_speed_m_s.low", "experiment", "claim",
              lambda d: _peak_low_high(d, 0), "the slower direction's first-stroke peak"),
    PaperSpec("experiment.reservoir.peak_speed_m_s.high", "experiment", "claim",
              lambda d: _peak_low_high(d, 1), "the faster direction's first-stroke peak"),
    PaperSpec("experiment.reservoir.speed_independent_until_ratio", "experiment", "claim",
              lambda d: _g(d, "reservoir", "speed_fall_ratio"),
              "p_r / P_s (gauge) at the start of the first stroke 5 % slower than the first"),
    PaperSpec("experiment.step.p_r0_bar", "experiment", "input", None,
              "the step plan: p_r0 levels present among the step runs (bar gauge)"),
    PaperSpec("experiment.step.supply_bar", "experiment", "input", None,
              "the step plan: supplies present among the step runs (bar gauge)"),
    PaperSpec("experiment.step.tau_c_definition", "experiment", "definition", None,
              "tau_c = measured time to 63.2 % of the travel to the end stop, model-free "
              "(pipeline/analysis/stepmeasure.py)"),
    PaperSpec("experiment.step.c_re_definition", "experiment", "definition", None,
              "p_r0 where tau_c first exceeds its flat level by fit.knee.rise_fraction, / P_s, "
              "gauge (pipeline/analysis/knee.py)"),
    PaperSpec("experiment.step.tau_c_flat_until_ratio", "experiment", "duplicate", None,
              "tau_c flat up to the knee: the same number as C_re",
              duplicate_of="experiment.step.c_re"),
    PaperSpec("experiment.step.c_re", "experiment", "claim", None,
              "knee / P_s per supply; pass if the paper's value lies in our knee interval "
              "widened by the tolerance"),
)
# the claims that need a tolerance (params.yaml validate.paper): all but the yes/no ones
NUMERIC_CLAIM_KEYS = tuple(s.key for s in PAPER_SPECS if s.kind == "claim" and s.key not in (
    "simulation.atmosphere.keeps_cycling", "experiment.atmosphere.speed_constant_over_cycles"))


def reference_value(reference: dict, key: str) -> Any:
    """The value at a dotted key of the reference (None when absent); list values of peak
    speed split into .low / .high, dicts into their keys."""
    node: Any = reference
    parts = key.split(".")
    for i, p in enumerate(parts):
        if isinstance(node, list) and p in ("low", "high") and len(node) == 2:
            return sorted(node)[0 if p == "low" else 1]
        if not isinstance(node, dict) or p not in node:
            return None
        node = node[p]
    return node


def judge(paper: Any, value: Any, tol: Tolerance | None, interval: tuple | None = None) -> str:
    """pass / fail / n/a of one value against the paper: yes/no exactly; a range [lo, hi]
    widened by the tolerance; a number within the tolerance, or (with our interval) the
    paper's number inside our interval widened by the tolerance."""
    if isinstance(paper, bool):
        if isinstance(value, (bool,)) or (finite(value) and not isinstance(value, str)):
            return "pass" if bool(value) == paper else "fail"
        return "n/a"
    if not finite(value) or tol is None:
        return "n/a"
    if isinstance(paper, (list, tuple)) and len(paper) == 2:
        lo, hi = float(min(paper)), float(max(paper))
        ok = agrees_with_paper(float(value), lo, hi, allowed_lo=tol.allowed(lo),
                               allowed_hi=tol.allowed(hi))
    elif not finite(paper):
        return "n/a"
    else:
        p = float(paper)
        ok = agrees_with_paper(float(value), p, interval=interval, allowed_lo=tol.allowed(p))
    return "n/a" if ok is None else ("pass" if ok else "fail")


def paper_table(reference: dict, *, sides: dict, knees: dict, steps_levels: dict,
                table1: ModelParams, tolerances: dict[str, Tolerance], sim_variant: str,
                exp_synthetic: bool) -> list[dict]:
    """Every number of the reference file as one row (module docstring).

    sides: {"simulation" (model_set, uncalibrated), "simulation_table1", "calibrated",
    "experiment": {"atmosphere": run_scalars, "reservoir": run_scalars} of the 5 bar cyclic
    runs}; knees: {side: knee table DataFrame} (simulation, calibrated, experiment);
    steps_levels: {"experiment": (p_r0 levels bar, supplies bar)}; tolerances: per claim key.
    Rows: key, kind, claim_of, judged_against, paper, one value and verdict per side,
    verdict (the one counted), tolerance, allowed, tolerance_reason, duplicate_of, note.
    """
    rows: list[dict] = []

    def row(spec_key: str, kind: str, claim_of: str, paper: Any, values: dict, note: str,
            duplicate_of: str = "", intervals: dict | None = None) -> dict:
        tol = tolerances.get(spec_key.split(".ps")[0]) if kind == "claim" else None
        r = {"key": spec_key, "kind": kind, "claim_of": claim_of, "paper": paper,
             "judged_against": claim_of if kind == "claim" else None,
             "simulation_variant": sim_variant, "experiment_synthetic": exp_synthetic,
             "duplicate_of": duplicate_of, "note": note,
             "tolerance_abs": tol.abs if tol else None, "tolerance_rel": tol.rel if tol else None,
             "tolerance_reason": tol.reason if tol else "",
             "allowed": (tol.allowed(paper if finite(paper) else 0.0) if tol and not isinstance(paper, bool) else None)}
        for side in SIDES:
            v = values.get(side)
            r[side] = v
            iv = (intervals or {}).get(side)
            if iv is not None and all(finite(x) for x in iv):
                r[f"interval_{side}"] = [float(min(iv)), float(max(iv))]
            r[f"verdict_{side}"] = judge(paper, v, tol, iv) if kind == "claim" else kind
        r["verdict"] = r[f"verdict_{claim_of}"] if kind == "claim" else kind
        rows.append(r)
        return r

    for k, val in ((reference.get("simulation") or {}).get("table1") or {}).items():
        ours = getattr(table1, TABLE1_FIELDS[k]) if k in TABLE1_FIELDS else math.nan
        row(f"simulation.table1.{k}", "input", "simulation", val, {"simulation_table1": ours},
            "Table 1 input: the literal set table1 holds it (not a result, not counted)")
    for spec in PAPER_SPECS:
        paper = reference_value(reference, spec.key)
        if paper is None:
            continue
        if spec.key in ("experiment.step.p_r0_bar", "experiment.step.supply_bar"):
            i = 0 if spec.key.endswith("p_r0_bar") else 1
            ours = list((steps_levels.get("experiment") or ([], []))[i])
            row(spec.key, "input", "experiment", [float(x) for x in paper], {"experiment": ours},
                spec.note)
            continue
        if spec.key == "experiment.step.c_re":
            supplies = sorted({float(p) for t in knees.values() if t is not None and len(t)
                               for p in t["p_s_gauge_pa"]})
            for ps in supplies:
                vals, ivs, status = {}, {}, []
                for side, tab in knees.items():
                    m = tab[abs(tab["p_s_gauge_pa"] - ps) < 1.0] if tab is not None and len(tab) else tab
                    if m is None or not len(m):
                        status.append(f"{side} missing")
                        continue
                    rec = m.iloc[0]
                    ok = rec["status"] == "ok"
                    vals[side] = float(rec["c_re"]) if ok else math.nan
                    ivs[side] = (float(rec.get("c_re_lo", math.nan)), float(rec.get("c_re_hi", math.nan))) \
                        if ok else None
                    status.append(f"{side} {rec['status']}")
                row(f"{spec.key}.ps{ps / PA_PER_BAR:g}bar", "claim", "experiment", paper, vals,
                    f"{spec.note}; {', '.join(status)}", intervals=ivs)
            continue
        note = spec.note
        if spec.key == "simulation.reservoir.stop_cause":
            note, paper = f"paper: {paper!r}; {note}", 1.0
        values = {side: spec.value(sides.get(side) or {}) for side in SIDES} \
            if spec.value else {}
        if spec.kind == "input":
            values = {"experiment": values.get("experiment")}
        elif spec.claim_of == "simulation":
            values.pop("experiment", None)   # a claim about the paper's model, not the rig
        ivs = None
        if spec.key.endswith("speed_independent_until_ratio"):
            # a bracket, not a point: between the start of the last stroke that kept its speed
            # and the first one that did not (issue 25)
            ivs = {side: (_g(sides.get(side) or {}, "reservoir", "speed_fall_ratio_lo"),
                          values.get(side)) for side in SIDES if values.get(side) is not None}
            note = f"{note}; judged as the bracket from the strokes on either side"
        row(spec.key, spec.kind, spec.claim_of, paper, values, note, spec.duplicate_of,
            intervals=ivs)
    return rows


def paper_summary(rows: list[dict]) -> dict:
    """THE count of the paper table (the same object in validation.json `paper_summary` and
    metrics.json): claims judged (pass / fail / n/a, each claim once, against its own side),
    and how many rows are listed without being counted (inputs, definitions, duplicates)."""
    claims = [r for r in rows if r["kind"] == "claim"]
    out = {"claims": len(claims), "pass": 0, "fail": 0, "n/a": 0}
    for r in claims:
        out[r["verdict"] if r["verdict"] in ("pass", "fail") else "n/a"] += 1
    for side in ("simulation", "experiment"):
        sub = [r for r in claims if r["claim_of"] == side]
        out[f"{side}_claims"] = {"pass": sum(r["verdict"] == "pass" for r in sub),
                                 "fail": sum(r["verdict"] == "fail" for r in sub),
                                 "n/a": sum(r["verdict"] not in ("pass", "fail") for r in sub)}
    out["not_counted"] = {k: sum(r["kind"] == k for r in rows)
                          for k in ("input", "definition", "duplicate")}
    return out


def levels_of(steps: pd.DataFrame | None) -> tuple[list, list]:
    """(sorted p_r0 levels, sorted supplies) of a step-fit table, bar gauge."""
    if steps is None or steps.empty:
        return ([], [])
    return (sorted({round(v / PA_PER_BAR, 3) for v in steps["p_r0_gauge_pa"]}),
            sorted({round(v / PA_PER_BAR, 3) for v in steps["p_s_gauge_pa"]}))


def agreement_by_construction(rise_fraction: float, slowdowns, model_set: str,
                              synthetic: bool) -> list[dict]:
    """Where agreement with the paper is built in rather than found (validation.json
    `agreement_by_construction`; the report prints it beside the paper table): each
    {"quantity", "claim", "reason"}."""
    out = [{"quantity": "C_re", "claim": "experiment.step.c_re",
            "reason": (f"the slowdown s = {rise_fraction:g} that defines the knee "
                       f"(fit.knee.rise_fraction) was chosen in part because it gives the paper's "
                       f"C_re ~ 0.5 on the emulated curves (docs/fits.md); C_re depends on s "
                       f"(knee_slowdown.csv: s = {', '.join(f'{s:g}' for s in slowdowns)}), so "
                       f"agreement at this s is partly by construction")}]
    if model_set == "paper-figures" or model_set.startswith("paper"):
        out.append({"quantity": "simulation claims", "claim": "simulation.*",
                    "reason": (f"the model set {model_set!r} widens the supply path beyond "
                               f"Table 1 and adds dead volumes so that the simulation reproduces "
                               f"the paper's figures (docs/model.md): its agreement with the "
                               f"paper's simulation claims is by construction")})
    if synthetic:
        out.append({"quantity": "experiment claims", "claim": "experiment.*",
                    "reason": ("the experiment runs are SYNTHETIC (the paper's model with "
                               "friction, valve delay and sensor noise): simulation-experiment "
                               "agreement is by construction up to the emulated friction and "
                               "noise")})
    return out
