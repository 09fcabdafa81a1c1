"""The paper table: every number of reference/paper-reference.yaml against our simulation and
experiment."""
from __future__ import annotations

import math
from typing import Any

from pipeline.analysis.validate.common import finite
from pipeline.analysis.validate.params import Tolerance, ValidateParams
from pipeline.model.params import ModelParams
from pipeline.schema import PA_PER_BAR

def _paper_row(key: str, quote_kind: str, paper: Any, sim: Any, exp: Any, tol: Tolerance | None,
               *, sim_variant: str, synthetic: bool, note: str = "", sim_table1: Any = None) -> dict:
    def verdict(v):
        if isinstance(paper, bool) or isinstance(v, bool):
            if v is None or (isinstance(v, float) and math.isnan(v)):
                return "n/a"
            return "pass" if bool(v) == bool(paper) else "fail"
        if isinstance(paper, (list, tuple)) and len(paper) == 2 and all(finite(p) for p in paper):
            if not finite(v):
                return "n/a"
            lo, hi = min(paper), max(paper)
            a = tol.allowed(hi) if tol else 0.0
            return "pass" if lo - a <= v <= hi + a else "fail"
        if tol is None or not (finite(paper) and finite(v)):
            return "n/a"
        return tol.verdict(float(paper), float(v))
    return {"key": key, "kind": quote_kind, "paper": paper, "simulation": sim,
            "simulation_table1": sim_table1, "experiment": exp,
            "verdict_simulation": verdict(sim), "verdict_simulation_table1": verdict(sim_table1),
            "verdict_experiment": verdict(exp),
            "allowed": tol.allowed(paper if finite(paper) else 0.0) if tol and not isinstance(paper, (bool, list, str)) else (tol.abs if tol else None),
            "simulation_variant": sim_variant, "experiment_synthetic": synthetic, "note": note}


def paper_table(reference: dict, *, sim: dict, sim_table1: dict, exp: dict, knees: dict,
                steps_levels: dict, table1: ModelParams, params: ValidateParams,
                sim_variant: str, exp_synthetic: bool) -> list[dict]:
    """Every number of reference/paper-reference.yaml against our simulation and experiment.

    sim / sim_table1 / exp: {"atmosphere": run_scalars(...), "reservoir": run_scalars(...)}
    of the cyclic 5 bar runs (missing keys give n/a). knees: {"simulation"|"experiment":
    knee table DataFrame}. steps_levels: {"simulation"|"experiment": (sorted p_r0 levels in
    bar, sorted supplies in bar)}. table1: the literal Table 1 parameter set. Returns rows:
    key, kind, paper, simulation, simulation_table1, experiment, verdicts, note.
    """
    P = params.paper
    rows: list[dict] = []
    v = sim_variant

    def g(d: dict, part: str, q: str):
        r = d.get(part) or {}
        return r.get(q, math.nan)

    # simulation.table1: the model's literal set uses these values
    names = {"R": "R_J_kgK", "T": "T_K", "Cr": "Cr", "Av_m2": "Av_m2", "A_m2": "A_m2",
             "M_kg": "M_kg", "Ps_pa": "Ps_pa", "Vr_m3": "Vr_m3", "B_kg_s": "B_kg_s", "Cf": "Cf",
             "k": "k"}
    for k, val in (reference.get("simulation", {}).get("table1") or {}).items():
        ours = getattr(table1, names[k]) if k in names else math.nan
        rows.append(_paper_row(f"simulation.table1.{k}", "parameter", val, ours, math.nan,
                               P["parameter"], sim_variant="table1", synthetic=False,
                               note="model input: the literal set table1 (experiment: n/a)"))
    sa = reference.get("simulation", {}).get("atmosphere", {})
    if "keeps_cycling" in sa:
        rows.append(_paper_row("simulation.atmosphere.keeps_cycling", "bool", sa["keeps_cycling"],
                               g(sim, "atmosphere", "all_strokes_full"),
                               g(exp, "atmosphere", "all_strokes_full"), None, sim_variant=v,
                               synthetic=exp_synthetic, sim_table1=g(sim_table1, "atmosphere", "all_strokes_full"),
                               note="every commanded stroke of the 36 s run is full"))
    sr = reference.get("simulation", {}).get("reservoir", {})
    spec = {
        "full_cycles_before_stop": ("count", lambda d: g(d, "reservoir", "full_strokes_before_stop") / 2,
                                    "full strokes before the first short one, / 2"),
        "strokes_before_stop": ("count", lambda d: g(d, "reservoir", "full_strokes_before_stop"),
                                "full strokes before the first short one"),
        "stop_time_s": ("time_s", lambda d: g(d, "reservoir", "stop_time_s"),
                        "start of the first stroke that is not full (6 s period: 3 s per stroke)"),
        "peak_speed_m_s": ("speed_m_s", lambda d: max(g(d, "reservoir", "peak_v_extend_m_s"),
                                                      g(d, "reservoir", "peak_v_retract_m_s")),
                           "largest peak speed of the first strokes"),
        "constant_speed_until_s": ("time_s", lambda d: _speed_fall_time(d),
                                   "start of the first stroke 5 % slower than the first ones"),
        "tank_pressure_at_constant_speed_end_bar": (
            "pressure_bar", lambda d: g(d, "reservoir", "p_r_at_8s_gauge_pa") / PA_PER_BAR,
            "reservoir gauge pressure at t = 8 s"),
    }
    for k, (kind, fn, note) in spec.items():
        if k in sr:
            rows.append(_paper_row(f"simulation.reservoir.{k}", kind, sr[k], fn(sim), math.nan,
                                   P[kind], sim_variant=v, synthetic=exp_synthetic,
                                   sim_table1=fn(sim_table1),
                                   note=note + " (the paper's simulation: experiment n/a)"))
    if "stop_cause" in sr:
        def cause(d):
            pr, ps = g(d, "reservoir", "p_r_final_gauge_pa"), g(d, "reservoir", "supply_gauge_pa")
            return pr / ps if finite(pr) and finite(ps) else math.nan
        rows.append(_paper_row("simulation.reservoir.stop_cause", "ratio", 1.0, cause(sim),
                               cause(exp), P["ratio"], sim_variant=v, synthetic=exp_synthetic,
                               sim_table1=cause(sim_table1),
                               note=f"paper: {sr['stop_cause']!r}; compared as final p_r / P_s "
                                    f"(gauge) against 1"))
    ea = reference.get("experiment", {}).get("atmosphere", {})
    if "peak_speed_m_s" in ea:
        ps = ea["peak_speed_m_s"]
        for which, q in (("one_direction", "peak_v_extend_m_s"), ("other_direction", "peak_v_retract_m_s")):
            if which in ps:
                rows.append(_paper_row(f"experiment.atmosphere.peak_speed_m_s.{which}", "speed_m_s",
                                       ps[which], g(sim, "atmosphere", q), g(exp, "atmosphere", q),
                                       P["speed_m_s"], sim_variant=v, synthetic=exp_synthetic,
                                       sim_table1=g(sim_table1, "atmosphere", q),
                                       note=f"ours: {q} (the faster direction is extending)"))
    if "speed_constant_over_cycles" in ea:
        rows.append(_paper_row("experiment.atmosphere.speed_constant_over_cycles", "bool",
                               ea["speed_constant_over_cycles"],
                               _speed_constant(sim), _speed_constant(exp), None, sim_variant=v,
                               synthetic=exp_synthetic, sim_table1=_speed_constant(sim_table1),
                               note="peak speeds of all strokes within 5 % of their direction's mean"))
    er = reference.get("experiment", {}).get("reservoir", {})
    er_spec = {
        "reservoir_volume_m3": ("volume_m3", lambda d: g(d, "reservoir", "reservoir_volume_m3"),
                                "effective reservoir volume of the runs (hoses included)"),
        "tank_rise_per_stroke_bar": ("pressure_bar", lambda d: g(d, "reservoir", "rise_per_stroke_pa") / PA_PER_BAR,
                                     "median reservoir rise per full stroke"),
        "strokes_before_stop": ("count", lambda d: g(d, "reservoir", "full_strokes_before_stop"),
                                "full strokes before the first short one"),
        "residual_oscillation_cycles": ("count", lambda d: g(d, "reservoir", "moving_strokes_after_stop") / 2,
                                        "strokes after the stop that move > 1 % of the stroke, / 2"),
        "stick_slip_below_m_s": ("speed_m_s", lambda d: params_threshold(d),
                                 "a definition: the kinematics stick-slip threshold we use"),
        "peak_speed_m_s": ("speed_m_s", lambda d: [g(d, "reservoir", "peak_v_retract_m_s"),
                                                   g(d, "reservoir", "peak_v_extend_m_s")],
                           "first strokes' peak speeds, retracting and extending"),
        "speed_independent_until_ratio": ("ratio", lambda d: g(d, "reservoir", "speed_fall_ratio"),
                                          "p_r / P_s (gauge) where the speed starts to fall"),
    }
    for k, (kind, fn, note) in er_spec.items():
        if k not in er:
            continue
        sv, ev, tv = fn(sim), fn(exp), fn(sim_table1)
        if k == "peak_speed_m_s":
            for i, nm in enumerate(("low", "high")):
                rows.append(_paper_row(f"experiment.reservoir.peak_speed_m_s.{nm}", kind, er[k][i],
                                       sv[i], ev[i], P[kind], sim_variant=v, synthetic=exp_synthetic,
                                       sim_table1=tv[i], note=note))
            continue
        rows.append(_paper_row(f"experiment.reservoir.{k}", kind, er[k], sv, ev, P[kind],
                               sim_variant=v, synthetic=exp_synthetic, sim_table1=tv, note=note))
    es = reference.get("experiment", {}).get("step", {})
    for k in ("p_r0_bar", "supply_bar"):
        if k in es:
            i = 0 if k == "p_r0_bar" else 1
            sim_l = list(steps_levels.get("simulation", ([], []))[i])
            exp_l = list(steps_levels.get("experiment", ([], []))[i])
            want = [float(x) for x in es[k]]
            rows.append({"key": f"experiment.step.{k}", "kind": "levels", "paper": want,
                         "simulation": sim_l, "simulation_table1": None, "experiment": exp_l,
                         "verdict_simulation": "pass" if _same_levels(want, sim_l) else "fail",
                         "verdict_simulation_table1": "n/a",
                         "verdict_experiment": "pass" if _same_levels(want, exp_l) else "fail",
                         "allowed": 0.01, "simulation_variant": v,
                         "experiment_synthetic": exp_synthetic,
                         "note": "levels present among the step runs (bar gauge)"})
    for k in ("tau_c_definition", "c_re_definition"):
        if k in es:
            ours = ("tau_c = theta + tau of the first-order-plus-dead-time fit = time to 63.2 % "
                    "(pipeline/analysis/stepfit.py)" if k == "tau_c_definition" else
                    "knee of the hinge fit of tau_c(p_r0) / P_s, gauge (pipeline/analysis/knee.py)")
            rows.append({"key": f"experiment.step.{k}", "kind": "definition", "paper": es[k],
                         "simulation": ours, "simulation_table1": None, "experiment": ours,
                         "verdict_simulation": "same definition", "verdict_simulation_table1": "n/a",
                         "verdict_experiment": "same definition", "allowed": None,
                         "simulation_variant": v, "experiment_synthetic": exp_synthetic,
                         "note": "a definition, not a number"})
    for k, q in (("tau_c_flat_until_ratio", "c_re"), ("c_re", "c_re")):
        if k not in es:
            continue
        sk, ek = knees.get("simulation"), knees.get("experiment")
        supplies = sorted((set(sk["p_s_gauge_pa"]) if sk is not None else set())
                          | (set(ek["p_s_gauge_pa"]) if ek is not None else set()))
        for ps in supplies:
            def pick(tab):
                if tab is None:
                    return math.nan, "missing"
                m = tab[abs(tab["p_s_gauge_pa"] - ps) < 1.0]
                if not len(m):
                    return math.nan, "missing"
                r = m.iloc[0]
                return (float(r[q]) if r["status"] == "ok" else math.nan), f"{r['status']}"
            (sv, sst), (ev, est) = pick(sk), pick(ek)
            rows.append(_paper_row(f"experiment.step.{k}.ps{ps / PA_PER_BAR:g}bar", "ratio", es[k],
                                   sv, ev, P["ratio"], sim_variant=v, synthetic=exp_synthetic,
                                   note=f"knee / P_s per supply; simulation {sst}, experiment {est}"))
    return rows


def _same_levels(a: list, b: list) -> bool:
    return len(a) == len(b) and all(abs(x - y) < 0.01 for x, y in zip(sorted(a), sorted(b)))


def params_threshold(d: dict) -> float:
    return (d.get("reservoir") or {}).get("threshold_m_s", math.nan)


def _speed_fall_time(d: dict) -> float:
    r = d.get("reservoir") or {}
    return r.get("speed_fall_time_s", math.nan)


def _speed_constant(d: dict):
    r = d.get("atmosphere") or {}
    return r.get("speed_constant", math.nan)


