"""Per-rig headline values per night and drift alarms (pure: tables in, tables out).

A *night* is a label YYYY-MM-DD given to each run by the caller (the intake night of the
folder a log was taken into, or the date of the run's start). For every (source, rig_id,
night) the trend table has one row per quantity and condition:

  tau_c_p0_s        median fitted tau_c of ok step runs with p_r0 = 0, per supply [s]
  knee_gauge_pa     knee of tau_c(p_r0) from that night's step runs, per supply [Pa gauge]
  c_re              C_re of that knee (knee / supply, gauge, as the paper) [-]
  peak_v_m_s        median |peak speed| of full strokes, per experiment, exhaust, supply and
                    direction [m/s]
  strokes_to_stall  median count of full strokes before the first stalled stroke of runs
                    into the reservoir that stall, per supply [-]

Drift: the baseline of a (source, rig_id, quantity, condition) series is the median of its
first `baseline_nights` finite values; later nights get drift_rel = (value - baseline) /
|baseline| and alarm = |drift_rel| > limit_rel. Schema: TREND_COLUMNS, docs/nightly.md.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.schema import NOT_MEASURED_SOURCES, PA_PER_BAR, strokes_before_stall
from pipeline.nightly.params import NightlyParams

TREND_COLUMNS = ("night", "source", "rig_id", "synthetic", "quantity", "unit", "condition",
                 "p_s_gauge_pa", "direction", "value", "n_runs", "baseline", "drift_rel",
                 "limit_rel", "alarm", "note")
UNITS = {"tau_c_p0_s": "s", "knee_gauge_pa": "Pa gauge", "c_re": "1", "peak_v_m_s": "m/s",
         "strokes_to_stall": "strokes"}
RUN_INFO_COLUMNS = ("run_id", "night", "source", "rig_id", "experiment", "exhaust",
                    "p_s_gauge_pa")


def _truthy(series: pd.Series) -> pd.Series:
    return series.astype(str).str.strip().str.lower().isin(("true", "1", "yes"))


def _bar(p_pa: float) -> str:
    return "p_s=?" if not math.isfinite(p_pa) else f"p_s={p_pa / PA_PER_BAR:g}bar"


def _row(night, source, rig_id, quantity, condition, p_s, value, n_runs, *, direction="",
         note="") -> dict:
    return {"night": night, "source": source, "rig_id": rig_id,
            "synthetic": source in NOT_MEASURED_SOURCES, "quantity": quantity,
            "unit": UNITS[quantity], "condition": condition, "p_s_gauge_pa": float(p_s),
            "direction": direction, "value": float(value), "n_runs": int(n_runs), "note": note}


def _with_info(table: pd.DataFrame, runs_info: pd.DataFrame, keep: list[str]) -> pd.DataFrame:
    info = runs_info[list(RUN_INFO_COLUMNS)].drop_duplicates("run_id")
    drop = [c for c in RUN_INFO_COLUMNS if c != "run_id" and c in table.columns]
    return table[keep].drop(columns=[c for c in drop if c in keep]).merge(
        info, on="run_id", how="inner")


def step_trends(steps: pd.DataFrame, runs_info: pd.DataFrame, params: NightlyParams,
                knee_params, kappa: float, seed: int, memo=None) -> list[dict]:
    """tau_c at p_r0 = 0 and knee / C_re per (source, rig, night, supply) from a steps table
    (as `aircap fit` writes it). knee_params: pipeline.analysis.knee.KneeParams. memo: the
    knee curves' memo (pipeline.cache.curves; default none)."""
    from pipeline.analysis.knee import knee_table

    need = {"run_id", "p_s_gauge_pa", "p_r0_gauge_pa", "tau_c_s", "status"}
    if steps is None or steps.empty or not need <= set(steps.columns):
        return []
    cols = [c for c in steps.columns if c not in ("source", "rig_id")]
    data = _with_info(steps, runs_info, cols)
    data = data[data["p_s_gauge_pa"].notna()]
    rows = []
    for (night, source, rig_id), grp in data.groupby(["night", "source", "rig_id"], sort=True):
        ok = grp[grp["status"] == "ok"]
        p0 = ok[ok["p_r0_gauge_pa"].abs() <= params.p0_tolerance_pa]
        for p_s, g in p0.groupby("p_s_gauge_pa", sort=True):
            rows.append(_row(night, source, rig_id, "tau_c_p0_s", _bar(p_s), p_s,
                             float(np.median(g["tau_c_s"])), len(g)))
        if {"se_tau_c_s", "p_atm_pa"} <= set(grp.columns):
            knee = knee_table(grp.assign(source=source, rig_id=rig_id), knee_params, seed,
                              kappa, **({} if memo is None else {"memo": memo}))
            for rec in knee.to_dict("records"):
                ok_knee = rec["status"] == "ok"
                note = "" if ok_knee else f"{rec['status']}: {rec['reason']}"
                for q, col in (("knee_gauge_pa", "knee_gauge_pa"), ("c_re", "c_re")):
                    rows.append(_row(night, source, rig_id, q, _bar(rec["p_s_gauge_pa"]),
                                     rec["p_s_gauge_pa"], rec[col] if ok_knee else math.nan,
                                     rec["n_used"], note=note))
    return rows


def stroke_trends(strokes: pd.DataFrame, runs_info: pd.DataFrame) -> list[dict]:
    """Peak speeds and strokes to stall per (source, rig, night, ...) from a strokes table
    (as `aircap kinematics` writes it)."""
    need = {"run_id", "stroke", "direction", "full", "stalled", "peak_v_m_s"}
    if strokes is None or strokes.empty or not need <= set(strokes.columns):
        return []
    data = _with_info(strokes, runs_info, sorted(need))
    data = data.assign(full=_truthy(data["full"]), stalled=_truthy(data["stalled"]))
    rows = []
    keys = ["night", "source", "rig_id", "experiment", "exhaust", "p_s_gauge_pa"]
    for (night, source, rig_id, exp, exh, p_s), grp in data.groupby(keys, sort=True,
                                                                     dropna=False):
        cond = f"{exp}/{exh} {_bar(p_s)}"
        full = grp[grp["full"]]
        for direction, g in full.groupby("direction", sort=True):
            rows.append(_row(night, source, rig_id, "peak_v_m_s", f"{cond} {direction}", p_s,
                             float(np.median(np.abs(g["peak_v_m_s"].astype(float)))),
                             g["run_id"].nunique(), direction=str(direction)))
        if exh != "reservoir":
            continue
        counts = []
        for _, run in grp.sort_values("stroke").groupby("run_id", sort=True):
            n, stalled = strokes_before_stall(run)
            if stalled:
                counts.append(n)
        if counts:
            rows.append(_row(night, source, rig_id, "strokes_to_stall", cond, p_s,
                             float(np.median(counts)), len(counts)))
    return rows


def add_drift(table: pd.DataFrame, params: NightlyParams) -> pd.DataFrame:
    """Fill baseline, drift_rel, limit_rel, alarm (see module docstring). Returns a copy."""
    out = table.copy()
    out["baseline"] = math.nan
    out["drift_rel"] = math.nan
    out["limit_rel"] = out["quantity"].map(params.drift_limit).astype(float)
    out["alarm"] = False
    for _, grp in out.groupby(["source", "rig_id", "quantity", "condition"], sort=False):
        grp = grp.sort_values("night")
        finite = grp[np.isfinite(grp["value"].to_numpy(float))]
        nights = list(dict.fromkeys(finite["night"]))[:params.baseline_nights]
        base_rows = finite[finite["night"].isin(nights)]
        if len(nights) < params.baseline_nights or base_rows.empty:
            continue
        baseline = float(np.median(base_rows["value"]))
        out.loc[grp.index, "baseline"] = baseline
        if baseline == 0:
            continue
        later = finite.index[~finite["night"].isin(nights)]
        drift = (out.loc[later, "value"] - baseline) / abs(baseline)
        out.loc[later, "drift_rel"] = drift
        out.loc[later, "alarm"] = drift.abs() > out.loc[later, "limit_rel"]
    return out


def trend_table(runs_info: pd.DataFrame, steps: pd.DataFrame | None,
                strokes: pd.DataFrame | None, params: NightlyParams, knee_params,
                kappa: float, seed: int, memo=None) -> pd.DataFrame:
    """The whole trend table (TREND_COLUMNS), sorted by source, rig, quantity, condition, night.

    runs_info: one row per run with RUN_INFO_COLUMNS. steps / strokes may be None (that
    stage has not run): their quantities are then absent. memo: the knee curves' memo
    (step_trends).
    """
    missing = sorted(set(RUN_INFO_COLUMNS) - set(runs_info.columns))
    if missing:
        from pipeline.errors import AnalysisError

        raise AnalysisError(f"runs_info lacks column(s) {', '.join(missing)}")
    rows = step_trends(steps, runs_info, params, knee_params, kappa, seed, memo)
    rows += stroke_trends(strokes, runs_info)
    table = pd.DataFrame(rows, columns=[c for c in TREND_COLUMNS
                                        if c not in ("baseline", "drift_rel", "limit_rel",
                                                     "alarm")])
    table = add_drift(table, params)
    table = table.sort_values(["source", "rig_id", "quantity", "condition", "night"],
                              kind="stable").reset_index(drop=True)
    return table[list(TREND_COLUMNS)]
