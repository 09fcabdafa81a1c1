"""The decision the engineer came for, per rig and supply pressure: the reservoir pressure at
which to stop capturing, the share of the supplied air's exergy then stored in the reservoir,
a check that a run stopped there keeps its speed, and the what-if table of C_re against
reservoir volume and supply path area (calibrated model).

Exergy relative to the atmosphere (p0 = the run's ambient pressure, T0 = the model's
temperature; the model's chambers and reservoir are isothermal at T0):
- air of pressure p in a volume V (closed): X = p V [ln(p / p0) + p0 / p - 1];
- supplied air (flow at p_s, T0): e = R T0 ln(p_s / p0) per kg.
Stored share = (X_r(t_stop) - X_r(0)) / (e x supplied mass up to t_stop); it cannot exceed 1
when the mass balance holds (the balance is reported as a check with its tolerance).
"""
from __future__ import annotations

import dataclasses
import math
import numpy as np
import pandas as pd

from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.validate.common import Run, finite
from pipeline.analysis.validate.matching import sim_run
from pipeline.analysis.validate.pairs import knees, steps_table
from pipeline.analysis.validate.params import DecisionParams
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import simulate
from pipeline.schema import PA_PER_BAR, SIM_SOURCE


def closed_exergy_j(p_abs_pa, volume_m3: float, p0_pa: float):
    """Exergy (J) of air at p_abs_pa in volume_m3, at ambient temperature, relative to p0."""
    p = np.asarray(p_abs_pa, float)
    return p * volume_m3 * (np.log(p / p0_pa) + p0_pa / p - 1.0)


def flow_exergy_j_kg(p_abs_pa: float, p0_pa: float, r_j_kgk: float, t_k: float) -> float:
    """Specific exergy (J/kg) of air supplied at p_abs_pa and ambient temperature."""
    return r_j_kgk * t_k * math.log(p_abs_pa / p0_pa)


def stop_pressure(knee_row: dict | None, cyclic: dict | None) -> dict:
    """Where to stop capturing (gauge Pa) and its interval: the knee of the step sweep when it
    was measured (its interval), else the cyclic run's speed drop (between the start pressures
    of the last stroke that kept its speed and the first that did not)."""
    if knee_row is not None and knee_row.get("status") == "ok":
        return {"stop_gauge_pa": float(knee_row["knee_gauge_pa"]),
                "stop_lo_gauge_pa": float(knee_row.get("knee_lo_gauge_pa", math.nan)),
                "stop_hi_gauge_pa": float(knee_row.get("knee_hi_gauge_pa", math.nan)),
                "stop_source": "knee of tau_c(p_r0) (step sweep)"}
    if cyclic and finite(cyclic.get("speed_fall_p_r_gauge_pa")):
        p, lo = float(cyclic["speed_fall_p_r_gauge_pa"]), cyclic.get("speed_fall_p_r_before_gauge_pa")
        return {"stop_gauge_pa": float(lo) if finite(lo) else p,
                "stop_lo_gauge_pa": float(lo) if finite(lo) else math.nan,
                "stop_hi_gauge_pa": p,
                "stop_source": "speed drop of the cyclic capture run (stop before the first "
                               "slower stroke)"}
    why = (f"knee {knee_row.get('status')}: {knee_row.get('reason', '')}" if knee_row else
           "no step sweep") + ("; cyclic run: speed never fell" if cyclic else "; no cyclic run")
    return {"stop_gauge_pa": math.nan, "stop_lo_gauge_pa": math.nan, "stop_hi_gauge_pa": math.nan,
            "stop_source": f"not measured ({why})"}


def _peaks(strokes) -> list[tuple[str, float, float]]:
    return [(r["direction"], float(r["t_start_s"]), float(r["peak_v_m_s"]))
            for r in strokes.to_dict("records")]


def capture_stop_run(model: ModelParams, spec_reservoir: RunSpec, stop_gauge_pa: float,
                     kin: KinematicsParams, dp: DecisionParams,
                     interval_gauge_pa: tuple[float, float] = (math.nan, math.nan)) -> dict:
    """Simulate a cyclic run whose capture stops when the reservoir reaches stop_gauge_pa.

    The model routes the exhaust to the reservoir or to the atmosphere for a whole run, so
    the run is composed: the strokes of the capture run that start below the stop pressure,
    then the strokes of the same command sequence venting to atmosphere. At the switch the
    supplied chamber starts at the reservoir pressure instead of at atmosphere (a head start:
    the composed run is, if anything, slower than the real one). Returns the stop time, the
    stored exergy share (point and at the interval's ends), the mass-balance check and the
    peak-speed check: every stroke's peak within peak_speed_tolerance of the first stroke of
    its direction."""
    res = simulate(model, spec_reservoir, sample_rate_hz=dp.sample_rate_hz)
    atm = simulate(model, dataclasses.replace(spec_reservoir, exhaust="atmosphere",
                                              reservoir_initial_gauge_pa=0.0),
                   sample_rate_hz=dp.sample_rate_hz)
    p0 = model.p_atm_pa
    p_r_g = res.p_r_pa - p0
    ps_abs = model.supply_abs_pa(spec_reservoir.supply_gauge_pa)
    e_kg = flow_exergy_j_kg(ps_abs, p0, model.R_J_kgK, model.T_K)
    vol = model.reservoir_volume_m3
    x_r = closed_exergy_j(res.p_r_pa, vol, p0)

    def at(p_stop: float) -> tuple[float, float, bool, float]:
        if not finite(p_stop):
            return math.nan, math.nan, False, math.nan
        hit = np.flatnonzero(p_r_g >= p_stop)
        i = int(hit[0]) if hit.size else res.t_s.size - 1
        sup = float(res.m_supplied_kg[i] - res.m_supplied_kg[0])
        stored = float(x_r[i] - x_r[0])
        return float(res.t_s[i]), (stored / (e_kg * sup) if sup > 0 else math.nan), \
            bool(hit.size), stored
    t_stop, share, reached, stored = at(stop_gauge_pa)
    share_lo, share_hi = at(interval_gauge_pa[0])[1], at(interval_gauge_pa[1])[1]
    meta_r, samples_r = _as_run(res)
    meta_a, samples_a = _as_run(atm)
    st_r = kinematics_for_run(meta_r, samples_r, kin).strokes
    st_a = kinematics_for_run(meta_a, samples_a, kin).strokes
    peaks = [p for p in _peaks(st_r) if p[1] < t_stop] + [p for p in _peaks(st_a) if p[1] >= t_stop]
    first: dict = {}
    worst = 0.0
    for d, _, v in peaks:
        first.setdefault(d, v)
        worst = max(worst, (first[d] - v) / first[d]) if first[d] > 0 else worst
    mb = res.mass_balance_error()
    return {"t_stop_s": t_stop, "stop_reached": reached,
            "exergy_stored_share": share, "exergy_stored_share_lo": share_lo,
            "exergy_stored_share_hi": share_hi,
            "exergy_stored_j": stored,
            "supplied_flow_exergy_j_kg": e_kg,
            "strokes_captured": sum(1 for p in peaks if p[1] < t_stop), "strokes": len(peaks),
            "peak_speed_worst_drop": worst,
            "peak_speed_check": "pass" if worst <= dp.peak_speed_tolerance else "fail",
            "peak_speed_tolerance": dp.peak_speed_tolerance,
            "mass_balance_error": mb, "mass_balance_tolerance": dp.mass_balance_tolerance,
            "mass_balance_check": "pass" if mb <= dp.mass_balance_tolerance else "fail"}


def _as_run(sim) -> tuple[dict, pd.DataFrame]:
    meta = dict(sim.meta)
    samples = pd.DataFrame({"t_s": sim.t_s, "x_m": sim.x_m, "p_a_pa": sim.p_a_pa,
                            "p_b_pa": sim.p_b_pa, "p_r_pa": sim.p_r_pa, "p_s_pa": sim.p_s_pa,
                            "valve": sim.valve.astype(np.int8)})
    return meta, samples


def with_volume(model: ModelParams, volume_m3: float) -> ModelParams:
    """`model` with the effective reservoir volume (hoses included) volume_m3."""
    if volume_m3 > model.hose_volume_r_m3:
        return model.replace(Vr_m3=volume_m3 - model.hose_volume_r_m3)
    return model.replace(Vr_m3=volume_m3, hose_volume_r_m3=0.0)


def sweep_runs(model, supply_gauge_pa: float, dp, tag: str) -> list:
    """A noise-free simulated step sweep at one supply: p_r0 = 0, step, ... below the supply
    (validate.decision.p_r0_step_gauge_pa), as Runs the fit stage's code can analyse."""
    runs = []
    for pr0 in np.arange(0.0, supply_gauge_pa, dp.p_r0_step_gauge_pa):
        spec = RunSpec(run_id=f"{tag}_pr{pr0 / PA_PER_BAR:g}", scenario="whatif",
                       experiment="step", exhaust="reservoir",
                       supply_gauge_pa=float(supply_gauge_pa),
                       reservoir_initial_gauge_pa=float(pr0), t_end_s=dp.t_end_s,
                       sample_rate_hz=dp.step_sample_rate_hz)
        meta, samples = sim_run(model, spec)
        runs.append(Run(meta, samples))
    return runs


def c_re_sweep(model: ModelParams, supply_gauge_pa: float, dp: DecisionParams, fit,
               tag: str) -> dict:
    """C_re of `model` at one supply: a noise-free step sweep p_r0 = 0, step, ... below the
    supply, fitted and knee-fitted as the fit stage does (interval: the knee fit's)."""
    steps = steps_table(sweep_runs(model, supply_gauge_pa, dp, tag), fit.step)
    steps["source"] = SIM_SOURCE
    steps["rig_id"] = "whatif"
    k = knees(steps, fit)
    r = k.iloc[0].to_dict() if len(k) else {"status": "no_data", "reason": "no runs"}
    return {"c_re": r.get("c_re", math.nan), "c_re_lo": r.get("c_re_lo", math.nan),
            "c_re_hi": r.get("c_re_hi", math.nan), "knee_gauge_pa": r.get("knee_gauge_pa", math.nan),
            "status": r.get("status"), "reason": r.get("reason", ""), "n_levels": int(len(steps))}


def whatif_table(model: ModelParams, supply_gauge_pa: float, measured_volume_m3: float,
                 dp: DecisionParams, fit, rig: str) -> list[dict]:
    """C_re of the calibrated `model` at one supply for every what-if volume (at the supply
    path area as calibrated) and every supply-area factor (at the measured volume)."""
    rows = []
    grid = [(v, 1.0) for v in dp.whatif_volumes_m3] + \
        [(measured_volume_m3, f) for f in dp.whatif_supply_area_factors if f != 1.0]
    for vol, factor in grid:
        m = with_volume(model, vol)
        if factor != 1.0:
            m = m.replace(supply_Av_m2=factor * model.supply_area_m2)
        tag = f"whatif_{rig}_ps{supply_gauge_pa / PA_PER_BAR:g}_v{vol * 1e3:g}L_a{factor:g}"
        rows.append({"rig_id": rig, "p_s_gauge_pa": float(supply_gauge_pa),
                     "reservoir_volume_m3": float(vol), "supply_area_factor": float(factor),
                     "supply_area_m2": m.supply_area_m2, "model": model.name,
                     **c_re_sweep(m, supply_gauge_pa, dp, fit, tag)})
    return rows


def c_re_from_draws(cal, supply_gauge_pa: float, dp: DecisionParams, fit, *, n_draws: int,
                    rel_step: float, static_over_coulomb: float) -> dict:
    """C_re predicted by a calibration with its interval from `n_draws` of the calibration
    (the block-bootstrap parameter draws of `cal`).

    tau_c at each p_r0 level of a noise-free step sweep is linearized in the knobs around
    the estimate (one-sided differences, step rel_step x the knob's bound range); for each
    draw the knee is fitted to the shifted tau_c curve exactly (pipeline.analysis.knee.fit_knee)
    and C_re taken. Returns c_re (of the estimate), c_re_lo / c_re_hi (the confidence quantiles
    of the draws), draws used and failed; NaN with a reason when the calibration has no draws."""
    from pipeline.analysis.calibrate import apply_knobs
    from pipeline.analysis.knee import c_re as c_re_of, fit_knee

    base = {"p_s_gauge_pa": float(supply_gauge_pa), "c_re": math.nan, "c_re_lo": math.nan,
            "c_re_hi": math.nan, "draws": 0, "draws_failed": 0}
    if cal.draws is None or not len(cal.draws) or not cal.knobs:
        return {**base, "reason": "the calibration has no parameter draws"}
    names = list(cal.knobs)
    x = np.array([next(e["value"] for e in cal.estimates if e["name"] == n) for n in names])
    ranges = np.array([next(e["max"] - e["min"] for e in cal.estimates if e["name"] == n)
                       for n in names])
    p_atm = cal.model.p_atm_pa
    levels = np.arange(0.0, supply_gauge_pa, dp.p_r0_step_gauge_pa)

    def curve(model) -> tuple[np.ndarray, np.ndarray]:
        st = steps_table(sweep_runs(model, supply_gauge_pa, dp, "cre"), fit.step)
        ok = (st["status"] == "ok").to_numpy()
        tau = np.where(ok, st["tau_c_s"].to_numpy(float), np.nan)
        se = np.where(ok, st["se_tau_c_s"].to_numpy(float), np.nan)
        return tau, se
    start = cal.start_model
    opts = dict(static_over_coulomb=static_over_coulomb)
    tau0, se0 = curve(cal.model)
    jac = np.empty((levels.size, len(names)))
    for j, n in enumerate(names):
        xp = x.copy()
        xp[j] = x[j] + rel_step * ranges[j]
        vals = dict(zip(names, xp))
        m = apply_knobs(cal.model, vals, **opts, base=start)
        tau_j, _ = curve(m)
        jac[:, j] = (tau_j - tau0) / (xp[j] - x[j])
    use = np.isfinite(tau0) & np.isfinite(se0) & np.all(np.isfinite(jac), axis=1)
    kp = dataclasses.replace(fit.knee, null_draws=99)
    p_abs = levels[use] + p_atm
    ps_abs = supply_gauge_pa + p_atm
    k0 = fit_knee(p_abs, tau0[use], se0[use], fit.knee, np.random.default_rng(fit.knee.seed))
    if not k0.ok:
        return {**base, "reason": f"knee of the estimate: {k0.status}: {k0.reason}"}
    point = c_re_of(k0, ps_abs, p_atm, fit.kappa).c_re
    rng = np.random.default_rng(fit.knee.seed)
    vals, failed = [], 0
    for d in cal.draws[:n_draws]:
        tau = tau0[use] + jac[use] @ (d - x)
        k = fit_knee(p_abs, tau, se0[use], kp, rng)
        if k.ok:
            vals.append(c_re_of(k, ps_abs, p_atm, fit.kappa).c_re)
        else:
            failed += 1
    q = (1 - fit.knee.confidence) / 2
    lo, hi = (float(np.quantile(vals, q)), float(np.quantile(vals, 1 - q))) if vals else (math.nan, math.nan)
    return {**base, "c_re": point, "c_re_lo": lo, "c_re_hi": hi, "draws": len(vals),
            "draws_failed": failed,
            "reason": ("tau_c linearized in the knobs at the estimate; knee fitted per draw; "
                       "a draw whose knee is not found is counted in draws_failed")}
