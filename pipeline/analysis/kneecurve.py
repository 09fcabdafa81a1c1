"""The knee of the tau_c(p_r0) CURVE (not of the sweep design) at an acceptable slowdown s.

C_re(s) = p_r0(knee) / P_s where the smooth monotone curve tau_c(p_r0) first reaches
tau_flat (1 + s), tau_flat the mean of the flat-region levels (p_r0 <= flat_fraction P_s).

The curve: the weighted isotonic (non-decreasing) regression of the level values (weights
1 / se^2; a censored level enters with its lower bound), interpolated by the monotone cubic
(PCHIP) through it, so the curve is smooth between levels and never falls; its crossing of
the threshold is found by root bracketing inside the pair of levels around it.

The interval propagates, per Monte Carlo draw, the noise of every level's tau_c (se scaled by
the flat levels' Birge ratio, as the design knee does), the measured p_r0 of every level with
its error (errors in variables: the abscissae are drawn too) and the interpolation error.
The interpolation error between two levels is not noise: it is taken as the distance between
the curve's crossing and the chord's (linear interpolation, the design knee), an estimate of
the error of the lower-order interpolant used as the error of the higher-order one (so it is
conservative), drawn uniformly within +-that distance (`interp_half_width_pa`). When that part
makes the interval wider in C_re than `max_interp_c_re`, the design is too coarse there and
`design_advice` names the p_r0 levels to add (the midpoints of the levels around the knee).

This is the knee C_re is read from (knee.py's knee_tables calls it per curve and slowdown; the
hinge and Kneedle of knee_methods.py are cross-checks). Pure computation: arrays in, frozen
results out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.analysis.knee_params import (STATUS_NO_FLAT, STATUS_NO_RISE, STATUS_OK,
                                           STATUS_RISE_FROM_FIRST)
from pipeline.schema import PA_PER_BAR

INTERVAL_METHOD = "monotone_curve_mc"


@dataclass(frozen=True)
class CurveKnee:
    """One slowdown of one curve. Pressures gauge Pa; NaN where unknown."""

    slowdown: float
    status: str
    reason: str
    knee_pa: float = math.nan
    knee_lo_pa: float = math.nan
    knee_hi_pa: float = math.nan
    knee_design_pa: float = math.nan     # chord between the two levels (the design's knee)
    interp_half_width_pa: float = math.nan
    tau_flat_s: float = math.nan
    tau_threshold_s: float = math.nan
    from_censored: bool = False
    interval_open: bool = False
    add_levels_pa: tuple = ()
    design_advice: str = ""


def _kernels():
    """The compiled arithmetic (kneecurve_kernels.py), imported on the first knee computed: a
    stage that takes its knees from the cache does not import numba."""
    from pipeline.analysis import kneecurve_kernels
    return kneecurve_kernels


def _f64(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def isotonic(y: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Weighted isotonic (non-decreasing) least-squares fit of y: pool adjacent violators."""
    return _kernels().isotonic(_f64(y), _f64(w))


def pchip_slopes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Derivatives of the monotone piecewise cubic Hermite interpolant (Fritsch-Carlson /
    Fritsch-Butland, as scipy.interpolate.PchipInterpolator) at the knots."""
    return _kernels().pchip_slopes(_f64(x), _f64(y))


def monotone_curve(p_pa: np.ndarray, value_s: np.ndarray, se_s: np.ndarray):
    """(y, slopes): the weighted isotonic fit through the levels (p sorted, distinct; se 0,
    deterministic, counts as equal weights) and the monotone cubic's slopes at the levels."""
    return _kernels().monotone_curve(_f64(p_pa), _f64(value_s), _f64(se_s))


def _hermite_root(a, b, ya, yb, da, db, thr) -> float:
    """The p in [a, b] where the cubic Hermite segment (values ya, yb, slopes da, db; monotone
    non-decreasing) first reaches thr (ya < thr <= yb)."""
    return float(_kernels().hermite_root(float(a), float(b), float(ya), float(yb), float(da),
                                         float(db), float(thr)))


def _crossings(p, v, se, flat, s):
    """(curve knee, chord knee, j, thr, flat level) for one set of level values and abscissae
    (p sorted). j: first level above the threshold on the monotone fit (-1: none)."""
    k, kc, j, thr, flat_lvl = _kernels().crossings(
        _f64(p), _f64(v), _f64(se), np.ascontiguousarray(flat, dtype=np.bool_), float(s))
    return float(k), float(kc), int(j), float(thr), float(flat_lvl)


def curve_knee(p_pa, value_s, se_s, censored, p_se_pa, flat, p_s_gauge_pa: float,
               slowdown: float, *, draws: int, confidence: float, se_scale: float,
               max_interp_c_re: float, rng: np.random.Generator | None,
               deterministic: bool = False) -> CurveKnee:
    """The knee of the monotone curve at tau_flat (1 + slowdown) with its interval (module
    docstring). p_pa: level abscissae (measured p_r0, gauge Pa, sorted, distinct); p_se_pa their
    standard errors; flat: mask of the flat-region measured levels (at least two)."""
    p = np.asarray(p_pa, float)
    v = np.asarray(value_s, float)
    se = np.nan_to_num(np.asarray(se_s, float), nan=0.0)
    cen = np.asarray(censored, bool)
    pse = np.nan_to_num(np.asarray(p_se_pa, float), nan=0.0)
    flat = np.asarray(flat, bool)
    if flat.sum() < 2:
        return CurveKnee(slowdown, STATUS_NO_FLAT, "fewer than two measured flat levels")
    k, kc, j, thr, flat_lvl = _crossings(p, v, se, flat, slowdown)
    base = dict(tau_flat_s=flat_lvl, tau_threshold_s=thr)
    if j < 0:
        return CurveKnee(slowdown, STATUS_NO_RISE, f"the monotone curve never exceeds the flat "
                         f"tau_c {flat_lvl:.4g} s by {slowdown:g} (threshold {thr:.4g} s)", **base)
    if j == 0 or flat[j]:
        return CurveKnee(slowdown, STATUS_RISE_FROM_FIRST, f"tau_c exceeds {thr:.4g} s already "
                         f"at p_r0 = {p[j]:.4g} Pa, inside the flat region", **base)
    d_interp = abs(k - kc)
    from_cen = bool(cen[j])
    lo = hi = math.nan
    interval_open = from_cen
    if not deterministic and rng is not None:
        vd = v + rng.standard_normal((draws, v.size)) * se * se_scale
        vd[:, cen] = v[cen]
        pd_ = p + rng.standard_normal((draws, p.size)) * pse
        u = rng.uniform(-1.0, 1.0, draws)
        top = float(p[-1])
        # per draw (compiled): its abscissae sorted with its values (the levels' own p where
        # two drawn ones tie), its crossing, plus u times the curve-chord distance
        ks = _kernels().draw_knees(_f64(p), _f64(pd_), _f64(vd), _f64(se),
                                   np.ascontiguousarray(flat, dtype=np.bool_), float(slowdown),
                                   _f64(u), top)
        a = 1.0 - confidence
        lo, hi = (float(q) for q in np.quantile(ks, [a / 2, 1 - a / 2]))
        lo, hi = min(lo, k - 0.0), max(hi, k)
        interval_open = interval_open or bool(np.mean(ks >= top) > a / 2)
    # design advice: the interpolation part alone spans more than max_interp_c_re of C_re
    add: tuple = ()
    advice = ""
    if d_interp / p_s_gauge_pa > max_interp_c_re:
        a_, b_ = float(p[j - 1]), float(p[j])
        mids = [a_ + (b_ - a_) * q for q in (0.25, 0.5, 0.75)] if (b_ - a_) / p_s_gauge_pa > 0.05 \
            else [0.5 * (a_ + b_)]
        add = tuple(round(m, -2) for m in mids)
        advice = (f"design too coarse at slowdown {slowdown:g}: interpolation between p_r0 = "
                  f"{a_ / PA_PER_BAR:.3g} and {b_ / PA_PER_BAR:.3g} bar alone moves C_re by +-"
                  f"{d_interp / p_s_gauge_pa:.3f} (> {max_interp_c_re:g}); add p_r0 = "
                  + ", ".join(f"{m / PA_PER_BAR:.4g}" for m in add) + " bar")
    return CurveKnee(slowdown, STATUS_OK, "", knee_pa=k, knee_lo_pa=lo, knee_hi_pa=hi,
                     knee_design_pa=kc, interp_half_width_pa=d_interp, from_censored=from_cen,
                     interval_open=interval_open, add_levels_pa=add, design_advice=advice,
                     **base)
