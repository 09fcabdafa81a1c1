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
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.analysis.calibrate import apply_knobs
from pipeline.analysis.kinematics import KinematicsParams, kinematics_for_run
from pipeline.analysis.quantiles import t_ppf
from pipeline.analysis.knee import Levels, deterministic_knee, deterministic_knees, levels_of
from pipeline.analysis.validate.common import Run, finite
from pipeline.analysis.validate.matching import sim_run
from pipeline.analysis.validate.pairs import knees, steps_table
from pipeline.analysis.validate.params import DecisionParams
from pipeline.cache.memo import active_memo
from pipeline.model.params import ModelParams
from pipeline.model.scenarios import RunSpec
from pipeline.model.simulate import simulate
from pipeline.schema import PA_PER_BAR, SIM_SOURCE


def closed_exergy_j(p_abs_pa, volume_m3: float, p0_pa: float):
    """Exergy (J) of air at p_abs_pa in volume_m3, at ambient temperature, relative to p0."""
    p = np.asarray(p_abs_pa, float)
    return p * volume_m3 * (np.log(p / p0_pa) + p0_pa / p - 1.0)


def closed_exergy_hot_j(p_abs_pa, volume_m3: float, p0_pa: float, t0_k: float, r_j_kgk: float,
                        kappa: float, t_k=None):
    """Exergy (J) of air at p_abs_pa and temperature t_k in volume_m3 relative to the dead
    state (p0, T0): m [c_v (T - T0) + p0 (v - v0) - T0 (s - s0)], m = p V / (R T). t_k None:
    the adiabatic (hot tank) case, no heat lost since the compression, T = T0 (p / p0)^((k - 1)
    / k). At T = T0 it equals closed_exergy_j (the isothermal one)."""
    p = np.asarray(p_abs_pa, float)
    t = t0_k * (p / p0_pa) ** ((kappa - 1.0) / kappa) if t_k is None else np.asarray(t_k, float)
    cv = r_j_kgk / (kappa - 1.0)
    cp = cv + r_j_kgk
    m = p * volume_m3 / (r_j_kgk * t)
    x = (cv * (t - t0_k) + p0_pa * (r_j_kgk * t / p - r_j_kgk * t0_k / p0_pa)
         - t0_k * (cp * np.log(t / t0_k) - r_j_kgk * np.log(p / p0_pa)))
    return m * x


def flow_exergy_j_kg(p_abs_pa: float, p0_pa: float, r_j_kgk: float, t_k: float) -> float:
    """Specific exergy (J/kg) of air supplied at p_abs_pa and ambient temperature."""
    return r_j_kgk * t_k * math.log(p_abs_pa / p0_pa)


# THE decision rule (issue 25), the same words in validation.json, the report and docs:
DECISION_RULE_KNEE = ("stop capturing at the knee point p_r0 = C_re(s) x P_s, s = {s:g} % "
                      "slowdown of tau_c (the knee of the monotone tau_c(p_r0) curve); the "
                      "interval is that knee's 95 % interval")
DECISION_RULE_SPEED_DROP = ("this rig has no step sweep, so another criterion: stop at the "
                            "start pressure of the last cyclic stroke that kept its speed; the "
                            "bracket runs to the start of the first slower stroke (stroke "
                            "quantisation, not a statistical interval)")


def stop_pressure(knee_row: dict | None, cyclic: dict | None) -> dict:
    """Where to stop capturing (gauge Pa) and its interval: the knee of the step sweep when it
    was measured (its interval), else the cyclic run's speed drop (between the start pressures
    of the last stroke that kept its speed and the first that did not)."""
    if knee_row is not None and knee_row.get("status") == "ok":
        s = float(knee_row.get("rise_fraction", math.nan))
        return {"stop_gauge_pa": float(knee_row["knee_gauge_pa"]),
                "stop_lo_gauge_pa": float(knee_row.get("knee_lo_gauge_pa", math.nan)),
                "stop_hi_gauge_pa": float(knee_row.get("knee_hi_gauge_pa", math.nan)),
                "stop_source": "knee of tau_c(p_r0) (step sweep)", "criterion": "knee",
                "decision_rule": DECISION_RULE_KNEE.format(s=s * 100 if finite(s) else 5.0)}
    if cyclic and finite(cyclic.get("speed_fall_p_r_gauge_pa")):
        p, lo = float(cyclic["speed_fall_p_r_gauge_pa"]), cyclic.get("speed_fall_p_r_before_gauge_pa")
        return {"stop_gauge_pa": float(lo) if finite(lo) else p,
                "stop_lo_gauge_pa": float(lo) if finite(lo) else math.nan,
                "stop_hi_gauge_pa": p,
                "stop_source": "speed drop of the cyclic capture run (stop before the first "
                               "slower stroke)", "criterion": "speed_drop",
                # strokes before the slowdown, bracketed by the strokes on either side
                "strokes_before_slowdown": cyclic.get("strokes_before_slowdown", math.nan),
                "strokes_before_slowdown_lo": cyclic.get("strokes_before_slowdown_lo",
                                                         math.nan),
                "decision_rule": DECISION_RULE_SPEED_DROP}
    why = (f"knee {knee_row.get('status')}: {knee_row.get('reason', '')}" if knee_row else
           "no step sweep") + ("; cyclic run: speed never fell" if cyclic else "; no cyclic run")
    return {"stop_gauge_pa": math.nan, "stop_lo_gauge_pa": math.nan, "stop_hi_gauge_pa": math.nan,
            "stop_source": f"not measured ({why})", "criterion": "none", "decision_rule": ""}


def _peaks(strokes) -> list[tuple[str, float, float]]:
    return [(r["direction"], float(r["t_start_s"]), float(r["peak_v_m_s"]))
            for r in strokes.to_dict("records")]


def capture_sims(model: ModelParams, spec_reservoir: RunSpec, kin: KinematicsParams,
                 dp: DecisionParams) -> dict:
    """What capture_stop_run reads of its two simulations, whatever the stop pressure: the
    capture run (exhaust to the reservoir) and the same command sequence venting to
    atmosphere, at dp.sample_rate_hz, and their strokes' peak speeds (kinematics `kin`).
    Through the active memo ("capture_sims"), keyed by exactly these inputs: a knee parameter
    moves the stop pressure, not the runs (issue 29: a `dvc exp run` of fit.knee simulated
    and differentiated them again, and imported scipy.signal for it). Returns {"t_s",
    "p_r_pa", "m_supplied_kg": the capture run's arrays, "peaks_reservoir",
    "peaks_atmosphere": [(direction, t_start_s, peak_v_m_s)], "mass_balance_error"}."""
    def compute() -> dict:
        res = simulate(model, spec_reservoir, sample_rate_hz=dp.sample_rate_hz)
        atm = simulate(model, dataclasses.replace(spec_reservoir, exhaust="atmosphere",
                                                  reservoir_initial_gauge_pa=0.0),
                       sample_rate_hz=dp.sample_rate_hz)
        meta_r, samples_r = _as_run(res)
        meta_a, samples_a = _as_run(atm)
        return {"t_s": res.t_s, "p_r_pa": res.p_r_pa, "m_supplied_kg": res.m_supplied_kg,
                "peaks_reservoir": _peaks(kinematics_for_run(meta_r, samples_r, kin).strokes),
                "peaks_atmosphere": _peaks(kinematics_for_run(meta_a, samples_a, kin).strokes),
                "mass_balance_error": res.mass_balance_error()}
    return active_memo()("capture_sims", (model, spec_reservoir, kin, float(dp.sample_rate_hz)),
                         compute)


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
    its direction. The two simulations and their strokes: capture_sims (cached)."""
    sims = capture_sims(model, spec_reservoir, kin, dp)
    t_s, p_r_pa, m_sup = sims["t_s"], sims["p_r_pa"], sims["m_supplied_kg"]
    p0 = model.p_atm_pa
    p_r_g = p_r_pa - p0
    ps_abs = model.supply_abs_pa(spec_reservoir.supply_gauge_pa)
    e_kg = flow_exergy_j_kg(ps_abs, p0, model.R_J_kgK, model.T_K)
    vol = model.reservoir_volume_m3
    x_r = closed_exergy_j(p_r_pa, vol, p0)
    x_hot = closed_exergy_hot_j(p_r_pa, vol, p0, model.T_K, model.R_J_kgK, model.k)

    def at(p_stop: float) -> tuple[float, float, bool, float]:
        if not finite(p_stop):
            return math.nan, math.nan, False, math.nan
        hit = np.flatnonzero(p_r_g >= p_stop)
        i = int(hit[0]) if hit.size else t_s.size - 1
        sup = float(m_sup[i] - m_sup[0])
        stored = float(x_r[i] - x_r[0])
        return float(t_s[i]), (stored / (e_kg * sup) if sup > 0 else math.nan), \
            bool(hit.size), stored
    t_stop, share, reached, stored = at(stop_gauge_pa)
    i_stop = int(np.searchsorted(t_s, t_stop)) if finite(t_stop) else -1
    sup_stop = float(m_sup[i_stop] - m_sup[0]) if i_stop >= 0 else 0.0
    share_hot = (float(x_hot[i_stop] - x_hot[0]) / (e_kg * sup_stop)
                 if i_stop >= 0 and sup_stop > 0 else math.nan)
    share_lo, share_hi = at(interval_gauge_pa[0])[1], at(interval_gauge_pa[1])[1]
    peaks = [p for p in sims["peaks_reservoir"] if p[1] < t_stop] + \
        [p for p in sims["peaks_atmosphere"] if p[1] >= t_stop]
    first: dict = {}
    worst = 0.0
    for d, _, v in peaks:
        first.setdefault(d, v)
        worst = max(worst, (first[d] - v) / first[d]) if first[d] > 0 else worst
    mb = sims["mass_balance_error"]
    return {"t_stop_s": t_stop, "stop_reached": reached,
            "exergy_stored_share": share, "exergy_stored_share_lo": share_lo,
            "exergy_stored_share_hi": share_hi,
            "exergy_stored_share_adiabatic": share_hot,
            "exergy_share_basis": ("model-based point estimate (calibrated simulation of a run "
                                   "stopped there; not measured): isothermal tank (exergy_"
                                   "stored_share) and adiabatic hot tank, isentropic "
                                   "temperature, no heat loss (exergy_stored_share_adiabatic); "
                                   "_lo/_hi: the share at the stop interval's ends, not a "
                                   "statistical interval"),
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


@dataclass(frozen=True)
class Variant:
    """A what-if change of a model: the effective reservoir volume (hoses included; None: the
    model's own) and a factor on its supply path area (1: the model's own)."""

    volume_m3: float | None = None
    supply_area_factor: float = 1.0

    def apply(self, model: ModelParams) -> ModelParams:
        m = model if self.volume_m3 is None else with_volume(model, self.volume_m3)
        if self.supply_area_factor != 1.0:
            m = m.replace(supply_Av_m2=self.supply_area_factor * model.supply_area_m2)
        return m

    @property
    def pinned_knobs(self) -> tuple[str, ...]:
        """Calibration knobs the variant overrides: a set effective volume leaves the hose
        volume (which only adds to the reservoir's) without effect."""
        return ("hose_volume_r_m3",) if self.volume_m3 is not None else ()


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


def sweep_steps(model: ModelParams, supply_gauge_pa: float, dp: DecisionParams, step_params,
                tag: str) -> pd.DataFrame:
    """The step-fit table of the noise-free sweep (sweep_runs, then steps_table) through the
    active memo ("sweep_steps"), keyed by what it is computed from: the model, the supply,
    the decision parameters, fit.step and the tag its run ids carry. A knee parameter change
    then neither simulates the sweeps again nor hashes their samples for the step fits' keys
    (issue 29.3: 720 runs of the what-if table and its linearizations)."""
    return active_memo()("sweep_steps", (model, float(supply_gauge_pa), dp, step_params, tag),
                         lambda: steps_table(sweep_runs(model, supply_gauge_pa, dp, tag),
                                             step_params))


def sweep_curve(model: ModelParams, supply_gauge_pa: float, dp: DecisionParams, fit,
                tag: str) -> tuple[pd.DataFrame, Levels]:
    """The noise-free step sweep of `model` at one supply, step-fitted as the fit stage does
    (the steps table, source sim; sweep_steps), and its tau_c levels as the knee sees them:
    the runs whose knee_role is measured (tau_c) or censored (its lower bound), se 0
    (deterministic)."""
    steps = sweep_steps(model, supply_gauge_pa, dp, fit.step, tag)
    steps["source"] = SIM_SOURCE
    steps["rig_id"] = "whatif"
    if steps.empty:
        return steps, levels_of([], [], [], [])
    role = steps["knee_role"].fillna("excluded").astype(str).to_numpy()
    use = np.isin(role, ("measured", "censored"))
    cen = role[use] == "censored"
    tau = np.where(cen, steps["tau_c_lower_bound_s"].to_numpy(float)[use],
                   steps["tau_c_s"].to_numpy(float)[use])
    return steps, levels_of(steps["p_r0_gauge_pa"].to_numpy(float)[use], tau,
                            np.zeros(int(use.sum())), cen)


def prediction_withheld_reason(cal, dp: DecisionParams) -> str:
    """Why a C_re predicted from this calibration must not be published ("" if it may): the
    calibrated model misfits the runs beyond their noise (a run and channel whose residual rms
    is above predict_max_misfit_over_noise x its sample-to-sample noise,
    `calibrate.misfit_over_noise`: the rig is outside the calibrated family, where the
    interval, the calibration's parameter uncertainty, does not cover: issue 25), its scaled
    rms is above predict_max_rms_scaled, its residuals are correlated beyond predict_max_phi
    (a systematic misfit the draws do not describe), fewer than predict_min_identifiable
    knobs are identifiable (the draws then say nothing), or the residuals carry a change that
    no knob expresses (`omitted_rejections`: the score test of calibrate.OMITTED_DIRECTIONS,
    e.g. a 3 ms valve delay, whose misfit stays below the misfit test's 3x)."""
    why = []
    where, ratio = getattr(cal, "worst_misfit", ("", math.nan))
    if math.isfinite(ratio) and ratio > dp.predict_max_misfit_over_noise:
        n_over = sum(v > dp.predict_max_misfit_over_noise
                     for v in cal.misfit_over_noise.values() if math.isfinite(v))
        why.append(f"calibration residuals {ratio:.3g}x their sample-to-sample noise on {where} "
                   f"(> {dp.predict_max_misfit_over_noise:g}; {n_over} of "
                   f"{len(cal.misfit_over_noise)} run channels): the model misses what the rig "
                   f"does, so the rig is outside the calibrated family and the interval (its "
                   f"parameter uncertainty) would not cover")
    rms = float(getattr(cal, "rms_after", math.nan))
    if math.isfinite(rms) and rms > dp.predict_max_rms_scaled:
        why.append(f"calibration residual rms {rms:.2g} in its scales (> "
                   f"{dp.predict_max_rms_scaled:g})")
    phi = float(getattr(cal, "phi", 0.0) or 0.0)
    if phi > dp.predict_max_phi:
        why.append(f"residual lag-1 correlation {phi:.3g} (> {dp.predict_max_phi:g}): a "
                   f"systematic misfit")
    est = list(getattr(cal, "estimates", []) or [])
    n_id = sum(bool(e.get("identifiable")) for e in est)
    if est and n_id < dp.predict_min_identifiable:
        why.append(f"{n_id} of {len(est)} knobs identifiable")
    rej = omitted_rejections(cal, dp)
    if rej:
        _, t0, crit, n = rej[0]
        why.append("the residuals ask for a change no knob can make: " + ", ".join(
            f"{t['what']} by {_amount(t['theta'], t['unit'])} if alone (z = {t['z']:+.1f})"
            for _, t, _, _ in rej) + f" (score test of calibrate.OMITTED_DIRECTIONS, beyond "
            f"+-{crit:.2f}: a t with {t0['dof']} dof at family-wise level "
            f"{dp.predict_omitted_alpha:g} over {n} directions)" + _joint_text(cal) +
            "; the rig is outside the calibrated family and the interval (its parameter "
            "uncertainty) would not cover")
    return "; ".join(why)


def _joint_text(cal) -> str:
    """The omitted directions' changes estimated together (calibrate.omitted_joint_estimate),
    as a clause; "" when there are none. A direction tested alone takes on the others' effect
    (raw/'s emulated rig: valve delay -1.25 ms alone, +1.9 ms together with the supply path):
    these say what differs, linearized at the calibrated model."""
    tests = [t for t in (getattr(cal, "omitted", None) or {}).values()
             if math.isfinite(t.get("theta_joint", math.nan))]
    if len(tests) < 2:
        return ""
    return ("; estimated together (linearized at the calibrated model): " + ", ".join(
        f"{t['what']} {_amount(t['theta_joint'], t['unit'])}" for t in tests))


def _amount(value: float, unit: str) -> str:
    if unit == "s":
        return f"{value * 1e3:+.3g} ms"
    return f"{value:+.3g}" + (f" {unit}" if unit else "")


def omitted_rejections(cal, dp: DecisionParams) -> list[tuple[str, dict, float, int]]:
    """The omitted directions (calibrate.OMITTED_DIRECTIONS) whose score test rejects:
    (name, test, critical |z|, directions tested). Each tested direction's |z| is compared
    with the t quantile of its dof at 1 - alpha / (2 n) (two-sided, Bonferroni over the n
    directions tested: the family-wise level dp.predict_omitted_alpha inside the family)."""
    tests = {k: t for k, t in (getattr(cal, "omitted", None) or {}).items()
             if math.isfinite(t.get("z", math.nan)) and t.get("dof", 0) >= 1}
    out = []
    for name, t in tests.items():
        crit = t_ppf(1 - dp.predict_omitted_alpha / (2 * len(tests)), t["dof"])
        if abs(t["z"]) > crit:
            out.append((name, t, crit, len(tests)))
    return out


def threshold_c_re(levels: Levels, supply_gauge_pa: float, fit) -> float:
    """C_re (gauge) of a deterministic tau_c curve by the knee stage's estimator
    (knee.deterministic_knee: the monotone curve at the primary slowdown, as knee_table for
    source=sim); NaN when it finds no knee."""
    return deterministic_knee(levels, supply_gauge_pa, fit.knee) / supply_gauge_pa


def c_re_sweep(model: ModelParams, supply_gauge_pa: float, dp: DecisionParams, fit,
               tag: str) -> dict:
    """C_re of `model` at one supply: a noise-free step sweep p_r0 = 0, step, ... below the
    supply, fitted and knee-fitted as the fit stage does (interval: the knee fit's; none for
    a deterministic sweep)."""
    return _sweep_point(sweep_curve(model, supply_gauge_pa, dp, fit, tag)[0], fit)


def _sweep_point(steps: pd.DataFrame, fit) -> dict:
    k = knees(steps, fit)
    r = k.iloc[0].to_dict() if len(k) else {"status": "no_data", "reason": "no runs"}
    return {"c_re": r.get("c_re", math.nan), "c_re_lo": r.get("c_re_lo", math.nan),
            "c_re_hi": r.get("c_re_hi", math.nan), "knee_gauge_pa": r.get("knee_gauge_pa", math.nan),
            "status": r.get("status"), "reason": r.get("reason", ""), "n_levels": int(len(steps))}


@dataclass(frozen=True)
class Linearization:
    """The tau_c levels of a noise-free sweep linearized in a calibration's knobs around its
    estimate x: level value(knobs) ~ value + jac_s (knobs - x). jac_s is (levels, knobs), 0 at
    levels that are censored or change role under a step (`frozen`, kept at their value)."""

    knobs: tuple[str, ...]
    x: np.ndarray
    p_gauge_pa: np.ndarray
    value_s: np.ndarray          # the levels' tau_c (censored: lower bound) at the estimate
    jac_s: np.ndarray
    frozen: np.ndarray
    variant: Variant


def _estimate(cal) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    est = {e["name"]: e for e in cal.estimates}
    names = list(cal.knobs)
    return (names, np.array([est[n]["value"] for n in names], float),
            np.array([est[n]["min"] for n in names], float),
            np.array([est[n]["max"] for n in names], float))


def linearize(model: ModelParams, cal, supply_gauge_pa: float, dp: DecisionParams, fit, *,
              rel_step: float, static_over_coulomb: float, variant: Variant = Variant(),
              base: Levels | None = None) -> Linearization:
    """tau_c of `variant` of `model` (the calibrated model, knobs at the estimate of `cal`) at
    one supply, linearized in the knobs: one-sided differences of step rel_step x the knob's
    bound range (downwards where the step would leave the upper bound), one sweep per knob
    (none for the variant's pinned knobs: their column is 0). base: the variant's own levels
    when already simulated."""
    names, x, lo, hi = _estimate(cal)

    def at_knobs(values: np.ndarray) -> ModelParams:
        return variant.apply(apply_knobs(model, dict(zip(names, values)), static_over_coulomb,
                                         base=cal.start_model))
    # the differences are taken in the calibrated family (knobs expanded as the calibration
    # does): from the model at the estimate, which is `model` itself unless it lies outside
    # the family (e.g. static friction not static_over_coulomb x Coulomb)
    at_x = at_knobs(x)
    if base is None or at_x != variant.apply(model):
        base = sweep_curve(at_x, supply_gauge_pa, dp, fit, "lin")[1]
    jac = np.zeros((base.p_pa.size, len(names)))
    frozen = base.censored.copy()
    for j, n in enumerate(names):
        if n in variant.pinned_knobs:
            continue
        h = rel_step * (hi[j] - lo[j])
        h = -h if x[j] + h > hi[j] else h
        xs = x.copy()
        xs[j] += h
        lv = sweep_curve(at_knobs(xs), supply_gauge_pa, dp, fit, f"lin{j}")[1]
        at = {float(p): (float(v), bool(c)) for p, v, c in zip(lv.p_pa, lv.value_s, lv.censored)}
        for i, p in enumerate(base.p_pa):
            v, c = at.get(float(p), (math.nan, True))
            if base.censored[i] or c or not math.isfinite(v):
                frozen[i] = True
            else:
                jac[i, j] = (v - base.value_s[i]) / h
    jac[frozen] = 0.0
    return Linearization(tuple(names), x, base.p_pa.copy(), base.value_s.copy(), jac, frozen,
                         variant)


def jacobian_on(lin: Linearization, levels: Levels, supply_gauge_pa: float, fit) -> np.ndarray:
    """lin's Jacobian carried to `levels`, another variant's sweep at the same supply:
    (levels, knobs), 0 at censored levels. The same variant: matched by p_r0. Another: by
    where a level sits on the curve, in relative terms (d ln tau_c / d knob): a flat level
    (p_r0 <= flat_fraction_of_supply P_s) takes that of lin's level at its p_r0; a rising level
    that of lin's curve at the same rise tau_c / flat tau_c (interpolated between lin's rising
    levels, held beyond them). A volume or supply path changes where tau_c rises, and what a
    knob does to a level follows its place on the rise, not its p_r0 (measured against each
    variant's own Jacobian: docs/validation.md)."""
    jac = np.zeros((levels.p_pa.size, len(lin.knobs)))
    row = {float(p): i for i, p in enumerate(lin.p_gauge_pa)}
    if levels.p_pa.size == lin.p_gauge_pa.size and np.array_equal(levels.p_pa, lin.p_gauge_pa) \
            and np.array_equal(levels.value_s, lin.value_s):
        jac[~levels.censored] = lin.jac_s[~levels.censored]
        return jac
    limit = fit.knee.flat_fraction_of_supply * supply_gauge_pa
    ok = ~lin.frozen & (lin.value_s > 0)
    flat_b = ok & (lin.p_gauge_pa <= limit)
    flat_v = ~levels.censored & (levels.p_pa <= limit)
    if not flat_b.any() or not flat_v.any():
        return jac
    rel = lin.jac_s / np.where(lin.value_s > 0, lin.value_s, 1.0)[:, None]
    # lin's rise: its last flat level and the measured levels above, kept where it rises
    idx = [int(np.flatnonzero(flat_b)[-1])] + [int(i) for i in np.flatnonzero(ok & ~flat_b)]
    rise_b = lin.value_s / float(np.mean(lin.value_s[flat_b]))
    keep = [idx[0]]
    for i in idx[1:]:
        if rise_b[i] > rise_b[keep[-1]]:
            keep.append(i)
    rise_v = levels.value_s / float(np.mean(levels.value_s[flat_v]))
    for i, p in enumerate(levels.p_pa):
        if levels.censored[i]:
            continue
        if flat_v[i]:
            k = row.get(float(p))
            if k is not None and ok[k]:
                jac[i] = rel[k] * levels.value_s[i]
            continue
        jac[i] = [np.interp(rise_v[i], rise_b[keep], rel[keep, j]) * levels.value_s[i]
                  for j in range(len(lin.knobs))]
    return jac


# what the predicted C_re's interval does not cover (issue 25; bench/trials_predicted_cre.py
# --family out, docs/validation.md): it is the calibration's parameter uncertainty only
PREDICTION_CAVEAT = ("the interval is the calibration's parameter uncertainty inside the model "
                     "family; a rig outside it is withheld when its misfit exceeds "
                     "predict_max_misfit_over_noise x the noise or when the residuals carry a "
                     "valve delay, a breakaway ratio or a dead-volume split that no knob "
                     "expresses (score test); another departure from the family that stays "
                     "below both is not detected (docs/validation.md)")


def c_re_from_draws(cal, supply_gauge_pa: float, dp: DecisionParams, fit, *, n_draws: int,
                    rel_step: float, static_over_coulomb: float, model: ModelParams | None = None,
                    variant: Variant = Variant(), lin: Linearization | None = None,
                    tag: str = "cre") -> dict:
    """C_re of `variant` of the calibrated model at one supply, with its interval from
    `n_draws` of the calibration's parameter draws (`cal.draws`, knob order `cal.knobs`).

    The point: the variant's noise-free step sweep, knee-fitted as the fit stage does
    (c_re_sweep). The interval: the sweep's tau_c levels linearized in the knobs at the
    estimate (`lin`, shared across variants when given: its Jacobian taken at another variant
    of the same supply, carried over by jacobian_on, the variant's pinned knobs zeroed; else
    `linearize` at this variant),
    each draw's shifted curve knee-fitted by the same estimator (threshold_c_re), the
    confidence quantiles (fit.knee.confidence) of the draws' C_re. Returns the point columns
    of c_re_sweep, c_re_lo / c_re_hi, draws (used), draws_failed (no knee), interval_method,
    interval_reason (NaN interval with the reason when the calibration has no draws or the
    estimate has no knee), jacobian (shared / own / none), knobs_not_identifiable (names,
    comma-separated). model: the calibrated model to vary (default cal.model)."""
    model = cal.model if model is None else model
    steps, lv = sweep_curve(variant.apply(model), supply_gauge_pa, dp, fit, tag)
    out = {"p_s_gauge_pa": float(supply_gauge_pa), **_sweep_point(steps, fit),
           "c_re_lo": math.nan, "c_re_hi": math.nan, "draws": 0, "draws_failed": 0,
           "omitted_allowance_lo": math.nan, "omitted_allowance_hi": math.nan,
           "interval_method": "none", "interval_reason": "", "jacobian": "none",
           "knobs_not_identifiable": ""}
    if cal.draws is None or not len(cal.draws) or not cal.knobs:
        return {**out, "interval_reason": "the calibration has no parameter draws"}
    if out["status"] != "ok":
        return {**out, "interval_reason": f"no knee of the estimate: {out['status']}"}
    shared = lin is not None
    if lin is None:
        lin = linearize(model, cal, supply_gauge_pa, dp, fit, rel_step=rel_step,
                        static_over_coulomb=static_over_coulomb, variant=variant, base=lv)
    jac = jacobian_on(lin, lv, supply_gauge_pa, fit)
    jac[:, [j for j, n in enumerate(lin.knobs) if n in variant.pinned_knobs]] = 0.0
    d = np.asarray(cal.draws, float)[:n_draws]
    shifts = (d - lin.x[None, :]) @ jac.T
    # threshold_c_re of each draw's shifted curve, all draws in one compiled loop
    vals = deterministic_knees(lv, lv.value_s[None, :] + shifts, supply_gauge_pa,
                               fit.knee) / supply_gauge_pa
    ok = np.isfinite(vals)
    q = (1 - fit.knee.confidence) / 2
    lo, hi = (float(np.quantile(vals[ok], q)), float(np.quantile(vals[ok], 1 - q))) \
        if ok.any() else (math.nan, math.nan)
    allow = {}
    if variant == Variant() and lo == lo:
        allow = omitted_allowance(cal, model, lv, jac, supply_gauge_pa, dp, fit, tag)
        lo, hi = lo + allow["lo"], hi + allow["hi"]
    weak = [e["name"] for e in cal.estimates if not e.get("identifiable", True)]
    why = (f"tau_c linearized in {len(lin.knobs)} knobs at the estimate "
           f"({'Jacobian shared across the what-if grid' if shared else 'own Jacobian'}; "
           f"{int(lin.frozen.sum())} censored level(s) held), knee fitted per draw; a draw "
           f"without a knee counts in draws_failed")
    if allow:
        why += f"; {allow['reason']}"
    why += f"; {PREDICTION_CAVEAT}"
    if len(d) < n_draws:
        why += f"; only {len(d)} draws available (asked {n_draws})"
    if weak:
        why += (f"; not identifiable: {', '.join(weak)} (their draws propagate linearly: the "
                f"interval may be too narrow)")
    return {**out, "c_re_lo": lo, "c_re_hi": hi, "draws": int(ok.sum()),
            "omitted_allowance_lo": allow.get("lo", math.nan),
            "omitted_allowance_hi": allow.get("hi", math.nan),
            "draws_failed": int((~ok).sum()),
            "interval_method": "calibration draws, tau_c linearized in the knobs",
            "interval_reason": why, "jacobian": "shared" if shared else "own",
            "knobs_not_identifiable": ", ".join(weak)}


def omitted_allowance(cal, model: ModelParams, lv: Levels, jac: np.ndarray,
                      supply_gauge_pa: float, dp: DecisionParams, fit, tag: str) -> dict:
    """The C_re shifts of the omitted changes the score test cannot reject (issue 25 item 4),
    added to the as-calibrated interval: for each tested direction of cal.omitted, every delta
    in theta +- crit x se (the test inverted: the changes consistent with the residuals at the
    level of omitted_rejections) gives the truth's C_re ~ C(levels + (d levels / d direction -
    jac mimic) delta), the rig's own change less the knobs' drift that mimicked it
    (calibrate.omitted_direction_test); one sweep per direction. Returns lo (<= 0) and hi
    (>= 0), the sums over the directions of the shifts at the range's ends below / above the
    point, the per-direction shifts and the reason. Directions without a finite test add
    nothing (named in the reason)."""
    from pipeline.analysis.calibrate import omitted_direction
    tests = {k: t for k, t in (getattr(cal, "omitted", None) or {}).items()
             if math.isfinite(t.get("z", math.nan)) and t.get("dof", 0) >= 1
             and len(t.get("mimic", ())) == jac.shape[1]}
    base = threshold_c_re(lv, supply_gauge_pa, fit)
    out = {"lo": 0.0, "hi": 0.0, "shifts": {}, "reason": ""}
    if not tests or not math.isfinite(base):
        return out
    at = {float(p): i for i, p in enumerate(lv.p_pa)}
    for name, t in tests.items():
        crit = t_ppf(1 - dp.predict_omitted_alpha / (2 * len(tests)), t["dof"])
        moved = omitted_direction(model, name, t["step"])
        if moved is None:
            continue
        dl = sweep_curve(moved, supply_gauge_pa, dp, fit, f"{tag}_om_{name}")[1]
        d_own = np.zeros(lv.p_pa.size)
        for p, v, c in zip(dl.p_pa, dl.value_s, dl.censored):
            i = at.get(float(p))
            if i is not None and not c and not lv.censored[i] and math.isfinite(v):
                d_own[i] = (v - lv.value_s[i]) / t["step"]
        slope = d_own - jac @ np.asarray(t["mimic"], float)
        slope[lv.censored] = 0.0
        ends = []
        for delta in (t["theta"] - crit * t["se"], t["theta"] + crit * t["se"]):
            c = threshold_c_re(Levels(lv.p_pa, lv.value_s + slope * delta, lv.se_s, lv.censored,
                                      lv.n), supply_gauge_pa, fit)
            ends.append(c - base if math.isfinite(c) else math.nan)
        ends = [e for e in ends if math.isfinite(e)]
        if not ends:
            continue
        out["shifts"][name] = (min(ends), max(ends))
        out["lo"] += min(0.0, *ends)
        out["hi"] += max(0.0, *ends)
    out["reason"] = ("interval widened by the omitted changes the score test cannot reject ("
                     + ", ".join(f"{k}: {a:+.2g} .. {b:+.2g}" for k, (a, b) in out["shifts"].items())
                     + " in C_re; decision.omitted_allowance)")
    return out


def whatif_table(model: ModelParams, supply_gauge_pa: float, dp: DecisionParams, fit,
                 rig: str, cal, *, static_over_coulomb: float) -> list[dict]:
    """C_re of the calibrated `model` at one supply, each with its interval from the
    calibration's draws (c_re_from_draws, dp.c_re_draws of them): as calibrated, for every
    what-if volume (supply path as calibrated) and every supply-area factor (volume as
    calibrated). dp.whatif_jacobian "shared": one linearization (at the model as calibrated)
    serves every row; "per_point": each row its own (one more sweep per knob and row)."""
    grid = [Variant()] + [Variant(volume_m3=v) for v in dp.whatif_volumes_m3] + \
        [Variant(supply_area_factor=f) for f in dp.whatif_supply_area_factors if f != 1.0]
    opts = dict(n_draws=dp.c_re_draws, rel_step=dp.c_re_rel_step,
                static_over_coulomb=static_over_coulomb, model=model)
    lin = None
    if dp.whatif_jacobian == "shared" and cal.draws is not None and len(cal.draws) and cal.knobs:
        lin = linearize(model, cal, supply_gauge_pa, dp, fit, rel_step=dp.c_re_rel_step,
                        static_over_coulomb=static_over_coulomb)
    rows = []
    for var in grid:
        m = var.apply(model)
        tag = (f"whatif_{rig}_ps{supply_gauge_pa / PA_PER_BAR:g}_v{m.reservoir_volume_m3 * 1e3:g}L"
               f"_a{var.supply_area_factor:g}")
        rows.append({"rig_id": rig, "p_s_gauge_pa": float(supply_gauge_pa),
                     "reservoir_volume_m3": float(m.reservoir_volume_m3),
                     "supply_area_factor": float(var.supply_area_factor),
                     "supply_area_m2": m.supply_area_m2, "model": model.name,
                     "as_calibrated": var == Variant(),
                     **c_re_from_draws(cal, supply_gauge_pa, dp, fit, **opts, variant=var,
                                       lin=lin, tag=tag)})
    return rows
