"""The knee table: per curve (source, rig, supply), the knee of tau_c(p_r0) and C_re, with the
cross-checks beside it.

THE knee (columns knee_*, c_re*) is the curve knee (kneecurve.py): where the smooth monotone
curve tau_c(p_r0) first exceeds the flat region's level by rise_fraction, with its Monte Carlo
interval; a curve gets one only where the design's threshold knee (knee_threshold.py) finds a
flat region and a rise beyond the intervals. The threshold knee itself is kept as the design
knee (knee_design_gauge_pa, c_re_design); the hinge fit and Kneedle (knee_methods.py) are
cross-checks (knee_hinge_*, knee_kneedle_*, c_re_spread_*), never used for C_re. The slowdown
table repeats the curve knee at every slowdown of fit.knee.slowdowns.

`c_re` turns a knee (absolute Pa) into the paper's gauge ratio (eq. 10) and the absolute one,
beside the critical pressure ratio C_r of eq. 2. Pure computation: no files, no params.yaml.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pipeline.analysis.knee_methods import HingeParams, KneeFit, fit_knee, kneedle
from pipeline.analysis.knee_params import STATUS_OK, STATUS_TOO_FEW, KneeParams
from pipeline.analysis.knee_threshold import Levels, levels_of, threshold_knee
from pipeline.analysis.kneecurve import INTERVAL_METHOD, CurveKnee, curve_knee, monotone_curve
from pipeline.analysis.rounding import format_interval
from pipeline.cache.memo import Memo, no_memo
from pipeline.errors import AnalysisError
from pipeline.model.physics import critical_ratio
from pipeline.schema import KAPPA_AIR, P_ATM_DEFAULT_PA, PA_PER_BAR


@dataclass(frozen=True)
class CRe:
    """The limit pressure ratio of a knee (eq. 10): gauge (as the paper) and absolute.

    c_re = p_r0(knee) / P_s in gauge terms; c_re_abs the same in absolute pressures;
    c_r the critical pressure ratio of eq. 2; c_re_abs - c_r says how close they are.
    """

    c_re: float
    c_re_lo: float
    c_re_hi: float
    c_re_abs: float
    c_re_abs_lo: float
    c_re_abs_hi: float
    c_r: float
    c_r_in_interval: bool

    @property
    def c_re_abs_minus_c_r(self) -> float:
        return self.c_re_abs - self.c_r


def critical_pressure_ratio(kappa: float = KAPPA_AIR) -> float:
    """Eq. 2: C_r = (2 / (k + 1))^(k / (k - 1)), 0.5283 for air (k = 1.4)."""
    if not kappa > 1:
        raise AnalysisError(f"heat capacity ratio k = {kappa} must be above 1")
    return critical_ratio(kappa)


def c_re(knee: KneeFit, p_s_pa: float, p_atm_pa: float, kappa: float = KAPPA_AIR) -> CRe:
    """C_re of a knee (absolute Pa) at absolute supply `p_s_pa` and ambient `p_atm_pa`.

    Gauge ratio (eq. 10, as the paper): (knee - p_atm) / (P_s - p_atm); absolute ratio
    knee / P_s; both with the knee's interval (P_s taken as exact). Raises AnalysisError if
    the knee is not "ok" or the supply is not above ambient.
    """
    if not knee.ok:
        raise AnalysisError(f"no C_re for a knee with status {knee.status!r}: {knee.reason}")
    if not p_s_pa > p_atm_pa > 0:
        raise AnalysisError(f"supply {p_s_pa} Pa abs must exceed ambient {p_atm_pa} Pa > 0")
    ps_g = p_s_pa - p_atm_pa
    cr = critical_pressure_ratio(kappa)
    lo_abs, hi_abs = knee.knee_lo_pa / p_s_pa, knee.knee_hi_pa / p_s_pa
    return CRe(c_re=(knee.knee_pa - p_atm_pa) / ps_g, c_re_lo=(knee.knee_lo_pa - p_atm_pa) / ps_g,
               c_re_hi=(knee.knee_hi_pa - p_atm_pa) / ps_g, c_re_abs=knee.knee_pa / p_s_pa,
               c_re_abs_lo=lo_abs, c_re_abs_hi=hi_abs, c_r=cr,
               c_r_in_interval=bool(lo_abs <= cr <= hi_abs))


# --- steps table -> knee table -------------------------------------------------------------

GROUP_COLUMNS = ("source", "rig_id", "p_s_gauge_pa")
KNEE_COLUMNS = (
    "source", "rig_id", "p_s_gauge_pa", "knee_gauge_pa", "knee_lo_gauge_pa", "knee_hi_gauge_pa",
    "c_re", "c_re_lo", "c_re_hi", "c_re_abs", "c_re_abs_lo", "c_re_abs_hi", "c_r",
    "c_re_abs_minus_c_r", "c_r_in_interval", "status", "reason", "knee_method",
    "interval_method", "n_runs", "n_used", "n_censored", "n_levels", "tau_flat_s",
    "tau_threshold_s", "knee_from_censored", "interval_open", "se_scale_flat", "tau_at_knee_s",
    "slope_below_s_pa", "slope_above_s_pa", "knee_hinge_gauge_pa", "knee_hinge_lo_gauge_pa",
    "knee_hinge_hi_gauge_pa", "hinge_status", "c_re_hinge", "p_value", "sup_f",
    "knee_candidate_gauge_pa", "knee_se_wald_pa", "knee_kneedle_gauge_pa", "c_re_kneedle",
    "p_atm_pa", "confidence", "excluded",
    # issue 25: the curve knee (c_re, knee_* above) beside the design's, the spread, advice
    "rise_fraction", "knee_design_gauge_pa", "c_re_design", "c_re_text", "c_re_hinge_lo",
    "c_re_hinge_hi", "c_re_spread_lo", "c_re_spread_hi", "interp_half_width_pa",
    "design_advice",
)
SLOWDOWN_COLUMNS = (
    "source", "rig_id", "p_s_gauge_pa", "slowdown", "primary", "status", "reason",
    "knee_gauge_pa", "knee_lo_gauge_pa", "knee_hi_gauge_pa", "c_re", "c_re_lo", "c_re_hi",
    "c_re_text", "c_re_design", "knee_design_gauge_pa", "interp_half_width_pa",
    "interval_method", "interval_open", "design_advice", "add_levels_gauge_pa", "c_re_hinge",
    "c_re_hinge_lo", "c_re_hinge_hi", "c_re_kneedle", "c_re_spread_lo", "c_re_spread_hi",
    "tau_flat_s", "tau_threshold_s", "confidence",
)
KNEE_METHOD = "threshold"   # first p_r0 where tau_c exceeds its flat level by rise_fraction
SE_FLOOR_S = 1e-4   # hinge cross-check weights: deterministic runs (se 0) count equally


def _roles(steps):
    """knee_role per row: 'measured', 'censored' or 'excluded' (tables written before the
    role existed: status ok is measured)."""
    if "knee_role" in steps.columns:
        return steps["knee_role"].fillna("excluded").astype(str)
    return steps["status"].map(lambda st: "measured" if st == STATUS_OK else "excluded")


def knee_table(steps, params: KneeParams, seed: int, kappa: float = KAPPA_AIR,
               memo: Memo = no_memo):
    """knee_tables(...)[0]: the knee table alone."""
    return knee_tables(steps, params, seed, kappa, memo=memo)[0]


def _level_abscissae(use, lv: "Levels") -> tuple[np.ndarray, np.ndarray]:
    """(measured p_r0 per level, its se), gauge Pa: the mean over the level's runs of the
    reservoir pressure measured before the step (steps.csv p_r0_measured_gauge_pa, se_p_r0_pa)
    where known, else the nominal p_r0 with se 0."""
    p_nom = use["p_r0_gauge_pa"].to_numpy(float)
    meas = (use["p_r0_measured_gauge_pa"].to_numpy(float)
            if "p_r0_measured_gauge_pa" in use.columns else np.full(p_nom.size, np.nan))
    se = (use["se_p_r0_pa"].to_numpy(float) if "se_p_r0_pa" in use.columns
          else np.full(p_nom.size, np.nan))
    p_out, se_out = [], []
    for q in lv.p_pa:
        at = (p_nom == q) & np.isfinite(meas)
        if at.any():
            p_out.append(float(np.mean(meas[at])))
            ss = np.nan_to_num(se[at], nan=0.0)
            spread = float(np.std(meas[at], ddof=1)) / math.sqrt(at.sum()) if at.sum() > 1 else 0.0
            se_out.append(max(math.sqrt(float(np.mean(ss ** 2)) / at.sum()), spread))
        else:
            p_out.append(float(q))
            se_out.append(0.0)
    p_out = np.array(p_out)
    if np.any(np.diff(p_out) <= 0):      # measured values out of order: keep the nominal
        return np.asarray(lv.p_pa, float), np.array(se_out)
    return p_out, np.array(se_out)


def knee_tables(steps, params: KneeParams, seed: int, kappa: float = KAPPA_AIR,
                memo: Memo = no_memo):
    """(knee table, slowdown table). One knee row per (source, rig_id, nominal supply pressure) from a steps table.

    Rows are as `fit_step_run` returns them; runs of different sources (rig, sim, emulated) or
    rigs are different cylinders and never share a curve (missing source/rig_id columns count
    as one value). Runs whose knee_role is "measured" or "censored" enter the curve (censored:
    tau_c above its lower bound); every excluded run is listed in `excluded` with its status.
    The knee is `threshold_knee` (column knee_method); the hinge fit (knee_hinge_*, p_value)
    and Kneedle are cross-checks. Runs with source=sim are deterministic: no interval.
    Columns: KNEE_COLUMNS; pressures gauge Pa. Each group gets its own rng,
    numpy.random.default_rng([seed, supply in Pa]).

    memo: where each curve's rows are cached ("knee_curve", pipeline.cache.memo), keyed by
    exactly what the curve reads: its group key, the CURVE_FLOAT_COLUMNS and
    CURVE_TEXT_COLUMNS of its rows (curve_inputs; the computation sees only those), params,
    seed and kappa. The same rows with or without it.
    """
    import pandas as pd

    if len(steps) == 0:  # no step runs at all (a night of cyclic runs): an empty table
        return (pd.DataFrame(columns=list(KNEE_COLUMNS)),
                pd.DataFrame(columns=list(SLOWDOWN_COLUMNS)))
    need = {"p_s_gauge_pa", "p_r0_gauge_pa", "p_atm_pa", "tau_c_s", "se_tau_c_s", "status"}
    missing = sorted(need - set(steps.columns))
    if missing:
        raise AnalysisError(f"steps table lacks column(s) {', '.join(missing)}")
    steps = steps.copy()
    for col in ("source", "rig_id"):
        steps[col] = steps[col].fillna("").astype(str) if col in steps.columns else ""
    steps["_role"] = _roles(steps)
    if "tau_c_lower_bound_s" not in steps.columns:
        steps["tau_c_lower_bound_s"] = math.nan
    rows, srows = [], []
    for (source, rig_id, p_s_g), grp in steps.groupby(list(GROUP_COLUMNS), sort=True):
        g = curve_inputs(grp)
        key = (str(source), str(rig_id), float(p_s_g), g, params, int(seed), float(kappa))
        row, srs = memo("knee_curve", key,
                        lambda: _curve_rows(str(source), str(rig_id), float(p_s_g), g, params,
                                            seed, kappa, memo))
        rows.append(row)
        srows += srs
    return (pd.DataFrame(rows, columns=list(KNEE_COLUMNS)),
            pd.DataFrame(srows, columns=list(SLOWDOWN_COLUMNS)))


#: the columns of a steps table that one curve's rows depend on (absent ones read as NaN / ""):
#: curve_inputs passes only these to _curve_rows, so a cache key over them is complete
CURVE_FLOAT_COLUMNS = ("p_r0_gauge_pa", "p_atm_pa", "tau_c_s", "tau_c_lower_bound_s",
                       "se_tau_c_s", "p_r0_measured_gauge_pa", "se_p_r0_pa")
CURVE_TEXT_COLUMNS = ("run_id", "status", "_role")


def curve_inputs(grp):
    """The rows of one curve as _curve_rows reads them: CURVE_FLOAT_COLUMNS as float (absent:
    NaN), CURVE_TEXT_COLUMNS as text (absent run_id: ""), in the table's order."""
    import pandas as pd

    n = len(grp)
    out = {c: (grp[c].to_numpy(float) if c in grp.columns else np.full(n, math.nan))
           for c in CURVE_FLOAT_COLUMNS}
    for c in CURVE_TEXT_COLUMNS:
        out[c] = [f"{v}" for v in grp[c].tolist()] if c in grp.columns else [""] * n
    return pd.DataFrame(out)


def _curve_rows(source: str, rig_id: str, p_s_g: float, grp, params: KneeParams, seed: int,
                kappa: float, memo: Memo = no_memo) -> tuple[dict, list[dict]]:
    """The knee row and the slowdown rows of one (source, rig, supply) curve from its rows
    (curve_inputs). The hinge cross-check and Kneedle come through `memo` ("knee_hinge"),
    keyed by exactly what they read (the measured levels, HingeParams, the hinge's seed): a
    change of a knee parameter the hinge does not read (rise_fraction) refits neither and
    imports no lmfit."""
    use = grp[grp["_role"].isin(["measured", "censored"])]
    cen = (use["_role"] == "censored").to_numpy()
    excl = grp[~grp["_role"].isin(["measured", "censored"])]
    p_atm = float(np.median(grp["p_atm_pa"])) if len(grp) else P_ATM_DEFAULT_PA
    deterministic = source == "sim"
    row = {c: math.nan for c in KNEE_COLUMNS}
    row.update(source=source, rig_id=rig_id, p_s_gauge_pa=float(p_s_g), n_runs=len(grp),
               n_used=len(use), n_censored=int(cen.sum()), p_atm_pa=p_atm,
               confidence=params.confidence, c_r=critical_pressure_ratio(kappa),
               c_r_in_interval=False, interval_open=False, knee_method=KNEE_METHOD,
               knee_from_censored=False,
               interval_method=("none: deterministic simulation" if deterministic else
                                "monte_carlo_levels"),
               excluded="; ".join(f"{r.get('run_id', '')}: {r['status']}" for r in
                                  excl.to_dict("records")))
    rng = np.random.default_rng([seed, int(round(float(p_s_g)))])
    p_g = use["p_r0_gauge_pa"].to_numpy(float)
    tau = np.where(cen, use["tau_c_lower_bound_s"].to_numpy(float),
                   use["tau_c_s"].to_numpy(float))
    se = use["se_tau_c_s"].to_numpy(float)
    lv = levels_of(p_g, tau, se, cen)
    tk = threshold_knee(lv, float(p_s_g), params, rng, deterministic=deterministic)
    row.update(status=tk.status, reason=tk.reason, n_levels=int(lv.p_pa.size),
               tau_flat_s=tk.tau_flat_s, tau_threshold_s=tk.tau_threshold_s,
               knee_from_censored=tk.from_censored, interval_open=tk.interval_open,
               se_scale_flat=tk.se_scale)
    # the hinge cross-check (its own rng stream) on the measured levels (a hinge has no
    # place for a lower bound)
    meas = ~lv.censored
    if meas.sum() >= 2:
        se_h = np.maximum(lv.se_s[meas], SE_FLOOR_S)
        x_h, y_h, hp = lv.p_pa[meas] + p_atm, lv.value_s[meas], HingeParams.of(params)
        h_seed = [int(seed), int(round(float(p_s_g))), 1]
        hf, kd_abs = memo("knee_hinge", (x_h, y_h, se_h, hp, h_seed),
                          lambda: (fit_knee(x_h, y_h, se_h, hp, np.random.default_rng(h_seed)),
                                   kneedle(x_h, y_h)))
        row.update(hinge_status=hf.status, p_value=hf.p_value, sup_f=hf.sup_f,
                   knee_candidate_gauge_pa=hf.knee_candidate_pa - p_atm,
                   knee_se_wald_pa=hf.knee_se_wald_pa)
        if hf.ok:
            row.update(knee_hinge_gauge_pa=hf.knee_pa - p_atm,
                       knee_hinge_lo_gauge_pa=hf.knee_lo_pa - p_atm,
                       knee_hinge_hi_gauge_pa=hf.knee_hi_pa - p_atm,
                       c_re_hinge=(hf.knee_pa - p_atm) / float(p_s_g))
        kd = kd_abs - p_atm
        row.update(knee_kneedle_gauge_pa=kd, c_re_kneedle=kd / float(p_s_g))
    else:                       # one measured level or none: no hinge, and the row says why
        row.update(hinge_status=STATUS_TOO_FEW)
    if math.isfinite(row["knee_hinge_lo_gauge_pa"]):
        row.update(c_re_hinge_lo=row["knee_hinge_lo_gauge_pa"] / float(p_s_g),
                   c_re_hinge_hi=row["knee_hinge_hi_gauge_pa"] / float(p_s_g))
    # the curve knee at every slowdown (kneecurve.py); the primary one is THE C_re
    curves = _curve_knees(lv, use, float(p_s_g), params, tk, deterministic,
                          np.random.default_rng([seed, int(round(float(p_s_g))), 2]))
    primary = curves[_primary_index(params)]
    row.update(rise_fraction=params.rise_fraction, design_advice=primary.design_advice)
    srows = [_slowdown_row(ck, row, float(p_s_g), params, deterministic) for ck in curves]
    if tk.status == STATUS_OK and primary.status == STATUS_OK:
        row.update(knee_design_gauge_pa=tk.knee_pa, c_re_design=tk.knee_pa / float(p_s_g),
                   interp_half_width_pa=primary.interp_half_width_pa)
        tk = replace(tk, knee_pa=primary.knee_pa, knee_lo_pa=primary.knee_lo_pa,
                     knee_hi_pa=primary.knee_hi_pa,
                     interval_open=tk.interval_open or primary.interval_open)
        row.update(interval_open=tk.interval_open)
    if tk.status == STATUS_OK:
        knee_abs = tk.knee_pa + p_atm
        lo_abs = (tk.knee_lo_pa if math.isfinite(tk.knee_lo_pa) else math.nan) + p_atm
        hi_abs = (tk.knee_hi_pa if math.isfinite(tk.knee_hi_pa) else math.nan) + p_atm
        fit = KneeFit(STATUS_OK, "", n_points=len(use), n_levels=int(lv.p_pa.size),
                      knee_pa=knee_abs, knee_lo_pa=lo_abs, knee_hi_pa=hi_abs)
        c = c_re(fit, float(p_s_g) + p_atm, p_atm, kappa)
        # a curve to draw: flat level to the knee, then to the last level
        top = int(np.argmax(lv.p_pa))
        s1 = (tk.tau_threshold_s - tk.tau_flat_s) / max(tk.knee_pa - float(lv.p_pa[0]), 1.0)
        s2 = ((lv.value_s[top] - tk.tau_threshold_s) / max(float(lv.p_pa[top]) - tk.knee_pa,
                                                            1.0))
        row.update(knee_gauge_pa=tk.knee_pa, knee_lo_gauge_pa=tk.knee_lo_pa,
                   knee_hi_gauge_pa=tk.knee_hi_pa, c_re=c.c_re, c_re_lo=c.c_re_lo,
                   c_re_hi=c.c_re_hi, c_re_abs=c.c_re_abs, c_re_abs_lo=c.c_re_abs_lo,
                   c_re_abs_hi=c.c_re_abs_hi, c_re_abs_minus_c_r=c.c_re_abs_minus_c_r,
                   c_r_in_interval=(c.c_r_in_interval if not deterministic else
                                    bool(abs(c.c_re_abs - c.c_r) < 1e-12)),
                   tau_at_knee_s=tk.tau_threshold_s, slope_below_s_pa=s1,
                   slope_above_s_pa=s2,
                   c_re_text=format_interval(c.c_re, c.c_re_lo, c.c_re_hi))
        spread = [x for x in (c.c_re, row["c_re_hinge"], row["c_re_kneedle"])
                  if math.isfinite(x)]
        row.update(c_re_spread_lo=min(spread), c_re_spread_hi=max(spread))
    if not deterministic and tk.status == STATUS_OK:
        row["interval_method"] = f"{INTERVAL_METHOD} (se x {tk.se_scale:.3g})"
    return row, srows


def knee_curve(group, grid_pa) -> np.ndarray:
    """tau_c (s) at `grid_pa` (gauge Pa) of the curve the knee is read from: one (source, rig,
    supply) group of a steps table, its runs that enter the knee (knee_role measured or
    censored, a censored run at its lower bound) aggregated into levels at their measured
    p_r0 (as knee_tables does), the weighted isotonic fit through them and the monotone cubic
    between them (kneecurve.monotone_curve). NaN outside the levels; all NaN with fewer than
    two levels. For drawing the curve beside the knee it gives."""
    from scipy.interpolate import CubicHermiteSpline

    g = group.copy()
    g["_role"] = _roles(g)
    use = g[g["_role"].isin(["measured", "censored"])]
    grid = np.asarray(grid_pa, float)
    out = np.full(grid.shape, math.nan)
    if len(use) == 0:
        return out
    cen = (use["_role"] == "censored").to_numpy()
    lower = (use["tau_c_lower_bound_s"].to_numpy(float) if "tau_c_lower_bound_s" in use.columns
             else np.full(len(use), math.nan))
    tau = np.where(cen, lower, use["tau_c_s"].to_numpy(float))
    lv = levels_of(use["p_r0_gauge_pa"].to_numpy(float), tau,
                   use["se_tau_c_s"].to_numpy(float), cen)
    if lv.p_pa.size < 2:
        return out
    p_meas, _ = _level_abscissae(use, lv)
    y, d = monotone_curve(p_meas, lv.value_s, lv.se_s)
    inside = (grid >= p_meas[0]) & (grid <= p_meas[-1])
    out[inside] = CubicHermiteSpline(p_meas, y, d)(grid[inside])
    return out


def deterministic_knee(levels: "Levels", p_s_gauge_pa: float, params: KneeParams) -> float:
    """The knee (gauge Pa) that knee_table gives a deterministic curve (source sim): the
    monotone curve's crossing at the primary slowdown, where threshold_knee finds a knee; NaN
    otherwise. For the decision's what-if sweeps and their calibration draws."""
    tk = threshold_knee(levels, p_s_gauge_pa, params, np.random.default_rng(params.seed),
                        deterministic=True)
    if tk.status != STATUS_OK:
        return math.nan
    flat = (levels.p_pa <= params.flat_fraction_of_supply * p_s_gauge_pa) & ~levels.censored
    ck = curve_knee(levels.p_pa, levels.value_s, levels.se_s, levels.censored,
                    np.zeros(levels.p_pa.size), flat, p_s_gauge_pa, params.rise_fraction,
                    draws=params.interval_draws, confidence=params.confidence, se_scale=1.0,
                    max_interp_c_re=params.max_interp_c_re, rng=None, deterministic=True)
    return ck.knee_pa if ck.status == STATUS_OK else math.nan


def deterministic_knees(levels: "Levels", values_s, p_s_gauge_pa: float,
                        params: KneeParams) -> np.ndarray:
    """deterministic_knee of `levels` with its values replaced by each row of `values_s`
    (draws x levels; the abscissae, se and censored levels shared), the same bits, in one
    compiled loop (kneecurve_kernels.deterministic_knees): the what-if table knee-fits each
    calibration draw's shifted curve, some 5 600 curves in a knee parameter's `dvc exp run`,
    ~0.15 ms each through deterministic_knee's Python (issue 29). NaN where it has none."""
    from pipeline.analysis.knee_threshold import _z
    from pipeline.analysis.kneecurve import _kernels

    vals = np.ascontiguousarray(values_s, dtype=np.float64)
    if vals.ndim != 2 or vals.shape[1] != levels.p_pa.size:
        raise AnalysisError(f"deterministic_knees: values of shape {vals.shape} for a curve of "
                            f"{levels.p_pa.size} levels (expected draws x levels)")
    p = np.ascontiguousarray(levels.p_pa, dtype=np.float64)
    cen = np.ascontiguousarray(levels.censored, dtype=np.bool_)
    se = np.asarray(levels.se_s, float)
    flat = np.ascontiguousarray((p <= params.flat_fraction_of_supply * p_s_gauge_pa) & ~cen)
    if p.size < params.min_points or flat.sum() < 2 or vals.shape[0] == 0:
        return np.full(vals.shape[0], math.nan)     # threshold_knee: too few levels, no flat
    z = _z(params.confidence)
    zse_flat = z * (math.sqrt(float(np.sum(se[flat] ** 2))) / int(flat.sum()))
    return _kernels().deterministic_knees(
        p, vals, np.ascontiguousarray(np.nan_to_num(se, nan=0.0)), cen, flat, float(zse_flat),
        np.ascontiguousarray(z * se, dtype=np.float64), float(params.rise_fraction))


def load_knee_kernels() -> None:
    """Load the knee's compiled kernels into this process now (numba's import and the cached
    machine code of the signatures the knee calls: ~0.45 s of CPU, paid by the first knee of
    a process otherwise). A stage that then forks worker processes hands them the loaded
    code, instead of each worker loading it again for its first knee (validate's pool)."""
    from pipeline.analysis.kneecurve import _kernels

    k = _kernels()
    p = np.arange(6.0) * PA_PER_BAR
    v = np.array([0.6, 0.6, 0.6, 0.7, 0.9, 1.2])
    se = np.full(6, 0.01)
    flat = np.array([True, True, False, False, False, False])
    draws = np.ascontiguousarray(np.tile(v, (2, 1)))
    k.crossings(p, v, se, flat, 0.05)
    k.draw_knees(p, np.ascontiguousarray(np.tile(p, (2, 1))), draws, se, flat, 0.05,
                 np.zeros(2), float(p[-1]))
    k.deterministic_knees(p, draws, se, np.zeros(6, np.bool_), flat, 0.0, se, 0.05)


def _primary_index(params: KneeParams) -> int:
    return list(_slowdowns(params)).index(params.rise_fraction)


def _slowdowns(params: KneeParams) -> tuple[float, ...]:
    """The slowdowns of the slowdown table, the primary rise_fraction always among them."""
    s = set(params.slowdowns)
    if not any(math.isclose(x, params.rise_fraction) for x in s):
        s.add(params.rise_fraction)
    return tuple(sorted(s, key=float))


def _curve_knees(lv: "Levels", use, p_s_g: float, params: KneeParams, tk, deterministic: bool,
                 rng: np.random.Generator) -> list:
    """curve_knee per slowdown of one curve (CurveKnee with a status when it has none)."""
    p_meas, p_se = _level_abscissae(use, lv)
    flat = (lv.p_pa <= params.flat_fraction_of_supply * p_s_g) & ~lv.censored
    out = []
    for s in _slowdowns(params):
        if lv.p_pa.size < params.min_points:
            out.append(CurveKnee(s, STATUS_TOO_FEW, f"{lv.p_pa.size} distinct p_r0 levels; "
                                 f"need at least {params.min_points}"))
            continue
        out.append(curve_knee(p_meas, lv.value_s, lv.se_s, lv.censored, p_se, flat, p_s_g, s,
                              draws=params.interval_draws, confidence=params.confidence,
                              se_scale=(tk.se_scale if math.isfinite(tk.se_scale) else 1.0),
                              max_interp_c_re=params.max_interp_c_re, rng=rng,
                              deterministic=deterministic))
    return out


def _slowdown_row(ck, row: dict, p_s_g: float, params: KneeParams, deterministic: bool) -> dict:
    c = (ck.knee_pa / p_s_g, ck.knee_lo_pa / p_s_g, ck.knee_hi_pa / p_s_g)
    spread = [x for x in (c[0], row["c_re_hinge"], row["c_re_kneedle"]) if math.isfinite(x)]
    return {"source": row["source"], "rig_id": row["rig_id"], "p_s_gauge_pa": p_s_g,
            "slowdown": ck.slowdown, "primary": math.isclose(ck.slowdown, params.rise_fraction),
            "status": ck.status, "reason": ck.reason, "knee_gauge_pa": ck.knee_pa,
            "knee_lo_gauge_pa": ck.knee_lo_pa, "knee_hi_gauge_pa": ck.knee_hi_pa,
            "c_re": c[0], "c_re_lo": c[1], "c_re_hi": c[2],
            "c_re_text": format_interval(*c) if ck.status == STATUS_OK else "n/a",
            "c_re_design": ck.knee_design_pa / p_s_g, "knee_design_gauge_pa": ck.knee_design_pa,
            "interp_half_width_pa": ck.interp_half_width_pa,
            "interval_method": ("none: deterministic simulation" if deterministic
                                else INTERVAL_METHOD),
            "interval_open": ck.interval_open, "design_advice": ck.design_advice,
            "add_levels_gauge_pa": ";".join(f"{q:.0f}" for q in ck.add_levels_pa),
            "c_re_hinge": row["c_re_hinge"], "c_re_hinge_lo": row["c_re_hinge_lo"],
            "c_re_hinge_hi": row["c_re_hinge_hi"], "c_re_kneedle": row["c_re_kneedle"],
            "c_re_spread_lo": min(spread) if spread else math.nan,
            "c_re_spread_hi": max(spread) if spread else math.nan,
            "tau_flat_s": ck.tau_flat_s, "tau_threshold_s": ck.tau_threshold_s,
            "confidence": params.confidence}

