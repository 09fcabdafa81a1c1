"""The cross-check knees of tau_c(p_r0): the hinge (segmented) regression and Kneedle.

Neither is the knee C_re is read from (that is the curve's threshold knee, kneecurve.py, gated
by knee_threshold.py; knee.py's table shows these two beside it): the hinge moves with the end
of the pressure range and Kneedle has no interval (docs/fits.md gives the measurements).

Hinge regression, weighted by 1 / se(tau_c)^2 with the scale estimated from the residuals (so
the spread of repeated runs at one p_r0 enters the interval)::

    tau_c(p) = c + s1 min(p - k, 0) + s2 max(p - k, 0)        (s2 > s1: steeper above the knee)

For a fixed knee k the model is linear in (c, s1, s2); the knee is located on the exact profile
RSS(k) over a fine grid and refined with lmfit. Its interval is the profile-likelihood
(F-inverted) set {k : (RSS(k) - RSS_min) / (RSS_min / (n - 4)) <= F(1, n - 4; confidence)}.
Whether there is a knee at all is a sup-F test of hinge against a straight line (the knee is
not identified under the line, so the statistic is not F distributed: Davies' problem); its
null distribution depends only on the design (p values and weights), not on the line or the
scale, so it is simulated exactly by Monte Carlo with an rng the caller passes in.

Pressures in here are absolute Pa (the knee is translation-equivariant, so gauge in -> gauge
out would work too). Pure computation: no files, no params.yaml.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from pipeline.analysis.knee_params import (STATUS_NO_KNEE, STATUS_NO_RISE, STATUS_OK,
                                           STATUS_RISE_FROM_FIRST, STATUS_TOO_FEW, KneeParams)
from pipeline.analysis.knee_params import lmfit_module
from pipeline.analysis.quantiles import f_ppf, t_ppf
from pipeline.analysis.lm import cholesky_solve, fsum_dot
from pipeline.errors import AnalysisError
from pipeline.schema import PA_PER_BAR


@dataclass(frozen=True)
class HingeParams:
    """The fields of KneeParams that `fit_knee` reads, and only those (issue 29.3): the key
    of a cached hinge fit (knee.py, memo "knee_hinge"), so that a change of another knee
    parameter (rise_fraction, slowdowns, interval_draws, ...) finds the hinge it had, and
    fit_knee given one cannot read any other field (AttributeError, not a stale key)."""

    min_points: int
    grid_step_pa: float
    confidence: float
    test_alpha: float
    null_draws: int

    @classmethod
    def of(cls, params: KneeParams) -> "HingeParams":
        return cls(**{f.name: getattr(params, f.name) for f in fields(cls)})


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


def fit_knee(p_r0_pa, tau_c_s, se_tau_c_s, params: KneeParams | HingeParams,
             rng: np.random.Generator) -> KneeFit:
    """Locate the knee of tau_c(p_r0) for one supply pressure.

    Parameters
    ----------
    p_r0_pa : initial reservoir pressures (Pa, any reference), shape (n,); repeats allowed.
    tau_c_s : time constants (s), shape (n,).
    se_tau_c_s : their standard errors (s), shape (n,), positive; weights are 1 / se^2.
    params : KneeParams, or HingeParams (the fields read here).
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
        if t_slope > t_ppf(1 - params.test_alpha, n - 2):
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
    xk = np.stack([np.ones_like(d), np.minimum(d, 0), np.maximum(d, 0)], axis=1) * sw[:, None]
    # the start in plain floats, fixed order (normal equations, lm.cholesky_solve): MINPACK
    # then runs the same steps under any BLAS kernel (a LAPACK lstsq start moved the refined
    # knee's 9th digit under OPENBLAS_CORETYPE=Prescott, session 8)
    yw = y * sw
    gram = [[fsum_dot(xk[:, i], xk[:, j]) for j in range(3)] for i in range(3)]
    start = cholesky_solve(gram, [fsum_dot(xk[:, i], yw) for i in range(3)])
    if start is None:
        start, *_ = np.linalg.lstsq(xk, yw, rcond=None)
    beta0 = np.asarray(start, float)
    lmfit = lmfit_module()   # here: 0.6 s that importing the parameter classes need not pay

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
    f_crit = f_ppf(params.confidence, 1, dof)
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

