"""Scalars of cyclic runs (peak speed, full strokes, reservoir rise per stroke, where the speed
starts to fall) and the comparison rows of scalars, tau_c per step run and the knee."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.validate.common import finite
from pipeline.analysis.validate.matching import scenario_key, scenario_label
from pipeline.analysis.validate.params import Tolerance, ValidateParams
from pipeline.schema import (PA_PER_BAR, SYNTHETIC_SOURCES, is_synthetic, meta_float, p_atm_pa,
                             stall_position, strokes_before_stall)


def first_slow_stroke(strokes: pd.DataFrame, drop_fraction: float) -> dict | None:
    """The first stroke whose peak speed is more than drop_fraction below the first stroke of
    the same direction (the speed "starts to fall"), as a record; None if none is.

    The one place this loop is written: the speed-fall pressure and time both use it."""
    first: dict = {}
    for rec in strokes.to_dict("records"):
        d = rec["direction"]
        if d not in first:
            first[d] = rec["peak_v_m_s"]
        elif rec["peak_v_m_s"] < (1 - drop_fraction) * first[d]:
            return rec
    return None


def speed_fall(strokes: pd.DataFrame, supply_gauge_pa: float, p_atm: float,
               drop_fraction: float) -> dict:
    """Reservoir pressure at which the speed starts to fall: p_r at the start of the first full
    stroke whose peak speed is more than drop_fraction below the first stroke of the same
    direction. Returns p_r gauge (Pa) and its ratio to the supply (gauge/gauge, the paper's
    reading); NaN if it never falls or there is no reservoir."""
    nan = {"speed_fall_p_r_gauge_pa": math.nan, "speed_fall_ratio": math.nan,
           "speed_fall_p_r_before_gauge_pa": math.nan, "speed_fall_ratio_lo": math.nan,
           "strokes_before_slowdown": math.nan, "strokes_before_slowdown_lo": math.nan}
    if strokes.empty or strokes["p_r_start_pa"].isna().all():
        return nan
    rec = first_slow_stroke(strokes, drop_fraction)
    if rec is None:
        return nan
    p = float(rec["p_r_start_pa"]) - p_atm
    # the stroke before it still kept its speed: the fall lies between the two start pressures
    i = list(strokes["t_start_s"]).index(rec["t_start_s"])
    before = float(strokes["p_r_start_pa"].iloc[i - 1]) - p_atm if i > 0 else math.nan
    # the limit is a bracket [speed_fall_ratio_lo, speed_fall_ratio]: the strokes on either side;
    # so is the count of strokes before the slowdown: i full strokes had started at the speed
    # when the first slower one started, i - 1 when the last one that kept it did (the speed
    # began to fall somewhere in between)
    return {"speed_fall_p_r_gauge_pa": p, "speed_fall_ratio": p / supply_gauge_pa,
            "speed_fall_p_r_before_gauge_pa": before,
            "speed_fall_ratio_lo": before / supply_gauge_pa,
            "strokes_before_slowdown": i,
            "strokes_before_slowdown_lo": i - 1 if i > 0 else math.nan}


def run_scalars(meta: dict, samples: pd.DataFrame, kin: KinematicsParams,
                drop_fraction: float) -> dict:
    """Scalars of one cyclic run via the kinematics functions (pipeline/analysis/kinematics.py):
    peak speed per direction (over the first two strokes of each direction, before the
    reservoir slows it), full strokes before the first stroke that is not full, reservoir
    rise per full stroke (median, Pa), the speed-fall pressure, strokes with travel after the
    stop (residual oscillation). Raises AnalysisError / ParamsError from kinematics."""
    rk = kinematics_for_run(meta, samples, kin)
    st = rk.strokes
    key = scenario_key(meta)
    p_atm = p_atm_pa(meta)
    out = {"run_id": meta.get("run_id", ""), "source": meta.get("source", ""),
           "synthetic": is_synthetic(meta), **key, "strokes": int(len(st))}
    for d in ("extend", "retract"):
        sel = st[st["direction"] == d].head(2)
        out[f"peak_v_{d}_m_s"] = float(sel["peak_v_m_s"].max()) if len(sel) else math.nan
    st = st.sort_values("stroke", kind="stable").reset_index(drop=True) \
        if "stroke" in st.columns else st
    at = stall_position(st)             # schema's one rule for the stop
    out["full_strokes_before_stop"] = strokes_before_stall(st)[0]
    out["all_strokes_full"] = bool(len(st) and st["full"].all())
    full = st[st["full"]]
    out["rise_per_stroke_pa"] = float(full["p_r_rise_pa"].median()) \
        if len(full) and full["p_r_rise_pa"].notna().any() else math.nan
    out.update(speed_fall(full, key["supply_gauge_pa"], p_atm, drop_fraction))
    after = st.iloc[at:] if at is not None else st.iloc[:0]
    stroke_m = meta_float(meta, "stroke_m")     # present: kinematics_for_run requires it
    out["moving_strokes_after_stop"] = int((after["travel_m"].abs() > 0.01 * stroke_m).sum())
    out["stick_slip_events"] = int(rk.summary["stick_slip_events"])
    p_r = samples["p_r_pa"].to_numpy(float)
    out["p_r_final_gauge_pa"] = float(np.nanmedian(p_r[-max(1, p_r.size // 50):])) - p_atm \
        if np.isfinite(p_r).any() else math.nan
    t = samples["t_s"].to_numpy(float)
    out["p_r_at_8s_gauge_pa"] = float(np.interp(8.0, t, p_r)) - p_atm \
        if np.isfinite(p_r).any() and t[-1] >= 8.0 else math.nan
    # start of the stalled stroke (the stop)
    out["stop_time_s"] = float(st["t_start_s"].iloc[at]) if at is not None else math.nan
    # mass balance of the captured air (a check, not a result): captured per full stroke
    out["m_captured_kg"] = float(full["m_captured_kg"].sum()) \
        if "m_captured_kg" in full and full["m_captured_kg"].notna().any() else math.nan
    return cyclic_extras(out, st, drop_fraction, kin.stick_slip.threshold_m_s)


def cyclic_extras(scalars: dict, strokes: pd.DataFrame, drop_fraction: float,
                  threshold_m_s: float) -> dict:
    """Add speed_fall_time_s and speed_constant (peaks within drop_fraction of their
    direction's mean over all full strokes) to a run_scalars dict; returns a new dict.

    speed_fall_time_s: start of the first full stroke slower than drop_fraction below the
    first of its direction; if none is and the run has a reservoir and stalls after a full
    stroke, the end of the stroke before the stall (schema.stall_position: the speed was
    constant up to the stop)."""
    out = dict(scalars)
    out["threshold_m_s"] = threshold_m_s
    full = strokes[strokes["full"]]
    const = True
    for d in ("extend", "retract"):
        pk = full.loc[full["direction"] == d, "peak_v_m_s"].to_numpy(float)
        if pk.size and np.any(np.abs(pk - pk.mean()) > drop_fraction * pk.mean()):
            const = False
    out["speed_constant"] = bool(len(full)) and const
    rec = first_slow_stroke(full, drop_fraction)
    t_fall = float(rec["t_start_s"]) if rec is not None else math.nan
    at = stall_position(strokes)
    if rec is None and out.get("exhaust") == "reservoir" and at and strokes_before_stall(strokes)[0]:
        ordered = strokes.sort_values("stroke", kind="stable") if "stroke" in strokes else strokes
        t_fall = float(ordered["t_end_s"].iloc[at - 1])
    out["speed_fall_time_s"] = t_fall
    return out


SCALAR_TOLERANCE = {"peak_v_extend_m_s": "peak_v_m_s", "peak_v_retract_m_s": "peak_v_m_s",
                    "full_strokes_before_stop": "full_strokes",
                    "rise_per_stroke_pa": "rise_per_stroke_pa",
                    "speed_fall_ratio": "speed_fall_ratio"}
def compare(quantity: str, scenario: str, experiment: float, simulation: float, tol: Tolerance,
            tol_key: str, *, variant: str, synthetic: bool, unit: str, note: str = "") -> dict:
    """One comparison row with its verdict (and, for a fail, the reason in words)."""
    verdict = tol.verdict(experiment, simulation)
    allowed = tol.allowed(experiment) if finite(experiment) else math.nan
    diff = (simulation - experiment) if finite(experiment) and finite(simulation) else math.nan
    reason = (f"{quantity}: simulation {simulation:.4g} - experiment {experiment:.4g} = "
              f"{diff:+.3g} {unit}, beyond the allowed {allowed:.3g} ({tol_key})"
              if verdict == "fail" else "")
    return {"quantity": quantity, "scenario": scenario, "unit": unit, "experiment": experiment,
            "simulation": simulation, "difference": diff, "tolerance": tol_key,
            "allowed": allowed, "verdict": verdict, "reason": reason, "model_variant": variant,
            "synthetic": synthetic, "note": note}


def compare_scalars(exp: dict, sim: dict, params: ValidateParams, variant: str) -> list[dict]:
    """Scalar comparisons of one cyclic run pair (from `run_scalars`)."""
    rows = []
    label = scenario_label(exp)
    for q, tk in SCALAR_TOLERANCE.items():
        if exp["exhaust"] == "atmosphere" and q in ("full_strokes_before_stop",
                                                    "rise_per_stroke_pa", "speed_fall_ratio"):
            continue
        unit = {"peak_v_m_s": "m/s", "full_strokes": "strokes", "rise_per_stroke_pa": "Pa",
                "speed_fall_ratio": "p_r/P_s (gauge)"}[tk]
        rows.append(compare(q, label, exp[q], sim[q], params.tolerances[tk], tk,
                            variant=variant, synthetic=exp["synthetic"], unit=unit))
    return rows


def compare_steps(exp_steps: pd.DataFrame, sim_steps: pd.DataFrame, params: ValidateParams,
                  variant: str) -> list[dict]:
    """tau_c per step run: experiment row paired with the simulated row of the same supply and
    p_r0 (both as `fit_step_run` returns them). Runs whose fit is not ok on either side are
    compared as n/a with the status in the note."""
    rows = []
    tol = params.tolerances["tau_c_s"]
    # the simulated rows as records and their pressures as arrays, once (not a table filter
    # per experiment row: issue 29); the first simulated row within match_pressure_pa
    sim_recs = sim_steps.to_dict("records")
    sim_ps = sim_steps["p_s_gauge_pa"].to_numpy(float)
    sim_pr0 = sim_steps["p_r0_gauge_pa"].to_numpy(float)
    for rec in exp_steps.to_dict("records"):
        at = np.flatnonzero((np.abs(sim_ps - rec["p_s_gauge_pa"]) <= params.match_pressure_pa)
                            & (np.abs(sim_pr0 - rec["p_r0_gauge_pa"]) <= params.match_pressure_pa))
        s = sim_recs[at[0]] if at.size else {}
        e_tau = rec["tau_c_s"] if rec.get("status") == "ok" else math.nan
        s_tau = s.get("tau_c_s", math.nan) if s.get("status") == "ok" else math.nan
        note = "" if (rec.get("status") == "ok" and s.get("status") == "ok") else \
            f"experiment {rec.get('status')}, simulation {s.get('status', 'missing')}"
        label = f"step-reservoir ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar pr0{rec['p_r0_gauge_pa'] / PA_PER_BAR:g}bar"
        row = compare("tau_c_s", label, e_tau, s_tau, tol, "tau_c_s", variant=variant,
                      synthetic=str(rec.get("source", "")) in SYNTHETIC_SOURCES,
                      unit="s", note=note)
        row["run_id"] = rec.get("run_id", "")
        row["p_s_gauge_pa"] = float(rec["p_s_gauge_pa"])
        row["p_r0_gauge_pa"] = float(rec["p_r0_gauge_pa"])
        rows.append(row)
    return rows


Z_95 = 1.959963984540054     # two-sided 95 % normal quantile (the knee intervals' confidence)


def knee_se(rec: dict, q: str, p_s_gauge_pa: float) -> float:
    """Standard error of a knee row's knee_gauge_pa or c_re: its interval's half-width / z
    where it has one; else (a deterministic simulation) the interpolation part alone, a
    uniform +-interp_half_width_pa (sd / sqrt 3); NaN when neither is known."""
    lo_k, hi_k = ("knee_lo_gauge_pa", "knee_hi_gauge_pa") if q == "knee_gauge_pa" else \
        ("c_re_lo", "c_re_hi")
    lo, hi = float(rec.get(lo_k, math.nan)), float(rec.get(hi_k, math.nan))
    if finite(lo) and finite(hi) and hi > lo:
        return (hi - lo) / (2 * Z_95)
    d = float(rec.get("interp_half_width_pa", math.nan))
    if finite(d):
        return (d if q == "knee_gauge_pa" else d / p_s_gauge_pa) / math.sqrt(3.0)
    return math.nan


def predictive_check(q: str, exp: dict, sim: dict, row: dict, p_s_gauge_pa: float) -> dict:
    """The verdict of a knee / C_re comparison at the stated precision: z = (simulation -
    experiment) / sqrt(se_exp^2 + se_sim^2) from both sides' uncertainties (knee_se); pass when
    |z| <= 1.96. Where neither side has an uncertainty the tolerance verdict stays
    (verdict_method "tolerance"); the tolerance verdict is kept as verdict_tolerance."""
    out = {"verdict_tolerance": row["verdict"], "verdict_method": "tolerance", "z": math.nan,
           "se_experiment": math.nan, "se_simulation": math.nan}
    e, m = row["experiment"], row["simulation"]
    if not (finite(e) and finite(m)):
        return out
    se_e, se_s = knee_se(exp, q, p_s_gauge_pa), knee_se(sim, q, p_s_gauge_pa)
    tot = math.hypot(se_e if finite(se_e) else 0.0, se_s if finite(se_s) else 0.0)
    if not tot > 0:
        return out
    z = (m - e) / tot
    verdict = "pass" if abs(z) <= Z_95 else "fail"
    out.update(z=z, se_experiment=se_e, se_simulation=se_s, verdict=verdict,
               verdict_method="predictive_z",
               reason=(f"{q}: simulation {m:.4g} vs experiment {e:.4g}: z = {z:+.2f} from both "
                       f"uncertainties (se {se_e:.3g} / {se_s:.3g}), beyond +-{Z_95:.2f}"
                       if verdict == "fail" else ""))
    return out


def compare_knees(exp_knee: pd.DataFrame, sim_knee: pd.DataFrame, params: ValidateParams,
                  variant: str) -> list[dict]:
    """Knee (gauge Pa) and C_re per supply pressure, experiment against simulation (rows as
    `knee_table` returns them); a supply without a knee on either side is n/a with the status."""
    rows = []
    for rec in exp_knee.to_dict("records"):
        same = abs(sim_knee["p_s_gauge_pa"] - rec["p_s_gauge_pa"]) <= params.match_pressure_pa
        if "rig_id" in sim_knee and "rig_id" in rec:
            same &= sim_knee["rig_id"].astype(str) == str(rec["rig_id"])
        m = sim_knee[same]
        s = m.iloc[0].to_dict() if len(m) else {}
        note = f"experiment {rec.get('status')}: {rec.get('reason', '')}; simulation " \
               f"{s.get('status', 'missing')}: {s.get('reason', '')}"
        label = f"step-reservoir ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar"
        synth = str(rec.get("source", "")) in SYNTHETIC_SOURCES
        for q, tk, unit in (("knee_gauge_pa", "knee_gauge_pa", "Pa"), ("c_re", "c_re", "-")):
            row = compare(q, label, float(rec.get(q, math.nan)), float(s.get(q, math.nan)),
                          params.tolerances[tk], tk, variant=variant, synthetic=synth,
                          unit=unit, note=note)
            row.update(predictive_check(q, rec, s, row, float(rec["p_s_gauge_pa"])))
            row["rig_id"] = str(rec.get("rig_id", ""))
            row["p_s_gauge_pa"] = float(rec["p_s_gauge_pa"])
            rows.append(row)
    return rows



