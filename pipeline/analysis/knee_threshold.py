"""The levels of one tau_c(p_r0) curve and its design knee: the threshold crossing of the chord.

`levels_of` aggregates a curve's runs into one value per distinct p_r0 (censored levels at
their lower bound). `threshold_knee` finds the first level whose tau_c exceeds the flat
region's mean by rise_fraction and interpolates linearly (the chord) to the level before: the
knee "of the design", which moves with where the levels lie. knee.py uses its status to decide
whether a curve has a knee at all (flat region, rise beyond the intervals) and its Birge ratio
to scale the levels' errors; the knee value C_re is read from is the monotone curve's crossing
(kneecurve.py). Pure computation: arrays in, frozen results out.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from pipeline.analysis.knee_params import (STATUS_NO_FLAT, STATUS_NO_RISE, STATUS_OK,
                                           STATUS_RISE_FROM_FIRST, STATUS_TOO_FEW,
                                           STATUS_WITHIN_NOISE, KneeParams)
from pipeline.analysis.quantiles import norm_ppf


@dataclass(frozen=True)
class Levels:
    """tau_c per distinct p_r0 of one curve (gauge Pa, s). value: mean of the measured runs or,
    where every run at a level is censored, the smallest lower bound (censored True); se: the
    level's standard error (the larger of the runs' own and the spread of repeats), 0 when
    deterministic; n: runs."""

    p_pa: np.ndarray
    value_s: np.ndarray
    se_s: np.ndarray
    censored: np.ndarray
    n: np.ndarray


def levels_of(p_r0_pa, tau_s, se_s, censored) -> Levels:
    """Aggregate runs into levels. Repeated measured runs: mean, se = max(rms(se) / sqrt(n),
    sd / sqrt(n)) (the spread of repeats where it is larger than the runs' own intervals)."""
    p = np.asarray(p_r0_pa, float)
    y = np.asarray(tau_s, float)
    se = np.nan_to_num(np.asarray(se_s, float), nan=0.0)
    cen = np.asarray(censored, bool)
    lv = np.unique(p)
    val, sev, cv, nv = [], [], [], []
    for q in lv:
        at = p == q
        meas = at & ~cen & np.isfinite(y)
        if meas.any():
            yy, ss = y[meas], se[meas]
            k = yy.size
            own = math.sqrt(float(np.mean(ss ** 2)) / k)
            spread = float(np.std(yy, ddof=1)) / math.sqrt(k) if k > 1 else 0.0
            val.append(float(yy.mean()))
            sev.append(max(own, spread))
            cv.append(False)
        else:
            val.append(float(np.min(y[at])))
            sev.append(0.0)
            cv.append(True)
        nv.append(int(at.sum()))
    return Levels(lv, np.array(val), np.array(sev), np.array(cv), np.array(nv))


def _threshold_crossing(p, v, cen, flat, rise_fraction):
    """(knee, j, thr) for one set of level values: the first level j above flat (1 + f),
    knee linearly interpolated between j - 1 and j (a censored j uses its lower bound: the
    knee is then an upper bound). knee NaN if no level exceeds the threshold."""
    flat_lvl = float(np.mean(v[flat]))
    thr = flat_lvl * (1.0 + rise_fraction)
    above = v > thr
    if not above.any():
        return math.nan, -1, thr, flat_lvl
    j = int(np.argmax(above))
    if j == 0:
        return float(p[0]), 0, thr, flat_lvl
    frac = (thr - v[j - 1]) / (v[j] - v[j - 1])
    return float(p[j - 1] + frac * (p[j] - p[j - 1])), j, thr, flat_lvl


@functools.lru_cache(maxsize=16)
def _z(confidence: float) -> float:
    """The two-sided normal quantile of `confidence` (the same float each call: computed once
    per process, not once per curve: the what-if table knee-fits thousands of draws)."""
    return norm_ppf(0.5 + confidence / 2)


@dataclass(frozen=True)
class ThresholdKnee:
    status: str
    reason: str
    knee_pa: float = math.nan
    knee_lo_pa: float = math.nan
    knee_hi_pa: float = math.nan
    tau_flat_s: float = math.nan
    tau_threshold_s: float = math.nan
    from_censored: bool = False
    interval_open: bool = False
    n_censored_levels: int = 0
    se_scale: float = math.nan


def threshold_knee(levels: Levels, p_s_gauge_pa: float, params: KneeParams,
                   rng: np.random.Generator, *, deterministic: bool = False) -> ThresholdKnee:
    """The knee of one curve: the p_r0 (gauge) at which tau_c first exceeds the mean of the
    flat region (p_r0 <= flat_fraction_of_supply P_s) by rise_fraction, linearly interpolated
    between levels; censored levels count with their lower bound. Interval: percentiles of the
    knee over `interval_draws` draws of the measured levels from N(value, se) (none when
    deterministic). Status "ok", "too_few_points", "no_flat_region" (fewer than two measured
    levels in it, or tau_c already above the threshold there: rise_from_first_point),
    "no_rise" (no level above the threshold) or "rise_within_intervals" (no level above the
    threshold by more than its own and the flat level's interval)."""
    p, v, se, cen = levels.p_pa, levels.value_s, levels.se_s, levels.censored
    n_cen = int(cen.sum())
    if p.size < params.min_points:
        return ThresholdKnee(STATUS_TOO_FEW, f"{p.size} distinct p_r0 levels; need at least "
                                             f"{params.min_points}", n_censored_levels=n_cen)
    flat = (p <= params.flat_fraction_of_supply * p_s_gauge_pa) & ~cen
    if flat.sum() < 2:
        return ThresholdKnee(STATUS_NO_FLAT, f"{int(flat.sum())} measured level(s) at p_r0 <= "
                             f"{params.flat_fraction_of_supply:g} P_s; need 2 for the flat "
                             f"level", n_censored_levels=n_cen)
    knee, j, thr, flat_lvl = _threshold_crossing(p, v, cen, flat, params.rise_fraction)
    base = dict(tau_flat_s=flat_lvl, tau_threshold_s=thr, n_censored_levels=n_cen)
    if j < 0:
        return ThresholdKnee(STATUS_NO_RISE, f"no level exceeds the flat tau_c {flat_lvl:.4g} s "
                             f"by {params.rise_fraction:g} (threshold {thr:.4g} s)", **base)
    if flat[j] or j == 0:
        return ThresholdKnee(STATUS_RISE_FROM_FIRST, f"tau_c exceeds the threshold {thr:.4g} s "
                             f"already at p_r0 = {p[j]:.4g} Pa, inside the flat region: no flat "
                             f"part", **base)
    z = _z(params.confidence)
    se_flat = math.sqrt(float(np.sum(se[flat] ** 2))) / int(flat.sum())
    thr_hi = (flat_lvl + z * se_flat) * (1 + params.rise_fraction)
    lower = np.where(cen, v, v - z * se)
    if not np.any(lower[j:] > thr_hi):
        return ThresholdKnee(STATUS_WITHIN_NOISE, f"tau_c passes the threshold {thr:.4g} s, but "
                             f"no level lies above it by more than the intervals", **base)
    lo = hi = math.nan
    interval_open = False
    scale = 1.0
    if not deterministic:
        # the flat levels are repeats of one physical response: where their scatter exceeds
        # what their intervals say (Birge ratio above 1), every level's se is scaled by it
        fv, fs = v[flat], se[flat]
        if fv.size >= 2 and np.all(fs > 0):
            chi2 = float(np.sum(((fv - fv.mean()) / fs) ** 2))
            scale = max(1.0, math.sqrt(chi2 / (fv.size - 1)))
        draws = rng.standard_normal((params.interval_draws, p.size)) * se * scale + v
        draws[:, cen] = v[cen]
        ks = np.array([_threshold_crossing(p, d, cen, flat, params.rise_fraction)[0]
                       for d in draws])
        missing = ~np.isfinite(ks)
        ks = np.where(missing, p[-1], ks)          # no crossing in range: above the top level
        a = 1.0 - params.confidence
        lo, hi = (float(q) for q in np.quantile(ks, [a / 2, 1 - a / 2]))
        lo, hi = min(lo, knee), max(hi, knee)
        interval_open = bool(missing.mean() > a / 2 or bool(cen[j]))
    return ThresholdKnee(STATUS_OK, "", knee_pa=knee, knee_lo_pa=lo, knee_hi_pa=hi,
                         from_censored=bool(cen[j]), interval_open=interval_open,
                         se_scale=scale, **base)
