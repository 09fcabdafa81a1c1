"""The knee of tau_c against the initial reservoir pressure p_r0, and C_re = p_r0(knee) / P_s.

Hinge (segmented) regression, weighted by 1 / se(tau_c)^2 with the scale estimated from the
residuals (so the spread of repeated runs at one p_r0 enters the interval)::

    tau_c(p) = c + s1 min(p - k, 0) + s2 max(p - k, 0)        (s2 > s1: steeper above the knee)

For a fixed knee k the model is linear in (c, s1, s2); the knee is located on the exact profile
RSS(k) over a fine grid and refined with lmfit. Its interval is the profile-likelihood
(F-inverted) set {k : (RSS(k) - RSS_min) / (RSS_min / (n - 4)) <= F(1, n - 4; confidence)}.
Whether there is a knee at all is a sup-F test of hinge against a straight line (the knee is
not identified under the line, so the statistic is not F distributed: Davies' problem); its
null distribution depends only on the design (p values and weights), not on the line or the
scale, so it is simulated exactly by Monte Carlo with an rng the caller passes in.

Pressures in here are absolute Pa (the knee is translation-equivariant, so gauge in -> gauge
out would work too); `c_re` turns a knee into the paper's gauge ratio and the absolute one.
Pure computation: no files, no params.yaml.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pipeline.analysis.kneecurve import INTERVAL_METHOD, CurveKnee, curve_knee, monotone_curve
from pipeline.analysis.lm import cholesky_solve, fsum_dot
from pipeline.analysis.rounding import format_interval
from pipeline.errors import AnalysisError, ParamsError
from pipeline.schema import KAPPA_AIR, P_ATM_DEFAULT_PA, PA_PER_BAR



def _stats():
    """scipy.stats, imported where it is used (with lmfit: 0.6 s that code importing only the
    parameter classes, e.g. the report's provenance, need not pay)."""
    from scipy import stats

    return stats


def _lmfit():
    """lmfit, imported where it is used, without the matplotlib that lmfit imports only to
    offer plots (lmfit/model.py: `try: import matplotlib`; about 0.2 s of CPU in every fit,
    validate and trends process; aircap never plots with lmfit). A process that has imported
    either already (the report) is left as it is; matplotlib can be imported afterwards."""
    import sys

    if "lmfit" in sys.modules or "matplotlib" in sys.modules:
        import lmfit

        return lmfit
    sys.modules["matplotlib"] = None      # `import matplotlib` inside lmfit: ImportError
    try:
        import lmfit
    finally:
        if "matplotlib" in sys.modules and sys.modules["matplotlib"] is None:
            del sys.modules["matplotlib"]
    return lmfit


STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_points"
STATUS_NO_RISE = "no_rise"
STATUS_NO_KNEE = "no_knee"
STATUS_RISE_FROM_FIRST = "rise_from_first_point"


@dataclass(frozen=True)
class KneeParams:
    """The `fit.knee` block of params.yaml.

    flat_fraction_of_supply: levels with p_r0 (gauge) at most this times P_s form the flat
        region whose mean tau_c is the reference level.
    rise_fraction: the knee is where tau_c first exceeds the flat level by this fraction.
    interval_draws: Monte Carlo draws of the level values for the knee's interval.
    min_points: fewest distinct p_r0 values a curve needs (at least 5: four parameters + 1).
    grid_step_pa: resolution of the profile over the knee location (Pa).
    confidence: level of the knee interval.
    test_alpha: significance level of the knee-existence test.
    null_draws: Monte Carlo draws of the test's null distribution.
    seed: seed of the test's random generator (the stage makes the rng from it).
    slowdowns: the acceptable slowdowns s at which C_re(s) is reported (knee_slowdown.csv);
        rise_fraction (the primary one) is always added to them.
    max_interp_c_re: the interpolation part of the curve knee's interval (in C_re) above which
        the design is called too coarse and levels to add are named.
    """

    flat_fraction_of_supply: float = 0.3
    rise_fraction: float = 0.05
    interval_draws: int = 400
    min_points: int = 5
    grid_step_pa: float = 1000.0
    confidence: float = 0.95
    test_alpha: float = 0.05
    null_draws: int = 999
    seed: int = 20261213
    slowdowns: tuple[float, ...] = (0.02, 0.05, 0.10, 0.20)
    max_interp_c_re: float = 0.01

    def check(self, where: str) -> None:
        if not self.slowdowns or any(not 0 < x < 1 for x in self.slowdowns):
            raise ParamsError(f"{where}.slowdowns = {self.slowdowns} must be fractions in (0, 1)")
        if not 0 < self.max_interp_c_re < 1:
            raise ParamsError(f"{where}.max_interp_c_re = {self.max_interp_c_re} must lie in "
                              f"(0, 1)")
        if not 0 < self.flat_fraction_of_supply < 1:
            raise ParamsError(f"{where}.flat_fraction_of_supply = "
                              f"{self.flat_fraction_of_supply} must lie in (0, 1)")
        if not 0 < self.rise_fraction < 1:
            raise ParamsError(f"{where}.rise_fraction = {self.rise_fraction} must lie in (0, 1)")
        if self.interval_draws < 100:
            raise ParamsError(f"{where}.interval_draws = {self.interval_draws} must be at least "
                              f"100")
        if self.min_points < 5:
            raise ParamsError(f"{where}.min_points = {self.min_points} must be at least 5")
        if not (math.isfinite(self.grid_step_pa) and self.grid_step_pa > 0):
            raise ParamsError(f"{where}.grid_step_pa = {self.grid_step_pa} must be positive")
        if not 0.5 < self.confidence < 1:
            raise ParamsError(f"{where}.confidence = {self.confidence} must lie in (0.5, 1)")
        if not 0 < self.test_alpha < 0.5:
            raise ParamsError(f"{where}.test_alpha = {self.test_alpha} must lie in (0, 0.5)")
        if self.null_draws < 99:
            raise ParamsError(f"{where}.null_draws = {self.null_draws} must be at least 99")
        if self.seed < 0:
            raise ParamsError(f"{where}.seed = {self.seed} must be zero or positive")


@dataclass(frozen=True)
class KneeFit:
    """Result of `fit_knee`. Pressures absolute Pa, tau in s, slopes in s/Pa; NaN if unknown.

    knee_pa and its interval are set only when status is "ok"; knee_candidate_pa is the best
    hinge location whatever the status (for diagnosis, never for C_re). sup_f and p_value are
    the knee-existence test; knee_se_wald_pa is the Wald standard error of the knee (comparison
    only); slope_below/above are s1, s2 of the best hinge.
    """

    status: str
    reason: str
    n_points: int
    n_levels: int
    knee_pa: float = math.nan
    knee_lo_pa: float = math.nan
    knee_hi_pa: float = math.nan
    knee_candidate_pa: float = math.nan
    knee_se_wald_pa: float = math.nan
    tau_at_knee_s: float = math.nan
    slope_below_s_pa: float = math.nan
    slope_above_s_pa: float = math.nan
    sup_f: float = math.nan
    p_value: float = math.nan
    confidence: float = math.nan
    interval_open: bool = False

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK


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
    return (2.0 / (kappa + 1.0)) ** (kappa / (kappa - 1.0))


def hinge(p_pa, knee_pa: float, tau_at_knee_s: float, slope_below_s_pa: float,
          slope_above_s_pa: float) -> np.ndarray:
    """The hinge model tau(p) in s at pressures `p_pa` (same reference as knee_pa)."""
    d = np.asarray(p_pa, dtype=float) - knee_pa
    return tau_at_knee_s + slope_below_s_pa * np.minimum(d, 0) + slope_above_s_pa * np.maximum(d, 0)


def _wald_se_knee(u: np.ndarray, y: np.ndarray, sw: np.ndarray, k: float, c: float,
                  s1: float, s2: float, dof: int) -> float:
    """Wald standard error of the hinge's knee (in u's units) at (k, c, s1, s2): rss / dof
    times (J'J)^-1, J the weighted residuals' analytic Jacobian. J'J summed by fsum_dot and
    inverted by a Cholesky in plain floats (pipeline/analysis/lm.py), not lmfit's MINPACK
    covariance, whose last bits follow the BLAS kernel (issue 23). NaN when J'J is singular."""
    if dof <= 0:
        return math.nan
    d = u - k
    r = (hinge(u, k, c, s1, s2) - y) * sw
    jac = np.stack([-np.where(d < 0, s1, np.where(d > 0, s2, 0.0)) * sw, sw,
                    np.minimum(d, 0) * sw, np.maximum(d, 0) * sw], axis=1)
    jtj = [[fsum_dot(jac[:, i], jac[:, j]) for j in range(4)] for i in range(4)]
    col = cholesky_solve(jtj, [1.0, 0.0, 0.0, 0.0])
    if col is None or not col[0] > 0:
        return math.nan
    return math.sqrt(fsum_dot(r, r) / dof * col[0])


def _profile(u: np.ndarray, sw: np.ndarray, grid_u: np.ndarray, ys: np.ndarray):
    """Weighted hinge fits at every grid knee for every column of ys (n, m).

    u: pressures (scaled), sw: sqrt weights. Returns rss (G, m) and the slope change (G, m).
    """
    d = u[None, :] - grid_u[:, None]                                   # (G, n)
    x = np.stack([np.ones_like(d), np.minimum(d, 0), np.maximum(d, 0)], axis=-1)
    xw = x * sw[None, :, None]                                         # (G, n, 3)
    pinv = np.linalg.pinv(xw)                                          # (G, 3, n)
    yw = ys * sw[:, None]                                              # (n, m)
    beta = pinv @ yw                                                   # (G, 3, m)
    res = yw[None] - xw @ beta                                         # (G, n, m)
    return np.einsum("gnm,gnm->gm", res, res), beta[:, 2, :] - beta[:, 1, :]


def _line_rss(u: np.ndarray, sw: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.stack([np.ones_like(u), u], axis=1) * sw[:, None]
    yw = ys * sw[:, None]
    beta, *_ = np.linalg.lstsq(x, yw, rcond=None)
    res = yw - x @ beta
    return np.sum(res ** 2, axis=0), beta[1]


def fit_knee(p_r0_pa, tau_c_s, se_tau_c_s, params: KneeParams,
             rng: np.random.Generator) -> KneeFit:
    """Locate the knee of tau_c(p_r0) for one supply pressure.

    Parameters
    ----------
    p_r0_pa : initial reservoir pressures (Pa, any reference), shape (n,); repeats allowed.
    tau_c_s : time constants (s), shape (n,).
    se_tau_c_s : their standard errors (s), shape (n,), positive; weights are 1 / se^2.
    params : KneeParams.
    rng : numpy Generator for the knee-existence test's Monte Carlo null.

    Returns a KneeFit whose status is "ok", "too_few_points", "no_rise", "no_knee" or
    "rise_from_first_point" (the best hinge lies before the second level: no flat part).
    Raises AnalysisError if the arrays differ in shape or hold non-finite values or
    non-positive standard errors.
    """
    p = np.asarray(p_r0_pa, dtype=float)
    y = np.asarray(tau_c_s, dtype=float)
    se = np.asarray(se_tau_c_s, dtype=float)
    if not (p.shape == y.shape == se.shape) or p.ndim != 1:
        raise AnalysisError(f"p_r0_pa, tau_c_s, se_tau_c_s must be 1-D of one length, got "
                            f"{p.shape}, {y.shape}, {se.shape}")
    for name, arr in (("p_r0_pa", p), ("tau_c_s", y), ("se_tau_c_s", se)):
        if not np.all(np.isfinite(arr)):
            raise AnalysisError(f"{name} has non-finite values: {arr[~np.isfinite(arr)]}")
    if np.any(se <= 0):
        raise AnalysisError(f"se_tau_c_s must be positive, got {se[se <= 0]}")
    levels = np.unique(p)
    n, n_lev = p.size, levels.size
    base = dict(n_points=n, n_levels=n_lev, confidence=params.confidence)
    if n_lev < params.min_points or n - 4 < 1:
        return KneeFit(STATUS_TOO_FEW, f"{n_lev} distinct p_r0 levels ({n} points); need at "
                                       f"least {params.min_points}", **base)
    # scaled, centred pressure axis for conditioning; weights normalised to mean 1
    p_ref, p_scale = float(levels[0]), PA_PER_BAR
    u = (p - p_ref) / p_scale
    w = 1.0 / se ** 2
    sw = np.sqrt(w / w.mean())
    step_u = params.grid_step_pa / p_scale
    lo_u, hi_u = float(u.min()), float(u.max())
    n_grid = max(int(math.ceil((hi_u - lo_u) / step_u)), 8)
    grid_u = lo_u + (np.arange(n_grid) + 0.5) * (hi_u - lo_u) / n_grid     # open interval
    rss, dslope = _profile(u, sw, grid_u, y[:, None])
    rss, dslope = rss[:, 0], dslope[:, 0]
    rss_line, slope_line = _line_rss(u, sw, y[:, None])
    rss_line, slope_line = float(rss_line[0]), float(slope_line[0])
    dof = n - 4
    # one-sided: only knees where the curve gets steeper count
    valid = dslope > 0
    f_grid = np.where(valid, (rss_line - rss) / np.maximum(rss, 1e-300) * dof, 0.0)
    sup_f = float(f_grid.max())
    # Monte Carlo null of sup-F (invariant to the line's coefficients and the scale)
    sub = max(1, n_grid // 100)
    g_null = grid_u[::sub]
    z = rng.standard_normal((n, params.null_draws)) / sw[:, None]
    rss_n, ds_n = _profile(u, sw, g_null, z)
    rss_ln, _ = _line_rss(u, sw, z)
    f_null = np.where(ds_n > 0, (rss_ln[None] - rss_n) / np.maximum(rss_n, 1e-300) * dof, 0.0)
    sup_null = f_null.max(axis=0)
    p_value = float((1 + np.count_nonzero(sup_null >= sup_f)) / (params.null_draws + 1))
    if not valid.any():
        i_best = int(np.argmin(rss))
    else:
        i_best = int(np.flatnonzero(valid)[np.argmin(rss[valid])])
    k_u = float(grid_u[i_best])
    base.update(sup_f=sup_f, p_value=p_value)
    if p_value > params.test_alpha:
        # is there any rise? line slope significant at test_alpha
        x = np.stack([np.ones_like(u), u], axis=1) * sw[:, None]
        cov = rss_line / (n - 2) * np.linalg.inv(x.T @ x)
        t_slope = slope_line / math.sqrt(cov[1, 1]) if cov[1, 1] > 0 else math.inf
        if t_slope > _stats().t.ppf(1 - params.test_alpha, n - 2):
            return KneeFit(STATUS_NO_KNEE, f"tau_c rises, but no better as a hinge than as a "
                                           f"straight line (sup-F = {sup_f:.3g}, p = "
                                           f"{p_value:.3g})",
                           knee_candidate_pa=p_ref + k_u * p_scale, **base)
        return KneeFit(STATUS_NO_RISE, f"tau_c does not rise with p_r0 (line slope t = "
                                       f"{t_slope:.3g}; hinge sup-F = {sup_f:.3g}, p = "
                                       f"{p_value:.3g})",
                       knee_candidate_pa=p_ref + k_u * p_scale, **base)
    # refine in lmfit (continuous knee), starting at the grid optimum
    u_levels = np.sort(np.unique(u))
    d = u - k_u
    xk = np.stack([np.ones_like(d), np.minimum(d, 0), np.maximum(d, 0)], axis=1)
    beta0, *_ = np.linalg.lstsq(xk * sw[:, None], y * sw, rcond=None)
    lmfit = _lmfit()      # here: 0.6 s that importing the parameter classes need not pay

    pars = lmfit.Parameters()
    pars.add("knee", value=k_u, min=lo_u, max=hi_u)
    pars.add("c", value=beta0[0])
    pars.add("s1", value=beta0[1])
    pars.add("s2", value=beta0[2])

    def resid(pp):
        v = pp.valuesdict()
        return (hinge(u, v["knee"], v["c"], v["s1"], v["s2"]) - y) * sw

    out = lmfit.minimize(resid, pars, method="leastsq")
    v = out.params.valuesdict()
    rss_fit = float(np.sum(out.residual ** 2))
    if out.success and rss_fit <= rss[i_best] and v["s2"] > v["s1"]:
        k_u, c, s1, s2, rss_min = v["knee"], v["c"], v["s1"], v["s2"], rss_fit
    else:
        c, s1, s2, rss_min = beta0[0], beta0[1], beta0[2], float(rss[i_best])
    se_wald = _wald_se_knee(u, y, sw, k_u, c, s1, s2, dof) * p_scale
    # profile-likelihood (F-inverted) interval over the grid
    f_crit = float(_stats().f.ppf(params.confidence, 1, dof))
    inside = ((rss - rss_min) / max(rss_min, 1e-300) * dof <= f_crit) & valid
    inside[i_best] = True
    lo_k, hi_k = float(grid_u[inside].min()), float(grid_u[inside].max())
    # the grid is cell-centred: extend by half a cell (to the data range at the ends)
    half = 0.5 * (hi_u - lo_u) / n_grid
    lo_k, hi_k = max(min(lo_k - half, k_u), lo_u), min(max(hi_k + half, k_u), hi_u)
    interval_open = bool(inside[0] or inside[-1])
    to_pa = lambda val: p_ref + val * p_scale  # noqa: E731
    fit = dict(knee_candidate_pa=to_pa(k_u), knee_se_wald_pa=se_wald, tau_at_knee_s=c,
               slope_below_s_pa=s1 / p_scale, slope_above_s_pa=s2 / p_scale)
    if k_u < u_levels[1]:
        return KneeFit(STATUS_RISE_FROM_FIRST, f"best hinge at {to_pa(k_u):.4g} Pa lies "
                                               f"before the second level: tau_c rises from the "
                                               f"first point, no flat part", **base, **fit)
    return KneeFit(STATUS_OK, "", knee_pa=to_pa(k_u), knee_lo_pa=to_pa(lo_k),
                   knee_hi_pa=to_pa(hi_k), interval_open=interval_open, **base, **fit)


def kneedle(p_pa, tau_c_s) -> float:
    """Kneedle knee (Satopaa et al. 2011) of an increasing convex curve, as a cross-check only.

    Means per distinct pressure, both axes scaled to [0, 1]; the knee is the level where the
    curve lies farthest below the diagonal. No interval, and it moves with the pressure range:
    never used for C_re. Returns NaN for fewer than 3 levels or a curve that does not rise.
    """
    p = np.asarray(p_pa, dtype=float)
    y = np.asarray(tau_c_s, dtype=float)
    levels, inv = np.unique(p, return_inverse=True)
    if levels.size < 3:
        return math.nan
    means = np.bincount(inv, weights=y) / np.bincount(inv)
    span_y = means.max() - means.min()
    if not span_y > 0 or means[-1] <= means[0]:
        return math.nan
    xn = (levels - levels[0]) / (levels[-1] - levels[0])
    yn = (means - means.min()) / span_y
    return float(levels[int(np.argmax(xn - yn))])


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


def knee_table(steps, params: KneeParams, seed: int, kappa: float = KAPPA_AIR):
    """knee_tables(...)[0]: the knee table alone."""
    return knee_tables(steps, params, seed, kappa)[0]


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


def knee_tables(steps, params: KneeParams, seed: int, kappa: float = KAPPA_AIR):
    """(knee table, slowdown table). One knee row per (source, rig_id, nominal supply pressure) from a steps table.

    Rows are as `fit_step_run` returns them; runs of different sources (rig, sim, emulated) or
    rigs are different cylinders and never share a curve (missing source/rig_id columns count
    as one value). Runs whose knee_role is "measured" or "censored" enter the curve (censored:
    tau_c above its lower bound); every excluded run is listed in `excluded` with its status.
    The knee is `threshold_knee` (column knee_method); the hinge fit (knee_hinge_*, p_value)
    and Kneedle are cross-checks. Runs with source=sim are deterministic: no interval.
    Columns: KNEE_COLUMNS; pressures gauge Pa. Each group gets its own rng,
    numpy.random.default_rng([seed, supply in Pa]).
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
            hf = fit_knee(lv.p_pa[meas] + p_atm, lv.value_s[meas], se_h, params,
                          np.random.default_rng([seed, int(round(float(p_s_g))), 1]))
            row.update(hinge_status=hf.status, p_value=hf.p_value, sup_f=hf.sup_f,
                       knee_candidate_gauge_pa=hf.knee_candidate_pa - p_atm,
                       knee_se_wald_pa=hf.knee_se_wald_pa)
            if hf.ok:
                row.update(knee_hinge_gauge_pa=hf.knee_pa - p_atm,
                           knee_hinge_lo_gauge_pa=hf.knee_lo_pa - p_atm,
                           knee_hinge_hi_gauge_pa=hf.knee_hi_pa - p_atm,
                           c_re_hinge=(hf.knee_pa - p_atm) / float(p_s_g))
            kd = kneedle(lv.p_pa[~lv.censored] + p_atm, lv.value_s[~lv.censored]) - p_atm
            row.update(knee_kneedle_gauge_pa=kd, c_re_kneedle=kd / float(p_s_g))
        if math.isfinite(row["knee_hinge_lo_gauge_pa"]):
            row.update(c_re_hinge_lo=row["knee_hinge_lo_gauge_pa"] / float(p_s_g),
                       c_re_hinge_hi=row["knee_hinge_hi_gauge_pa"] / float(p_s_g))
        # the curve knee at every slowdown (kneecurve.py); the primary one is THE C_re
        curves = _curve_knees(lv, use, float(p_s_g), params, tk, deterministic,
                              np.random.default_rng([seed, int(round(float(p_s_g))), 2]))
        primary = curves[_primary_index(params)]
        row.update(rise_fraction=params.rise_fraction, design_advice=primary.design_advice)
        for ck in curves:
            srows.append(_slowdown_row(ck, row, float(p_s_g), params, deterministic))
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
        rows.append(row)
    return (pd.DataFrame(rows, columns=list(KNEE_COLUMNS)),
            pd.DataFrame(srows, columns=list(SLOWDOWN_COLUMNS)))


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


# --- the knee by threshold: where tau_c first exceeds its flat level --------------------------

STATUS_NO_FLAT = "no_flat_region"
STATUS_WITHIN_NOISE = "rise_within_intervals"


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
    z = float(_stats().norm.ppf(0.5 + params.confidence / 2))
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
