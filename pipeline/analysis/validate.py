"""Validation: simulation against experiment and against the paper. Pure.

    from pipeline.analysis.validate import (ValidateParams, match_runs, spec_for_run,
        sim_run, trace_comparison, run_scalars, compare_variant, paper_table,
        validation_report)
    validation, metrics, plots = validation_report(runs, vp=..., kin=..., fit=..., start=...,
                                                   table1=..., table1_specs=..., reference=...)

Every function here takes run metadata (dicts of strings, pipeline/schema.py), sample tables
(t_s, x_m, p_a_pa, p_b_pa, p_r_pa, p_s_pa, valve; absolute Pa) and frozen parameter objects,
and returns data; none opens a file or reads params.yaml. Definitions: docs/validation.md.

Sources: experiment runs are source "rig" or "emulated" (SYNTHETIC: the simulator with friction
and sensor noise, never a measurement; every row computed from one carries synthetic=True);
simulated runs are source "sim".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.analysis.calibrate import (CalibrationParams, CalibrationResult, calibrate,
                                         calibration_run)
from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.velocity import segmented_velocity
from pipeline.errors import AircapError, AnalysisError, ParamsError
from pipeline.memo import Memo, content_key, no_memo
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import simulate

EXPERIMENT_SOURCES = ("rig", "emulated")
SYNTHETIC_SOURCES = ("emulated",)
SIM_SOURCE = "sim"
PA_PER_BAR = 1e5
SAMPLE_COLUMNS = ("t_s", "x_m", "p_a_pa", "p_b_pa", "p_r_pa", "p_s_pa", "valve")


# --- parameters ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Tolerance:
    """Pass if |simulation - experiment| <= abs + rel x |experiment| (units of the quantity)."""

    abs: float = 0.0
    rel: float = 0.0

    def check(self, where: str) -> None:
        for name in ("abs", "rel"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be zero or positive")

    def allowed(self, reference: float) -> float:
        return self.abs + self.rel * abs(reference)

    def verdict(self, reference: float, value: float) -> str:
        """'pass', 'fail' or 'n/a' (either side missing)."""
        if not (_finite(reference) and _finite(value)):
            return "n/a"
        return "pass" if abs(value - reference) <= self.allowed(reference) * (1 + 1e-12) else "fail"


@dataclass(frozen=True)
class WhatIfParams:
    """params.yaml `validate.whatif`: C_re predicted by the calibrated model for supplies and
    reservoir volumes that were not measured (gauge Pa, m^3; the volume is the effective one,
    hoses included)."""

    supply_gauge_pa: tuple[float, ...] = ()
    reservoir_volume_m3: tuple[float, ...] = ()
    p_r0_step_gauge_pa: float = 0.5e5     # step sweep p_r0 = 0, step, ... below the supply
    t_end_s: float = 3.0
    sample_rate_hz: float = 500.0

    def check(self, where: str) -> None:
        for v in self.supply_gauge_pa:
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.supply_gauge_pa: {v!r} must be positive")
        for v in self.reservoir_volume_m3:
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.reservoir_volume_m3: {v!r} must be positive")
        for name in ("p_r0_step_gauge_pa", "t_end_s", "sample_rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParamsError(f"{where}.{name} = {v!r} must be positive")


TOLERANCE_KEYS = ("x_nrmse", "v_nrmse", "p_r_nrmse", "peak_v_m_s", "full_strokes",
                  "rise_per_stroke_pa", "speed_fall_ratio", "tau_c_s", "c_re", "knee_gauge_pa")
PAPER_KEYS = ("speed_m_s", "pressure_bar", "count", "ratio", "time_s", "volume_m3", "parameter")


@dataclass(frozen=True)
class ValidateParams:
    """params.yaml `validate:`. Tolerances per comparison (TOLERANCE_KEYS) and per kind of paper
    number (PAPER_KEYS)."""

    model_set: str = "paper-figures"          # model variant of processed/sim, compared "before"
    match_pressure_pa: float = 2000.0         # supply and p_r0 agree within this (Pa)
    match_volume_rel: float = 0.02            # reservoir volumes agree within this fraction
    speed_drop_fraction: float = 0.05         # the speed "starts to fall" 5 % below the first strokes
    trace_max_points: int = 2000              # points per run in plots/traces.csv
    tolerances: dict[str, Tolerance] = field(default_factory=dict)
    paper: dict[str, Tolerance] = field(default_factory=dict)
    calibration: CalibrationParams = field(default_factory=CalibrationParams)
    whatif: WhatIfParams = field(default_factory=WhatIfParams)

    def check(self, where: str) -> None:
        for name, keys in (("tolerances", TOLERANCE_KEYS), ("paper", PAPER_KEYS)):
            given = getattr(self, name)
            missing = [k for k in keys if k not in given]
            unknown = [k for k in given if k not in keys]
            if missing or unknown:
                raise ParamsError(f"{where}.{name}: missing {missing or 'none'}, unknown "
                                  f"{unknown or 'none'} (expected {', '.join(keys)})")
        if not 0 < self.speed_drop_fraction < 1:
            raise ParamsError(f"{where}.speed_drop_fraction = {self.speed_drop_fraction} must "
                              f"lie in (0, 1)")
        if not (self.match_pressure_pa > 0 and self.match_volume_rel > 0):
            raise ParamsError(f"{where}: match_pressure_pa and match_volume_rel must be positive")
        if self.trace_max_points < 10:
            raise ParamsError(f"{where}.trace_max_points = {self.trace_max_points} must be >= 10")


# --- small helpers ---------------------------------------------------------------------------

def _finite(v: Any) -> bool:
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def _f(meta: dict, key: str, default: float = math.nan) -> float:
    raw = str(meta.get(key, "")).strip()
    if not raw:
        return default
    try:
        return float(raw)
    except ValueError:
        raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata {key}={raw!r} is not a "
                            f"number") from None


def is_synthetic(meta: dict) -> bool:
    """True for emulated (synthetic) runs: they must be labelled as such wherever shown."""
    return str(meta.get("source", "")) in SYNTHETIC_SOURCES


def clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, NaN/inf to None, recursively."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


# --- matching --------------------------------------------------------------------------------

def scenario_key(meta: dict) -> dict:
    """The scenario of a run: experiment, exhaust, supply (gauge Pa), p_r0 (gauge Pa; 0 for
    exhaust=atmosphere), reservoir volume (m^3, NaN for atmosphere). Raises AnalysisError."""
    exhaust = str(meta.get("exhaust", ""))
    return {
        "experiment": str(meta.get("experiment", "")), "exhaust": exhaust,
        "supply_gauge_pa": _f(meta, "supply_gauge_pa"),
        "p_r0_gauge_pa": 0.0 if exhaust == "atmosphere" else _f(meta, "reservoir_initial_gauge_pa", 0.0),
        "reservoir_volume_m3": math.nan if exhaust == "atmosphere" else _f(meta, "reservoir_volume_m3"),
    }


def same_scenario(a: dict, b: dict, params: ValidateParams) -> bool:
    """Whether two scenario keys match within the tolerances of `params`."""
    if a["experiment"] != b["experiment"] or a["exhaust"] != b["exhaust"]:
        return False
    for k in ("supply_gauge_pa", "p_r0_gauge_pa"):
        if not (_finite(a[k]) and _finite(b[k])) or abs(a[k] - b[k]) > params.match_pressure_pa:
            return False
    va, vb = a["reservoir_volume_m3"], b["reservoir_volume_m3"]
    if a["exhaust"] == "reservoir":
        if not (_finite(va) and _finite(vb)) or abs(va - vb) > params.match_volume_rel * abs(va):
            return False
    return True


def match_runs(experiments: list[dict], simulated: list[dict], params: ValidateParams,
               model_set: str | None = None) -> list[dict]:
    """Pair each experiment run's metadata with a simulated run of the same scenario.

    simulated: metadata of source=sim runs; only those of parameter set `model_set` (default
    params.model_set) count. Returns one dict per experiment run: run_id, key, sim_run_id (None
    when no simulated run matches: the caller simulates on demand), synthetic.
    """
    model_set = model_set or params.model_set
    pool = [(m, scenario_key(m)) for m in simulated
            if m.get("model_parameter_set", "") == model_set]
    out = []
    for meta in experiments:
        key = scenario_key(meta)
        hit = next((m for m, k in pool if same_scenario(key, k, params)), None)
        out.append({"run_id": meta.get("run_id", ""), "key": key,
                    "sim_run_id": hit.get("run_id") if hit else None,
                    "synthetic": is_synthetic(meta)})
    return out


def command_edges(t_s, valve) -> np.ndarray:
    """Times (s) of every change of the logged valve command (the sample where it changed)."""
    v = np.asarray(valve)
    idx = np.flatnonzero(v[1:] != v[:-1]) + 1
    return np.asarray(t_s, float)[idx]


def spec_for_run(meta: dict, samples: pd.DataFrame, *, sample_rate_hz: float | None = None) -> RunSpec:
    """The RunSpec that simulates the scenario of an experiment run (for on-demand simulation).

    Command timing from the logged valve column (first edge, and for cyclic runs the period as
    twice the median edge spacing); duration from the run's time span. Raises AnalysisError for
    a run without command edges or missing metadata.
    """
    key = scenario_key(meta)
    t = samples["t_s"].to_numpy(float)
    edges = command_edges(t, samples["valve"].to_numpy())
    if edges.size == 0:
        raise AnalysisError(f"run {meta.get('run_id', '?')}: column valve never changes; "
                            f"no command edge to simulate")
    if not _finite(key["supply_gauge_pa"]):
        raise AnalysisError(f"run {meta.get('run_id', '?')}: metadata supply_gauge_pa missing")
    period = 2.0 * float(np.median(np.diff(edges))) if edges.size > 1 else _f(meta, "period_s", 6.0)
    fs = sample_rate_hz or _f(meta, "sample_rate_hz", 0.0) or 1.0 / float(np.median(np.diff(t)))
    return RunSpec(run_id=f"ondemand_{meta.get('run_id', '')}", scenario=str(meta.get("scenario", "")),
                   experiment=key["experiment"], exhaust=key["exhaust"],
                   supply_gauge_pa=key["supply_gauge_pa"],
                   reservoir_initial_gauge_pa=key["p_r0_gauge_pa"],
                   t_end_s=float(t[-1]), period_s=period if period > 0 else 6.0,
                   t_first_edge_s=float(edges[0]), sample_rate_hz=float(fs))


def model_for_run(model: ModelParams, meta: dict) -> ModelParams:
    """`model` with the run's reservoir volume (effective, hoses included) and stroke, so an
    on-demand simulation matches the run's rig. Raises ParamsError for impossible values."""
    changes = {}
    v = _f(meta, "reservoir_volume_m3")
    if meta.get("exhaust") == "reservoir" and _finite(v) and abs(v - model.reservoir_volume_m3) > 1e-12:
        changes["Vr_m3"] = v - model.hose_volume_r_m3 if v > model.hose_volume_r_m3 else v
        if v <= model.hose_volume_r_m3:
            changes["hose_volume_r_m3"] = 0.0
    s = _f(meta, "stroke_m")
    if _finite(s) and abs(s - model.stroke_m) > 1e-12:
        changes["stroke_m"] = s
    return model.replace(**changes) if changes else model


def sim_run(model: ModelParams, spec: RunSpec, *, sample_rate_hz: float | None = None):
    """Simulate and return (meta, samples) in the normalized layout of an ingested run, with
    metadata on_demand=true. Raises ModelError if the integration fails."""
    sim = simulate(model, spec, sample_rate_hz=sample_rate_hz)
    meta = dict(sim.meta)
    meta["on_demand"] = "true"
    samples = pd.DataFrame({"t_s": sim.t_s, "x_m": sim.x_m, "p_a_pa": sim.p_a_pa,
                            "p_b_pa": sim.p_b_pa, "p_r_pa": sim.p_r_pa, "p_s_pa": sim.p_s_pa,
                            "valve": sim.valve.astype(np.int8)})
    return meta, samples


# --- traces ----------------------------------------------------------------------------------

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
            if _finite(row["t_max_dev_s"]) else -1
        row["stroke_at_max_dev"] = stroke
        rows.append(row)
    return rows, table


# --- scalars ---------------------------------------------------------------------------------

def speed_fall(strokes: pd.DataFrame, supply_gauge_pa: float, p_atm_pa: float,
               drop_fraction: float) -> dict:
    """Reservoir pressure at which the speed starts to fall: p_r at the start of the first full
    stroke whose peak speed is more than drop_fraction below the first stroke of the same
    direction. Returns p_r gauge (Pa) and its ratio to the supply (gauge/gauge, the paper's
    reading); NaN if it never falls or there is no reservoir."""
    nan = {"speed_fall_p_r_gauge_pa": math.nan, "speed_fall_ratio": math.nan}
    if strokes.empty or strokes["p_r_start_pa"].isna().all():
        return nan
    first = {}
    for rec in strokes.to_dict("records"):
        d = rec["direction"]
        if d not in first:
            first[d] = rec["peak_v_m_s"]
            continue
        if rec["peak_v_m_s"] < (1 - drop_fraction) * first[d]:
            p = float(rec["p_r_start_pa"]) - p_atm_pa
            return {"speed_fall_p_r_gauge_pa": p, "speed_fall_ratio": p / supply_gauge_pa}
    return nan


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
    p_atm = _f(meta, "p_atm_pa", 101325.0)
    out = {"run_id": meta.get("run_id", ""), "source": meta.get("source", ""),
           "synthetic": is_synthetic(meta), **key, "strokes": int(len(st))}
    for d in ("extend", "retract"):
        sel = st[st["direction"] == d].head(2)
        out[f"peak_v_{d}_m_s"] = float(sel["peak_v_m_s"].max()) if len(sel) else math.nan
    n_full = 0
    for full in st["full"]:
        if not full:
            break
        n_full += 1
    out["full_strokes_before_stop"] = n_full
    out["all_strokes_full"] = bool(len(st) and st["full"].all())
    full = st[st["full"]]
    out["rise_per_stroke_pa"] = float(full["p_r_rise_pa"].median()) \
        if len(full) and full["p_r_rise_pa"].notna().any() else math.nan
    out.update(speed_fall(full, key["supply_gauge_pa"], p_atm, drop_fraction))
    after = st.iloc[n_full:]
    stroke_m = _f(meta, "stroke_m", 0.35)
    out["moving_strokes_after_stop"] = int((after["travel_m"].abs() > 0.01 * stroke_m).sum())
    out["stick_slip_events"] = int(rk.summary["stick_slip_events"])
    p_r = samples["p_r_pa"].to_numpy(float)
    out["p_r_final_gauge_pa"] = float(np.nanmedian(p_r[-max(1, p_r.size // 50):])) - p_atm \
        if np.isfinite(p_r).any() else math.nan
    t = samples["t_s"].to_numpy(float)
    out["p_r_at_8s_gauge_pa"] = float(np.interp(8.0, t, p_r)) - p_atm \
        if np.isfinite(p_r).any() and t[-1] >= 8.0 else math.nan
    # time of the first stroke that is not full (the stop)
    out["stop_time_s"] = float(st["t_start_s"].iloc[n_full]) if n_full < len(st) else math.nan
    return cyclic_extras(out, st, drop_fraction, kin.stick_slip.threshold_m_s)


SCALAR_TOLERANCE = {"peak_v_extend_m_s": "peak_v_m_s", "peak_v_retract_m_s": "peak_v_m_s",
                    "full_strokes_before_stop": "full_strokes",
                    "rise_per_stroke_pa": "rise_per_stroke_pa",
                    "speed_fall_ratio": "speed_fall_ratio"}


def compare(quantity: str, scenario: str, experiment: float, simulation: float, tol: Tolerance,
            tol_key: str, *, variant: str, synthetic: bool, unit: str, note: str = "") -> dict:
    """One comparison row with its verdict."""
    return {"quantity": quantity, "scenario": scenario, "unit": unit, "experiment": experiment,
            "simulation": simulation,
            "difference": (simulation - experiment) if _finite(experiment) and _finite(simulation) else math.nan,
            "tolerance": tol_key, "allowed": tol.allowed(experiment) if _finite(experiment) else math.nan,
            "verdict": tol.verdict(experiment, simulation), "model_variant": variant,
            "synthetic": synthetic, "note": note}


def scenario_label(key: dict) -> str:
    s = f"{key['experiment']}-{key['exhaust']} ps{key['supply_gauge_pa'] / PA_PER_BAR:g}bar"
    if key["exhaust"] == "reservoir" and key["experiment"] == "step":
        s += f" pr0{key['p_r0_gauge_pa'] / PA_PER_BAR:g}bar"
    return s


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


def compare_traces(trace_rows: list[dict], key: dict, params: ValidateParams, variant: str,
                   synthetic: bool) -> list[dict]:
    """Verdict rows on normalized RMSE of position, velocity and reservoir pressure."""
    out = []
    for r in trace_rows:
        tk = {"x_m": "x_nrmse", "v_m_s": "v_nrmse", "p_r_pa": "p_r_nrmse"}[r["quantity"]]
        tol = params.tolerances[tk]
        verdict = "n/a" if not _finite(r["nrmse"]) else (
            "pass" if r["nrmse"] <= tol.abs * (1 + 1e-12) else "fail")
        out.append({**r, "scenario": scenario_label(key), "tolerance": tk, "allowed": tol.abs,
                    "verdict": verdict, "model_variant": variant, "synthetic": synthetic})
    return out


def compare_steps(exp_steps: pd.DataFrame, sim_steps: pd.DataFrame, params: ValidateParams,
                  variant: str) -> list[dict]:
    """tau_c per step run: experiment row paired with the simulated row of the same supply and
    p_r0 (both as `fit_step_run` returns them). Runs whose fit is not ok on either side are
    compared as n/a with the status in the note."""
    rows = []
    tol = params.tolerances["tau_c_s"]
    for rec in exp_steps.to_dict("records"):
        m = sim_steps[(abs(sim_steps["p_s_gauge_pa"] - rec["p_s_gauge_pa"]) <= params.match_pressure_pa)
                      & (abs(sim_steps["p_r0_gauge_pa"] - rec["p_r0_gauge_pa"]) <= params.match_pressure_pa)]
        s = m.iloc[0].to_dict() if len(m) else {}
        e_tau = rec["tau_c_s"] if rec.get("status") == "ok" else math.nan
        s_tau = s.get("tau_c_s", math.nan) if s.get("status") == "ok" else math.nan
        note = "" if (rec.get("status") == "ok" and s.get("status") == "ok") else \
            f"experiment {rec.get('status')}, simulation {s.get('status', 'missing')}"
        label = f"step-reservoir ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar pr0{rec['p_r0_gauge_pa'] / PA_PER_BAR:g}bar"
        rows.append(compare("tau_c_s", label, e_tau, s_tau, tol, "tau_c_s", variant=variant,
                            synthetic=str(rec.get("source", "")) in SYNTHETIC_SOURCES,
                            unit="s", note=note))
    return rows


def compare_knees(exp_knee: pd.DataFrame, sim_knee: pd.DataFrame, params: ValidateParams,
                  variant: str) -> list[dict]:
    """Knee (gauge Pa) and C_re per supply pressure, experiment against simulation (rows as
    `knee_table` returns them); a supply without a knee on either side is n/a with the status."""
    rows = []
    for rec in exp_knee.to_dict("records"):
        m = sim_knee[abs(sim_knee["p_s_gauge_pa"] - rec["p_s_gauge_pa"]) <= params.match_pressure_pa]
        s = m.iloc[0].to_dict() if len(m) else {}
        note = f"experiment {rec.get('status')}: {rec.get('reason', '')}; simulation " \
               f"{s.get('status', 'missing')}: {s.get('reason', '')}"
        label = f"step-reservoir ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar"
        synth = str(rec.get("source", "")) in SYNTHETIC_SOURCES
        for q, tk, unit in (("knee_gauge_pa", "knee_gauge_pa", "Pa"), ("c_re", "c_re", "-")):
            rows.append(compare(q, label, float(rec.get(q, math.nan)), float(s.get(q, math.nan)),
                                params.tolerances[tk], tk, variant=variant, synthetic=synth,
                                unit=unit, note=note))
    return rows


# --- the paper table -------------------------------------------------------------------------

def _paper_row(key: str, quote_kind: str, paper: Any, sim: Any, exp: Any, tol: Tolerance | None,
               *, sim_variant: str, synthetic: bool, note: str = "", sim_table1: Any = None) -> dict:
    def verdict(v):
        if isinstance(paper, bool) or isinstance(v, bool):
            if v is None or (isinstance(v, float) and math.isnan(v)):
                return "n/a"
            return "pass" if bool(v) == bool(paper) else "fail"
        if isinstance(paper, (list, tuple)) and len(paper) == 2 and all(_finite(p) for p in paper):
            if not _finite(v):
                return "n/a"
            lo, hi = min(paper), max(paper)
            a = tol.allowed(hi) if tol else 0.0
            return "pass" if lo - a <= v <= hi + a else "fail"
        if tol is None or not (_finite(paper) and _finite(v)):
            return "n/a"
        return tol.verdict(float(paper), float(v))
    return {"key": key, "kind": quote_kind, "paper": paper, "simulation": sim,
            "simulation_table1": sim_table1, "experiment": exp,
            "verdict_simulation": verdict(sim), "verdict_simulation_table1": verdict(sim_table1),
            "verdict_experiment": verdict(exp),
            "allowed": tol.allowed(paper if _finite(paper) else 0.0) if tol and not isinstance(paper, (bool, list, str)) else (tol.abs if tol else None),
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
            return pr / ps if _finite(pr) and _finite(ps) else math.nan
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


def cyclic_extras(scalars: dict, strokes: pd.DataFrame, drop_fraction: float,
                  threshold_m_s: float) -> dict:
    """Add speed_fall_time_s and speed_constant (peaks within drop_fraction of their
    direction's mean over all full strokes) to a run_scalars dict; returns a new dict."""
    out = dict(scalars)
    out["threshold_m_s"] = threshold_m_s
    full = strokes[strokes["full"]]
    const = True
    for d in ("extend", "retract"):
        pk = full.loc[full["direction"] == d, "peak_v_m_s"].to_numpy(float)
        if pk.size and np.any(np.abs(pk - pk.mean()) > drop_fraction * pk.mean()):
            const = False
    out["speed_constant"] = bool(len(full)) and const
    t_fall = math.nan
    first = {}
    for rec in full.to_dict("records"):
        d = rec["direction"]
        if d not in first:
            first[d] = rec["peak_v_m_s"]
        elif rec["peak_v_m_s"] < (1 - drop_fraction) * first[d]:
            t_fall = float(rec["t_start_s"])
            break
    if not math.isfinite(t_fall) and out.get("exhaust") == "reservoir" and len(full) < len(strokes):
        t_fall = float(strokes["t_start_s"].iloc[len(full)]) if len(full) < len(strokes) else math.nan
    out["speed_fall_time_s"] = t_fall
    return out


# --- the whole validation of one set of runs ------------------------------------------------

@dataclass(frozen=True)
class Run:
    """One normalized run: metadata (strings) and its sample table."""

    meta: dict
    samples: pd.DataFrame


def _steps_table(runs: list[Run], step_params) -> pd.DataFrame:
    from pipeline.analysis.stepfit import fit_step_run
    rows = [fit_step_run(r.meta, r.samples, step_params) for r in runs]
    return pd.DataFrame(rows)


def _knees(steps: pd.DataFrame, fit) -> pd.DataFrame:
    from pipeline.analysis.knee import knee_table
    if steps.empty:
        return pd.DataFrame(columns=["p_s_gauge_pa", "status", "c_re", "knee_gauge_pa"])
    return knee_table(steps, fit.knee, fit.knee.seed, fit.kappa)


@dataclass(frozen=True)
class OnDemand:
    """A partner to simulate: the experiment run's scenario with model_for_run(model, meta)."""

    model: ModelParams


def _decimated(table: pd.DataFrame, max_points: int) -> pd.DataFrame:
    """Every k-th row, k = ceil(rows / max_points): what the trace plots keep (idempotent)."""
    step = max(1, math.ceil(len(table) / max_points))
    return table.iloc[::step].reset_index(drop=True) if step > 1 else table


def _pair_results(e_meta: dict, e_samples: pd.DataFrame, s_meta: dict, s_samples: pd.DataFrame,
                  *, drop_fraction: float, kin: KinematicsParams, step_params,
                  trace_max_points: int) -> dict:
    rows, table = trace_comparison(e_meta, e_samples, s_samples, kin)
    out = {"partner_meta": dict(s_meta), "rows": rows,
           "table": _decimated(table, trace_max_points), "scalars": None, "fits": None}
    del table
    if scenario_key(e_meta)["experiment"] == "cyclic":
        out["scalars"] = (run_scalars(e_meta, e_samples, kin, drop_fraction),
                          run_scalars(s_meta, s_samples, kin, drop_fraction))
    else:
        from pipeline.analysis.stepfit import fit_step_run
        out["fits"] = (fit_step_run(e_meta, e_samples, step_params),
                       fit_step_run(s_meta, s_samples, step_params))
    return out


def pair_work(task: tuple, *, drop_fraction: float, kin: KinematicsParams, step_params,
              trace_max_points: int, memo: Memo) -> dict:
    """The per-run work of one experiment run and its partner (a run, or OnDemand: simulated
    here from the experiment's spec): trace comparison (with the aligned traces decimated as
    the plots use them), cyclic-run scalars or step fits.

    task = (experiment run, partner). A top-level function of picklable arguments, so that
    compare_variant can hand pairs to worker processes. Through `memo` as one entry per pair,
    keyed by the experiment run's content and the partner's: its content, or for OnDemand the
    model and spec it is simulated from, so that a known pair costs no simulation and the
    cache holds no samples (only results: rows, scalars, fits, a decimated table). Returns
    {"partner_meta", "rows", "table", "scalars": (exp, sim) or None, "fits": (exp row, sim row)
    or None, "error": None or the AircapError text, "memo": (hits, misses) of this pair}."""
    e, partner = task
    # a memo that counts is copied, so that the counts of this pair come back (also from a
    # worker process) and the caller adds them up
    memo = memo.worker_copy() if hasattr(memo, "worker_copy") else memo
    try:
        e_samples = e.samples                                 # read once here
        de = content_key(e.meta, e_samples)
        if isinstance(partner, OnDemand):
            model = model_for_run(partner.model, e.meta)
            spec = spec_for_run(e.meta, e_samples)
            ds = content_key("simulated on demand", model, spec)

            def partner_data():
                return sim_run(model, spec)
        else:
            s_samples = partner.samples
            ds = content_key(partner.meta, s_samples)

            def partner_data():
                return partner.meta, s_samples
        params = (drop_fraction, kin, step_params, trace_max_points)

        def compute():
            s_meta, s_samples = partner_data()
            return _pair_results(e.meta, e_samples, s_meta, s_samples, drop_fraction=drop_fraction,
                                 kin=kin, step_params=step_params,
                                 trace_max_points=trace_max_points)
        out = dict(memo("pair", (de, ds, params), compute))
        out["error"] = None
    except AircapError as exc:
        out = {"error": str(exc)}
    out["memo"] = (dict(getattr(memo, "hits", {})), dict(getattr(memo, "misses", {})))
    return out


def compare_variant(exps: list, partners, *, params: ValidateParams,
                    kin: KinematicsParams, fit, variant: str, memo: Memo = no_memo,
                    keep_aligned=None, mapper=map) -> dict:
    """All comparisons of experiment runs `exps` against their simulated partners.

    partners: a list, same order as exps, of runs or OnDemand (simulate the experiment's
    scenario with that model); a partner that cannot be simulated (AircapError) puts its run
    in "skipped". The per-run work (pair_work) goes through `mapper` (map, or a process pool's
    map: the pairs are independent), and each pair is let go after its results are taken, so
    memory holds about one pair per worker: the aligned trace tables, decimated to at most
    params.trace_max_points rows as the plots use them, are kept only for run ids in
    `keep_aligned` (None: all). fit: FitParams of pipeline.stages.fit (step fits and knee).
    memo: caches the per-run work (pipeline.memo).
    Returns {"traces": rows, "scalars": rows, "steps": rows, "knees": rows, "exp_steps":
    DataFrame, "sim_steps": DataFrame, "exp_knee": DataFrame, "sim_knee": DataFrame,
    "aligned": {run_id: DataFrame}, "exp_scalars": {run_id: dict}, "sim_scalars": {run_id:
    dict}, "used": experiment runs compared, "skipped": [{run_id, reason}],
    "partner_meta": {run_id: metadata of its partner}}."""
    import functools

    work = functools.partial(pair_work, drop_fraction=params.speed_drop_fraction, kin=kin,
                             step_params=fit.step, trace_max_points=params.trace_max_points,
                             memo=memo)
    traces, scalars, aligned, es, ss, used, skipped = [], [], {}, {}, {}, [], []
    step_e, step_s, partner_meta = [], [], {}
    for e, res in zip(exps, mapper(work, zip(exps, partners))):
        for counts, into in zip(res["memo"], (getattr(memo, "hits", None),
                                              getattr(memo, "misses", None))):
            if into is not None:
                for k, v in counts.items():
                    into[k] = into.get(k, 0) + v
        rid = e.meta.get("run_id", "")
        if res["error"] is not None:
            skipped.append({"run_id": rid, "reason": res["error"]})
            continue
        used.append(e)
        sm = res["partner_meta"]
        partner_meta[rid] = sm
        key = scenario_key(e.meta)
        rows = [dict(r) for r in res["rows"]]
        for r in rows:
            r["run_id"] = rid
            r["sim_run_id"] = sm.get("run_id", "")
        traces += compare_traces(rows, key, params, variant, is_synthetic(e.meta))
        if keep_aligned is None or rid in keep_aligned:
            aligned[rid] = res["table"]
        if res["scalars"] is not None:
            a, b = (dict(x) for x in res["scalars"])
            es[a["run_id"]], ss[a["run_id"]] = a, b
            for row in compare_scalars(a, b, params, variant):
                row["run_id"] = a["run_id"]
                scalars.append(row)
        if res["fits"] is not None:
            step_e.append(dict(res["fits"][0]))
            step_s.append(dict(res["fits"][1]))
    exp_steps, sim_steps = pd.DataFrame(step_e), pd.DataFrame(step_s)
    if len(sim_steps):
        sim_steps["source"] = SIM_SOURCE       # one curve per side, whatever the partner run
        sim_steps["rig_id"] = variant
    steps = compare_steps(exp_steps, sim_steps, params, variant) if len(exp_steps) else []
    exp_knee, sim_knee = _knees(exp_steps, fit), _knees(sim_steps, fit)
    knees = compare_knees(exp_knee, sim_knee, params, variant) if len(exp_knee) else []
    return {"traces": traces, "scalars": scalars, "steps": steps, "knees": knees,
            "exp_steps": exp_steps, "sim_steps": sim_steps, "exp_knee": exp_knee,
            "sim_knee": sim_knee, "aligned": aligned, "exp_scalars": es, "sim_scalars": ss,
            "used": used, "skipped": skipped, "partner_meta": partner_meta}


def verdict_counts(rows: list[dict], key: str = "verdict") -> dict:
    out = {"pass": 0, "fail": 0, "n/a": 0}
    for r in rows:
        v = r.get(key)
        out[v if v in out else "n/a"] += 1
    return out


def whatif_c_re(model: ModelParams, whatif: WhatIfParams, fit, *, measured_supply_gauge_pa:
                tuple[float, ...], measured_volume_m3: float) -> list[dict]:
    """C_re predicted by `model` for each (supply, effective reservoir volume) of the what-if
    grid, plus each grid supply at the measured volume and each grid volume at the measured
    supplies. Step sweep p_r0 = 0, step, ... below the supply; noise-free simulation; step fits
    and knee as the fit stage does them. Rows: p_s_gauge_pa, reservoir_volume_m3, c_re, c_re_lo,
    c_re_hi, knee_gauge_pa, status, reason, measured (whether both were measured)."""
    supplies = sorted(set(whatif.supply_gauge_pa) | set(measured_supply_gauge_pa))
    volumes = sorted(set(whatif.reservoir_volume_m3) | {measured_volume_m3})
    rows = []
    for ps in supplies:
        for vr in volumes:
            if ps not in whatif.supply_gauge_pa and vr not in whatif.reservoir_volume_m3:
                continue   # measured conditions: compared above, not predicted here
            m = model.replace(Vr_m3=max(vr - model.hose_volume_r_m3, 1e-9)) \
                if vr > model.hose_volume_r_m3 else model.replace(Vr_m3=vr, hose_volume_r_m3=0.0)
            levels = np.arange(0.0, ps, whatif.p_r0_step_gauge_pa)
            runs = []
            for pr0 in levels:
                spec = RunSpec(run_id=f"whatif_ps{ps / PA_PER_BAR:g}_v{vr * 1e3:g}L_pr{pr0 / PA_PER_BAR:g}",
                               scenario="whatif", experiment="step", exhaust="reservoir",
                               supply_gauge_pa=float(ps), reservoir_initial_gauge_pa=float(pr0),
                               t_end_s=whatif.t_end_s, sample_rate_hz=whatif.sample_rate_hz)
                meta, samples = sim_run(m, spec)
                runs.append(Run(meta, samples))
            steps = _steps_table(runs, fit.step)
            steps["source"] = SIM_SOURCE
            steps["rig_id"] = "whatif"
            k = _knees(steps, fit)
            r = k.iloc[0].to_dict() if len(k) else {"status": "no_data", "reason": "no runs"}
            rows.append({"p_s_gauge_pa": float(ps), "reservoir_volume_m3": float(vr),
                         "c_re": r.get("c_re", math.nan), "c_re_lo": r.get("c_re_lo", math.nan),
                         "c_re_hi": r.get("c_re_hi", math.nan),
                         "knee_gauge_pa": r.get("knee_gauge_pa", math.nan),
                         "status": r.get("status"), "reason": r.get("reason", ""),
                         "n_levels": int(levels.size), "model": model.name})
    return rows


# --- the report: everything of one validation run ------------------------------------------

def _rows(df: pd.DataFrame, cols: list[str]) -> list[dict]:
    return [] if df is None or df.empty else df[[c for c in cols if c in df.columns]].to_dict("records")


def _longest(runs: list[Run]) -> list[Run]:
    """One run per scenario key: the longest in time (a truncated copy drops out)."""
    best: dict = {}

    def span(r: Run) -> float:
        t = r.samples["t_s"].to_numpy(float)
        return float(t[-1] - t[0]) if t.size else 0.0
    for r in runs:
        k = tuple(str(v) for v in scenario_key(r.meta).values())
        if k not in best or span(r) > span(best[k]):
            best[k] = r
    return list(best.values())


def _five_bar_cyclic(runs: list[Run], scalars: dict, exhaust: str) -> dict:
    for r in runs:
        k = scenario_key(r.meta)
        if k["experiment"] == "cyclic" and k["exhaust"] == exhaust and abs(k["supply_gauge_pa"] - 5e5) < 2e3:
            rid = r.meta.get("run_id", "")
            if rid in scalars:
                return scalars[rid]
    return {}


def validation_report(runs: list[Run], *, vp: ValidateParams, kin: KinematicsParams, fit,
                      start: ModelParams, table1: ModelParams, table1_specs: dict,
                      reference: dict, memo: Memo = no_memo, mapper=map
                      ) -> tuple[dict, dict, dict]:
    """The whole validation of one set of runs: matching (simulating on demand), comparisons
    with `start` (the model_set, "before"), calibration, comparisons with the calibrated model
    ("after"), the paper table (with `table1` simulated for `table1_specs` = {"atmosphere":
    RunSpec, "reservoir": RunSpec}), the what-if table.

    fit: FitParams of pipeline.stages.fit. Returns (validation dict, metrics dict, plot tables
    {file name: DataFrame}), JSON-safe (NaN -> None). Raises AnalysisError if the calibration
    has nothing to fit; runs that cannot be compared are listed in validation["skipped"].

    memo: where the per-run work (simulations, trace comparisons, scalars, step fits) and the
    calibration are cached by content (pipeline.memo; default: nothing cached). mapper: how
    the independent per-run pairs are worked (map, or a process pool's map, for
    pipeline.stages.validate's `parallel:` block). The result is the same either way.
    """
    exps = [r for r in runs if r.meta.get("source") in EXPERIMENT_SOURCES]
    sims = [r for r in runs if r.meta.get("source") == SIM_SOURCE]
    by_id = {r.meta.get("run_id"): r for r in sims}
    matches = match_runs([r.meta for r in exps], [r.meta for r in sims], vp)
    # the aligned traces are kept for the plots only: the longest cyclic run per scenario
    plotted = {e.meta.get("run_id", "") for e in
               _longest([e for e in exps if e.meta.get("experiment") == "cyclic"])}
    partners = [by_id[m["sim_run_id"]] if m["sim_run_id"] else OnDemand(start) for m in matches]
    before = compare_variant(exps, partners, params=vp, kin=kin, fit=fit,
                             variant=vp.model_set, memo=memo, keep_aligned=plotted,
                             mapper=mapper)
    for e, m in zip(exps, matches):
        if m["sim_run_id"]:
            m["on_demand"] = False
        else:                                     # None: the simulation failed (skipped)
            pm = before["partner_meta"].get(e.meta.get("run_id", ""))
            m["on_demand"] = None if pm is None else True
            m["sim_run_id"] = None if pm is None else pm["run_id"]
    used, skipped = before["used"], list(before["skipped"])

    # calibration on the selected experiment runs (one per scenario)
    cp = vp.calibration
    sel = [e for e in used if e.meta.get("experiment") in cp.experiments
           or (e.meta.get("experiment") == "step"
               and any(abs(scenario_key(e.meta)["p_r0_gauge_pa"] - p) < vp.match_pressure_pa
                       for p in cp.step_p_r0_gauge_pa))]
    sel = _longest(sel)
    cal_runs = [calibration_run(e.meta, e.samples, spec_for_run(e.meta, e.samples),
                                cp.sample_rate_hz, cp.max_duration_s) for e in sel]
    if cal_runs:
        cal_start = model_for_run(start, sel[0].meta)
        cal = memo("calibrate", (cal_start, cal_runs, cp),
                   lambda: calibrate(cal_start, cal_runs, cp))
    else:
        # a night (or folder) without the runs calibration uses: validate against the start
        # model and say so, instead of failing the whole pipeline
        cal = CalibrationResult(
            model=start, start_model=start, estimates=[], correlation={},
            rms_before=math.nan, rms_after=math.nan, n_points=0, nfev=0, success=False,
            message=("not calibrated: no experiment run of the kinds calibration uses "
                     f"(experiments {list(cp.experiments)}, step presets "
                     f"{list(cp.step_p_r0_gauge_pa)} Pa); the start model is compared instead"),
            runs=(), synthetic=False, seconds=0.0)
    after = compare_variant(used, [OnDemand(cal.model)] * len(used), params=vp, kin=kin,
                            fit=fit, variant=cal.model.name, memo=memo, keep_aligned=plotted,
                            mapper=mapper)
    skipped += [dict(s, reason=f"calibrated model: {s['reason']}") for s in after["skipped"]]

    # the paper table: 5 bar cyclic runs of the start model, of table1 (on demand) and experiment
    t1 = {}
    for ex in ("atmosphere", "reservoir"):
        meta, samples = memo("sim_run", (table1, table1_specs[ex]),
                             lambda ex=ex: sim_run(table1, table1_specs[ex]))
        t1[ex] = run_scalars(meta, samples, kin, vp.speed_drop_fraction)
    exp_long = _longest([e for e in used if e.meta.get("experiment") == "cyclic"])
    sim_s = {ex: _five_bar_cyclic(exp_long, before["sim_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    exp_s = {ex: _five_bar_cyclic(exp_long, before["exp_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    cal_s = {ex: _five_bar_cyclic(exp_long, after["sim_scalars"], ex) for ex in ("atmosphere", "reservoir")}
    synthetic = any(is_synthetic(e.meta) for e in used)

    def levels(steps):
        if steps is None or steps.empty:
            return ([], [])
        return (sorted({round(v / PA_PER_BAR, 3) for v in steps["p_r0_gauge_pa"]}),
                sorted({round(v / PA_PER_BAR, 3) for v in steps["p_s_gauge_pa"]}))
    paper = paper_table(reference, sim=sim_s, sim_table1=t1, exp=exp_s,
                        knees={"simulation": before["sim_knee"], "experiment": before["exp_knee"]},
                        steps_levels={"simulation": levels(before["sim_steps"]),
                                      "experiment": levels(before["exp_steps"])},
                        table1=table1, params=vp, sim_variant=vp.model_set,
                        exp_synthetic=synthetic)
    paper_cal = paper_table(reference, sim=cal_s, sim_table1=t1, exp=exp_s,
                            knees={"simulation": after["sim_knee"], "experiment": after["exp_knee"]},
                            steps_levels={"simulation": levels(after["sim_steps"]),
                                          "experiment": levels(after["exp_steps"])},
                            table1=table1, params=vp, sim_variant=cal.model.name,
                            exp_synthetic=synthetic)
    measured_supplies = tuple(sorted({float(v) for v in before["exp_steps"]["p_s_gauge_pa"]})) \
        if len(before["exp_steps"]) else ()
    vol = next((float(e.meta.get("reservoir_volume_m3")) for e in used
                if e.meta.get("exhaust") == "reservoir" and e.meta.get("reservoir_volume_m3")),
               cal.model.reservoir_volume_m3)
    whatif = memo("whatif_c_re", (cal.model, vp.whatif, fit, measured_supplies, vol),
                  lambda: whatif_c_re(cal.model, vp.whatif, fit,
                                      measured_supply_gauge_pa=measured_supplies,
                                      measured_volume_m3=vol))

    def section(res: dict) -> dict:
        rows = res["traces"] + res["scalars"] + res["steps"] + res["knees"]
        return {"counts": verdict_counts(rows), "traces": res["traces"], "scalars": res["scalars"],
                "tau_c": res["steps"], "knee": res["knees"],
                "experiment_knee": _rows(res["exp_knee"], ["source", "p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"]),
                "simulation_knee": _rows(res["sim_knee"], ["p_s_gauge_pa", "status", "reason", "knee_gauge_pa", "c_re", "c_re_lo", "c_re_hi"])}
    sec_before, sec_after = section(before), section(after)
    validation = {
        "synthetic": synthetic,
        "synthetic_note": ("experiment runs of source emulated are SYNTHETIC (simulator + sensor "
                           "noise), not measurements" if synthetic else ""),
        "model_variant_before": vp.model_set, "model_variant_after": cal.model.name,
        "matches": matches, "skipped": skipped,
        "comparisons": {"before": sec_before, "after": sec_after},
        "paper": {"before": paper, "after": paper_cal,
                  "counts_before": {k: verdict_counts(paper, f"verdict_{k}") for k in ("simulation", "simulation_table1", "experiment")},
                  "counts_after": {k: verdict_counts(paper_cal, f"verdict_{k}") for k in ("simulation", "experiment")}},
        "calibration": {**cal.summary(), "static_over_coulomb": cp.static_over_coulomb,
                        "effective_reservoir_volume_m3": cal.model.reservoir_volume_m3,
                        "channels": list(cp.channels), "sample_rate_hz": cp.sample_rate_hz},
        "whatif": whatif,
    }
    metrics = _metrics(validation, before, after, cal)
    plots = _plots(before, after, used, vp, cal.model.name)
    return clean(validation), clean(metrics), plots


def _metrics(v: dict, before: dict, after: dict, cal) -> dict:
    def nrmse(res, exhaust):
        vals = [r["nrmse"] for r in res["traces"] if r["quantity"] == "x_m" and f"cyclic-{exhaust}" in r["scenario"]]
        return float(np.nanmax(vals)) if vals else math.nan
    m = {"synthetic": v["synthetic"],
         "before": {**v["comparisons"]["before"]["counts"],
                    "x_nrmse_cyclic_reservoir": nrmse(before, "reservoir"),
                    "x_nrmse_cyclic_atmosphere": nrmse(before, "atmosphere")},
         "after": {**v["comparisons"]["after"]["counts"],
                   "x_nrmse_cyclic_reservoir": nrmse(after, "reservoir"),
                   "x_nrmse_cyclic_atmosphere": nrmse(after, "atmosphere")},
         "paper_simulation": v["paper"]["counts_before"]["simulation"],
         "paper_experiment": v["paper"]["counts_before"]["experiment"],
         "calibration": {"rms_scaled_before": cal.rms_before, "rms_scaled_after": cal.rms_after,
                         "nfev": cal.nfev, "success": cal.success,
                         **{e["name"]: e["value"] for e in cal.estimates},
                         "identifiable": sum(e["identifiable"] for e in cal.estimates)}}
    for tag, tab in (("experiment", before["exp_knee"]), ("simulation", before["sim_knee"]),
                     ("calibrated", after["sim_knee"])):
        if tab is not None and len(tab):
            for rec in tab.to_dict("records"):
                m.setdefault("c_re", {})[f"{tag}_ps{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar"] = rec.get("c_re")
    return m


def _plots(before, after, exps, vp, cal_name) -> dict:
    rows = []
    for tag, short, steps in (("experiment", "experiment", before["exp_steps"]),
                              (f"sim {vp.model_set}", "simulation", before["sim_steps"]),
                              (f"sim {cal_name}", "calibrated", after["sim_steps"])):
        if steps is None or steps.empty:
            continue
        for rec in steps.to_dict("records"):
            synth = tag == "experiment" and str(rec.get("source")) == "emulated"
            rows.append({"p_r0_gauge_bar": rec["p_r0_gauge_pa"] / PA_PER_BAR,
                         "tau_c_s": rec["tau_c_s"] if rec.get("status") == "ok" else math.nan,
                         "source": tag + (" (SYNTHETIC)" if synth else ""),
                         "supply_gauge_bar": rec["p_s_gauge_pa"] / PA_PER_BAR,
                         "series": f"{short}_{rec['p_s_gauge_pa'] / PA_PER_BAR:g}bar",
                         "status": rec.get("status")})
    tau = pd.DataFrame(rows)
    wide = pd.DataFrame()
    if len(tau):
        wide = tau.pivot_table(index="p_r0_gauge_bar", columns="series", values="tau_c_s",
                               aggfunc="first").reset_index()
        wide.columns.name = None
    traces = {}
    for e in _longest([e for e in exps if e.meta.get("experiment") == "cyclic"]):
        rid = e.meta.get("run_id", "")
        a, b = before["aligned"].get(rid), after["aligned"].get(rid)
        if a is None:
            continue
        step = max(1, math.ceil(len(a) / vp.trace_max_points))
        sub = a.iloc[::step]
        subb = b.iloc[::step] if b is not None else None
        ex = scenario_key(e.meta)["exhaust"]
        p_atm = float(e.meta.get("p_atm_pa") or 101325.0)   # gauge for the plot, as the rig shows
        traces[f"traces_{ex}.csv"] = pd.DataFrame({
            "t_s": sub["t_s"].to_numpy(), "run": rid + (" (SYNTHETIC)" if is_synthetic(e.meta) else ""),
            "x_exp_m": sub["x_exp_m"].to_numpy(), "x_sim_m": sub["x_sim_m"].to_numpy(),
            "x_cal_m": subb["x_sim_m"].to_numpy() if subb is not None else np.nan,
            "p_r_exp_bar": (sub["p_r_exp_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_sim_bar": (sub["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR,
            "p_r_cal_bar": ((subb["p_r_sim_pa"].to_numpy() - p_atm) / PA_PER_BAR) if subb is not None else np.nan,
        })
    return {"tau_c.csv": tau, "tau_c_by_series.csv": wide, **traces}
