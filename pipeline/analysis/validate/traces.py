"""Trace alignment at the command edges and the deviation of a simulated trace from the
experiment's (position, velocity, reservoir pressure)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.analysis.kinematics import KinematicsParams
from pipeline.analysis.validate.common import finite
from pipeline.analysis.validate.matching import command_edges, scenario_label
from pipeline.analysis.validate.params import ValidateParams
from pipeline.analysis.velocity import segmented_velocity
from pipeline.errors import AnalysisError

def align_at_edges(t_ref, edges_ref, t_other, y_other, edges_other) -> np.ndarray:
    """y_other at the times of t_ref, aligned command edge by command edge.

    A reference sample between its edges k and k+1 is compared with the other run at the same
    time after the other's edge k (before the first edge: relative to the first edge; after the
    last common edge: relative to that one). Linear interpolation; NaN outside the other run's
    time span, and NaN where the other run's interval is shorter and its next edge has come.
    Raises AnalysisError if either run has no command edge.
    """
    t_ref = np.asarray(t_ref, float)
    e_r, e_o = np.asarray(edges_ref, float), np.asarray(edges_other, float)
    if e_r.size == 0 or e_o.size == 0:
        raise AnalysisError("trace alignment needs at least one command edge in both runs")
    n = min(e_r.size, e_o.size)
    k = np.clip(np.searchsorted(e_r[:n], t_ref, side="right") - 1, 0, n - 1)
    t_map = t_ref + (e_o[k] - e_r[k])   # exact where the edges coincide
    t_o = np.asarray(t_other, float)
    y = np.interp(t_map, t_o, np.asarray(y_other, float))
    y[(t_map < t_o[0] - 1e-12) | (t_map > t_o[-1] + 1e-12)] = np.nan
    # where the other run's interval is shorter, its next edge has come already: no partner
    nxt = np.append(e_o[1:n], np.inf)[k]
    y[(t_map >= nxt) & (t_ref < np.append(e_r[1:n], np.inf)[k])] = np.nan
    return y


def deviation(t_s, reference, value, *, name: str, unit: str) -> dict:
    """RMSE, normalized RMSE (by the reference's range), and the largest |value - reference|
    with its time. NaN samples of either are left out; all-NaN gives NaN statistics."""
    t = np.asarray(t_s, float)
    d = np.asarray(value, float) - np.asarray(reference, float)
    ok = np.isfinite(d)
    if not ok.any():
        return {"quantity": name, "unit": unit, "n": 0, "rmse": math.nan, "nrmse": math.nan,
                "range": math.nan, "max_abs_dev": math.nan, "t_max_dev_s": math.nan,
                "max_dev_signed": math.nan}
    ref = np.asarray(reference, float)[ok]
    rmse = float(np.sqrt(np.mean(d[ok] ** 2)))
    rng = float(ref.max() - ref.min())
    i = int(np.argmax(np.abs(d[ok])))
    return {"quantity": name, "unit": unit, "n": int(ok.sum()), "rmse": rmse,
            "nrmse": rmse / rng if rng > 0 else (0.0 if rmse == 0 else math.inf), "range": rng,
            "max_abs_dev": float(abs(d[ok][i])), "t_max_dev_s": float(t[ok][i]),
            "max_dev_signed": float(d[ok][i])}


def trace_comparison(exp_meta: dict, exp: pd.DataFrame, sim: pd.DataFrame,
                     kin: KinematicsParams) -> tuple[list[dict], pd.DataFrame]:
    """Compare position, velocity and reservoir pressure of a simulated run with an experiment
    run, aligned at the command edges (on the experiment's time stamps).

    Velocity of both runs comes from the same estimator (kinematics velocity: segmented
    zero-phase low-pass + central difference), so an identical run gives exactly zero. Returns
    (rows: one deviation dict per quantity with the stroke of the largest deviation, aligned
    table t_s, x_exp_m, x_sim_m, v_exp_m_s, v_sim_m_s, p_r_exp_pa, p_r_sim_pa).
    """
    t_e = exp["t_s"].to_numpy(float)
    t_s = sim["t_s"].to_numpy(float)
    e_e = command_edges(t_e, exp["valve"].to_numpy())
    e_s = command_edges(t_s, sim["valve"].to_numpy())
    v_e = segmented_velocity(t_e, exp["x_m"].to_numpy(float), kin.velocity).v_m_s
    v_s = segmented_velocity(t_s, sim["x_m"].to_numpy(float), kin.velocity).v_m_s
    table = pd.DataFrame({"t_s": t_e})
    cols = (("x", "m", "x_m", exp["x_m"].to_numpy(float), sim["x_m"].to_numpy(float), "m"),
            ("v", "m_s", "v_m_s", v_e, v_s, "m/s"),
            ("p_r", "pa", "p_r_pa", exp["p_r_pa"].to_numpy(float), sim["p_r_pa"].to_numpy(float), "Pa"))
    rows = []
    for short, suffix, unit_name, y_e, y_s, unit in cols:
        y_al = align_at_edges(t_e, e_e, t_s, y_s, e_s)
        table[f"{short}_exp_{suffix}"] = y_e
        table[f"{short}_sim_{suffix}"] = y_al
        if short == "p_r" and exp_meta.get("exhaust") != "reservoir":
            continue
        row = deviation(t_e, y_e, y_al, name=unit_name, unit=unit)
        stroke = int(np.searchsorted(e_e, row["t_max_dev_s"], side="right")) - 1 \
            if finite(row["t_max_dev_s"]) else -1
        row["stroke_at_max_dev"] = stroke
        rows.append(row)
    return rows, table



def compare_traces(trace_rows: list[dict], key: dict, params: ValidateParams, variant: str,
                   synthetic: bool) -> list[dict]:
    """Verdict rows on normalized RMSE of position, velocity and reservoir pressure."""
    out = []
    for r in trace_rows:
        tk = {"x_m": "x_nrmse", "v_m_s": "v_nrmse", "p_r_pa": "p_r_nrmse"}[r["quantity"]]
        tol = params.tolerances[tk]
        verdict = "n/a" if not finite(r["nrmse"]) else (
            "pass" if r["nrmse"] <= tol.abs * (1 + 1e-12) else "fail")
        reason = (f"{r['quantity']}: normalized RMSE {r['nrmse']:.3g} above the allowed "
                  f"{tol.abs:.3g} ({tk}); largest deviation {r['max_dev_signed']:+.3g} "
                  f"{r['unit']} at t = {r['t_max_dev_s']:.2f} s (stroke "
                  f"{r.get('stroke_at_max_dev', -1)})" if verdict == "fail" else "")
        out.append({**r, "scenario": scenario_label(key), "tolerance": tk, "allowed": tol.abs,
                    "verdict": verdict, "reason": reason, "model_variant": variant,
                    "synthetic": synthetic})
    return out

