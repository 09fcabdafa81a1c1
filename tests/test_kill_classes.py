"""Class tests for the mutation run (issue 28 item 5, session 11, helper "mut13").

Each test pins a whole function against an independent computation (scipy's isotonic
regression, PCHIP and root finder; numpy least squares on every grid cell by a plain loop;
scipy's F quantile), over many random inputs, so that any wrong line of the function (a
comparison, an operator, a constant, a branch) shows, not only the line a drawn mutant hit.
docs/mutation.md, "Session 11: class tests", says which lines each test is for.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator
from scipy.optimize import brentq, isotonic_regression
from scipy.stats import f as f_dist
from scipy.stats import t as t_dist

from pipeline.analysis import knee_methods as km
from pipeline.analysis import knee_params as kp
from pipeline.analysis import kneecurve as kc
from pipeline.params import build


# --- kneecurve.py: the curve knee against scipy ------------------------------------------------

def _pchip_data(rng, n):
    """Random knots (uneven spacing) and values of every sign pattern: rising, falling, flat
    runs, sign changes, a zero slope beside a non-zero one."""
    x = np.cumsum(rng.uniform(0.2, 3.0, n)) * 1e5
    kind = rng.integers(0, 4)
    if kind == 0:
        y = np.cumsum(rng.uniform(0.0, 1.0, n))              # non-decreasing
    elif kind == 1:
        y = rng.normal(0.0, 1.0, n)                           # anything
    elif kind == 2:
        y = np.round(rng.normal(0.0, 1.0, n), 0)              # many equal neighbours
    else:
        y = -np.cumsum(rng.uniform(0.0, 1.0, n))              # non-increasing
    return x, y


def test_pchip_slopes_are_scipys_for_every_sign_pattern_and_two_to_seven_knots():
    """pchip_slopes (the derivative of the monotone cubic at the knots) equals scipy's
    PchipInterpolator's, for curves that fall, rise, stay flat or change direction (the inner
    harmonic mean, its zero where the slopes differ in sign or one is zero, and both end rules:
    the sign reset and the 3 x m0 limit)."""
    rng = np.random.default_rng(11)
    seen_edge_limit = seen_edge_zero = 0
    for _ in range(600):
        n = int(rng.integers(2, 8))
        x, y = _pchip_data(rng, n)
        want = PchipInterpolator(x, y).derivative()(x)
        got = kc.pchip_slopes(x, y)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-18)
        if n > 2:
            m = np.diff(y) / np.diff(x)
            seen_edge_zero += bool(m[0] != 0 and got[0] == 0)
            seen_edge_limit += bool(np.isclose(abs(got[0]), 3 * abs(m[0])) and m[0] != 0)
    assert seen_edge_zero > 10 and seen_edge_limit > 10       # both end rules were taken


def test_isotonic_fit_is_scipys_for_falling_rising_and_tied_values_with_any_weights():
    rng = np.random.default_rng(12)
    for _ in range(300):
        n = int(rng.integers(1, 9))
        _, y = _pchip_data(rng, n)
        w = rng.uniform(0.01, 10.0, n)
        np.testing.assert_allclose(kc.isotonic(y, w), isotonic_regression(y, weights=w).x,
                                   rtol=1e-12, atol=1e-12)


def test_monotone_curve_weights_are_inverse_variances_floored_at_a_thousandth_of_the_largest_se():
    """monotone_curve's isotonic weights: 1 / se^2, with se floored at max(se) x 1e-3 and at
    1e-9 s; all-zero se (a deterministic curve) is equal weights."""
    rng = np.random.default_rng(13)
    x = np.arange(6) * 1e5
    cases = [np.array([0.01, 0.02, 1e-7, 0.03, 0.001, 0.02]),   # 1e-7 floored to 3e-5
             np.array([2e-12, 1.05e-9, 3e-10, 1.04e-9, 1e-12, 1.09e-9]),   # the 1e-9 floor
             np.zeros(6),
             np.array([0.0, 0.01, 0.0, 0.02, 0.01, 0.0])]
    for se in cases:
        floor = max(se.max() * 1e-3, 1e-9)
        w = 1.0 / np.maximum(se, floor) ** 2 if se.max() > 0 else np.ones(6)
        for _ in range(30):
            y = rng.normal(0.0, 1.0, 6)
            want = isotonic_regression(y, weights=w).x
            got_y, got_d = kc.monotone_curve(x, y, se)
            np.testing.assert_allclose(got_y, want, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(got_d, PchipInterpolator(x, want).derivative()(x),
                                       rtol=1e-12, atol=1e-20)


def test_hermite_root_is_the_first_crossing_of_scipys_spline_on_random_monotone_segments():
    """_hermite_root against scipy's PCHIP segment and brentq: random monotone segments (steep
    at either end, almost straight, almost quadratic) and thresholds anywhere in (ya, yb]."""
    rng = np.random.default_rng(14)
    from scipy.interpolate import CubicHermiteSpline
    n_quadratic = 0
    for _ in range(800):
        a = rng.uniform(0, 4e5)
        h = rng.uniform(1e3, 2e5)
        b = a + h
        ya = rng.uniform(0.1, 1.0)
        yb = ya + rng.uniform(1e-3, 1.0)
        m = (yb - ya) / h
        kind = rng.integers(0, 3)
        if kind == 0:
            da, db = rng.uniform(0, 3 * m, 2)
        elif kind == 1:                                       # c3 = 0: a quadratic segment
            da = rng.uniform(0, 2 * m)
            db = 2 * m - da
            n_quadratic += 1
        else:
            da, db = m, m                                     # a straight segment
        thr = ya + rng.uniform(1e-6, 1.0) * (yb - ya)
        spl = CubicHermiteSpline([a, b], [ya, yb], [da, db])
        want = brentq(lambda q: spl(q) - thr, a, b, xtol=1e-9, rtol=1e-15)
        got = kc._hermite_root(a, b, ya, yb, da, db, thr)
        assert got == pytest.approx(want, abs=1e-6), (a, b, ya, yb, da, db, thr)
    assert n_quadratic > 100


def _ref_crossings(p, v, se, flat, s):
    """kneecurve._crossings by scipy: isotonic_regression, PchipInterpolator and brentq."""
    flat_lvl = float(np.mean(v[flat]))
    thr = flat_lvl * (1.0 + s)
    w = (1.0 / np.maximum(se, max(se.max() * 1e-3, 1e-9)) ** 2) if se.max() > 0 \
        else np.ones(se.size)
    y = isotonic_regression(v, weights=w).x
    above = np.flatnonzero(y > thr)
    if above.size == 0:
        return math.nan, math.nan, -1, thr, flat_lvl
    j = int(above[0])
    if j == 0:
        return float(p[0]), float(p[0]), 0, thr, flat_lvl
    f = PchipInterpolator(p, y)
    k = brentq(lambda q: float(f(q)) - thr, p[j - 1], p[j], xtol=1e-7, rtol=1e-15)
    raw = np.flatnonzero(v > thr)
    jr = int(raw[0]) if raw.size else j
    if jr == 0:
        kc_ = float(p[0])
    else:
        kc_ = float(p[jr - 1] + (thr - v[jr - 1]) / (v[jr] - v[jr - 1]) * (p[jr] - p[jr - 1]))
    return k, kc_, j, thr, flat_lvl


def _random_curve(rng, n=7):
    """Levels 0..(n-1) x 0.5 bar gauge; a flat part of 2-3 levels, then a rise (noisy, so the
    isotonic fit pools some), sometimes censored levels at the top."""
    p = np.arange(n) * 0.5e5
    n_flat = int(rng.integers(2, 4))
    rise = np.concatenate([np.zeros(n_flat), np.cumsum(rng.uniform(0.0, 0.3, n - n_flat))])
    se = rng.uniform(0.002, 0.05, n)
    v = 0.5 + rise + rng.normal(0.0, 1.0, n) * se
    cen = np.zeros(n, bool)
    if rng.uniform() < 0.3:
        cen[-1] = True
        se[-1] = rng.choice([0.0, np.nan])                    # a censored level has no se
    pse = rng.uniform(0.0, 3e3, n) * (rng.uniform() < 0.7)
    if rng.uniform() < 0.3:
        pse[rng.integers(0, n)] = np.nan                      # a level without its p_r0's se
    if rng.uniform() < 0.2:                                   # a noisy rise at the top only
        v = 0.5 + rng.normal(0.0, 1.0, n) * 0.01
        v[-1] += rng.uniform(0.0, 0.1)
        se = np.full(n, 0.03)
    flat = np.arange(n) < (n_flat if rng.uniform() < 0.95 else 1)
    return p, v, se, cen, pse, flat


def _ref_curve_knee(p, v, se, cen, pse, flat, p_s, s, draws, confidence, se_scale,
                    max_interp, seed):
    """curve_knee, written again from the module docstring with scipy's pieces (the same rng
    calls in the same order, so the Monte Carlo draws are the same numbers)."""
    se, pse = np.nan_to_num(se, nan=0.0), np.nan_to_num(pse, nan=0.0)
    if flat.sum() < 2:
        return dict(status=kp.STATUS_NO_FLAT)
    k, kc_, j, thr, flat_lvl = _ref_crossings(p, v, se, flat, s)
    if j < 0:
        return dict(status=kp.STATUS_NO_RISE, tau_flat_s=flat_lvl, tau_threshold_s=thr)
    if j == 0 or flat[j]:
        return dict(status=kp.STATUS_RISE_FROM_FIRST, tau_flat_s=flat_lvl, tau_threshold_s=thr)
    half = abs(k - kc_)
    out = dict(status=kp.STATUS_OK, knee_pa=k, knee_design_pa=kc_, interp_half_width_pa=half,
               tau_flat_s=flat_lvl, tau_threshold_s=thr, from_censored=bool(cen[j]))
    if seed is not None:
        rng = np.random.default_rng(seed)
        vd = v + rng.standard_normal((draws, v.size)) * se * se_scale
        vd[:, cen] = v[cen]
        pd_ = p + rng.standard_normal((draws, p.size)) * pse
        u = rng.uniform(-1.0, 1.0, draws)
        ks = np.empty(draws)
        for i in range(draws):
            order = np.argsort(pd_[i], kind="stable")
            pi, vi = pd_[i][order], vd[i][order]
            if not np.all(np.diff(pi) > 0):
                pi, vi = p, vd[i]
            ki, kci, ji, _, _ = _ref_crossings(pi, vi, se[order], flat[order], s)
            if ji < 0:
                ks[i] = p[-1]
            elif ji == 0:
                ks[i] = pi[0]
            else:
                ks[i] = ki + u[i] * abs(ki - kci)
        lo, hi = np.quantile(ks, [(1 - confidence) / 2, (1 + confidence) / 2])
        out.update(knee_lo_pa=min(lo, k), knee_hi_pa=max(hi, k),
                   interval_open=bool(cen[j]) or bool(np.mean(ks >= p[-1]) > (1 - confidence) / 2))
    else:
        out.update(knee_lo_pa=math.nan, knee_hi_pa=math.nan, interval_open=bool(cen[j]))
    if half / p_s > max_interp:
        a_, b_ = p[j - 1], p[j]
        qs = (0.25, 0.5, 0.75) if (b_ - a_) / p_s > 0.05 else (0.5,)
        add = tuple(round(a_ + (b_ - a_) * q, -2) for q in qs)
        out["add_levels_pa"] = add
        out["advice"] = (f"design too coarse at slowdown {s:g}: interpolation between p_r0 = "
                         f"{a_ * 1e-5:.3g} and {b_ * 1e-5:.3g} bar alone moves C_re by +-"
                         f"{half / p_s:.3f} (> {max_interp:g}); add p_r0 = "
                         + ", ".join(f"{m * 1e-5:.4g}" for m in add) + " bar")
    else:
        out["advice"] = ""
        out["add_levels_pa"] = ()
    return out


@pytest.mark.parametrize("deterministic", [False, True])
def test_curve_knee_is_the_scipy_curve_knee_with_the_same_monte_carlo_draws(deterministic):
    """curve_knee on 80 random curves (noise, pooled violators, censored tops with se 0 or
    NaN, measured abscissae with errors or NaN errors, rises at the top level only, one flat
    level, se scales 0.5-3, slowdowns 2-30 %, confidence 0.8-0.99, supplies that put a level
    step above, at and below 5 % of P_s) equals the reference built from scipy (above):
    status, knee, chord knee, interpolation half width, the flat level and threshold,
    from_censored, the interval (the same draws), its openness, the levels the design advice
    adds and its text. deterministic=True is given an rng too (it must not draw); False is
    the default, so it is left out."""
    rng = np.random.default_rng(15)
    seen = {}
    n_open = n_advice = n_quarters = 0
    for trial in range(80):
        p, v, se, cen, pse, flat = _random_curve(rng)
        s = float(rng.choice([0.02, 0.05, 0.1, 0.3]))
        conf = float(rng.choice([0.8, 0.95, 0.99]))
        scale = float(rng.choice([0.5, 1.0, 3.0]))
        max_interp = float(rng.choice([0.001, 0.01, 0.2]))
        p_s = float(rng.choice([3.5e5, 0.95e6, 1e6, 2e6]))      # steps of 0.14, 0.053, 0.05
        seed = 1000 + trial
        kw = dict(deterministic=True) if deterministic else {}
        ck = kc.curve_knee(p, v, se, cen, pse, flat, p_s, s, draws=120, confidence=conf,
                           se_scale=scale, max_interp_c_re=max_interp,
                           rng=np.random.default_rng(seed), **kw)
        want = _ref_curve_knee(p, v, se, cen, pse, flat, p_s, s, 120, conf, scale, max_interp,
                               None if deterministic else seed)
        assert ck.slowdown == s
        assert ck.status == want["status"], trial
        seen[ck.status] = seen.get(ck.status, 0) + 1
        if ck.status != kp.STATUS_OK:
            # a curve without a knee: the reason, and every other field its default
            assert ck.reason and math.isnan(ck.knee_pa) and math.isnan(ck.knee_lo_pa)
            assert not ck.from_censored and not ck.interval_open
            assert ck.add_levels_pa == () and ck.design_advice == ""
            if ck.status != kp.STATUS_NO_FLAT:
                assert ck.tau_flat_s == pytest.approx(want["tau_flat_s"], rel=1e-12)
                assert ck.tau_threshold_s == pytest.approx(want["tau_threshold_s"], rel=1e-12)
            continue
        assert ck.tau_flat_s == pytest.approx(want["tau_flat_s"], rel=1e-12)
        assert ck.tau_threshold_s == pytest.approx(want["tau_threshold_s"], rel=1e-12)
        assert ck.reason == ""
        assert ck.knee_pa == pytest.approx(want["knee_pa"], abs=1e-3)
        assert ck.knee_design_pa == pytest.approx(want["knee_design_pa"], abs=1e-6)
        assert ck.interp_half_width_pa == pytest.approx(want["interp_half_width_pa"], abs=1e-3)
        assert ck.from_censored == want["from_censored"]
        assert ck.interval_open == want["interval_open"], trial
        n_open += ck.interval_open and not ck.from_censored
        if deterministic:
            assert math.isnan(ck.knee_lo_pa) and math.isnan(ck.knee_hi_pa)
        else:
            assert ck.knee_lo_pa == pytest.approx(want["knee_lo_pa"], abs=1e-3), trial
            assert ck.knee_hi_pa == pytest.approx(want["knee_hi_pa"], abs=1e-3), trial
        assert ck.add_levels_pa == pytest.approx(want["add_levels_pa"], abs=1e-9)
        assert ck.design_advice == want["advice"], trial
        n_advice += bool(ck.add_levels_pa)
        n_quarters += len(ck.add_levels_pa) == 3
    assert seen.get(kp.STATUS_OK, 0) >= 30 and n_advice >= 5 and 0 < n_quarters < n_advice
    assert {kp.STATUS_NO_RISE, kp.STATUS_NO_FLAT, kp.STATUS_RISE_FROM_FIRST} <= set(seen)
    assert deterministic or n_open >= 3, n_open


# --- knee_methods.py: the hinge fit against a loop of least-squares fits ------------------------

def _hinge_rss(u, y, sw, k):
    """(rss, c, s1, s2) of the weighted hinge at knee k: numpy's lstsq of one cell."""
    d = u - k
    x = np.stack([np.ones_like(u), np.minimum(d, 0), np.maximum(d, 0)], axis=1) * sw[:, None]
    beta, *_ = np.linalg.lstsq(x, y * sw, rcond=None)
    r = y * sw - x @ beta
    return float(r @ r), *(float(b) for b in beta)


def _line(u, y, sw):
    x = np.stack([np.ones_like(u), u], axis=1) * sw[:, None]
    beta, *_ = np.linalg.lstsq(x, y * sw, rcond=None)
    r = y * sw - x @ beta
    return float(r @ r), float(beta[1]), x


def _sup_f(u, y, sw, grid, dof):
    rl = _line(u, y, sw)[0]
    best = 0.0
    for g in grid:
        r, _, s1, s2 = _hinge_rss(u, y, sw, g)
        if s2 - s1 > 0:
            best = max(best, (rl - r) / max(r, 1e-300) * dof)
    return best


def _ref_fit_knee(p, y, se, par, seed):
    """fit_knee written again from its docstring: every grid cell fitted alone, the null by
    the same rng's draws, the refined knee by scipy's bounded minimiser of the profile."""
    from scipy.optimize import minimize_scalar
    levels = np.unique(p)
    n, n_lev = p.size, levels.size
    if n_lev < par.min_points or n < 5:
        return dict(status=kp.STATUS_TOO_FEW)
    u = (p - levels[0]) / 1e5
    w = 1.0 / se ** 2
    sw = np.sqrt(w / w.mean())
    lo, hi = u.min(), u.max()
    n_grid = max(math.ceil((hi - lo) / (par.grid_step_pa / 1e5)), 8)
    cell = (hi - lo) / n_grid
    grid = lo + (np.arange(n_grid) + 0.5) * cell
    dof = n - 4
    fits = [_hinge_rss(u, y, sw, g) for g in grid]
    rss = np.array([f[0] for f in fits])
    valid = np.array([f[3] - f[2] > 0 for f in fits])
    sup_f = _sup_f(u, y, sw, grid, dof)
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n, par.null_draws)) / sw[:, None]
    g_null = grid[::max(1, n_grid // 100)]
    sup_null = np.array([_sup_f(u, z[:, i], sw, g_null, dof) for i in range(par.null_draws)])
    p_value = (1 + np.sum(sup_null >= sup_f)) / (par.null_draws + 1)
    i_best = int(np.argmin(np.where(valid, rss, np.inf))) if valid.any() else int(np.argmin(rss))
    out = dict(n_points=n, n_levels=n_lev, sup_f=sup_f, p_value=p_value, uyw=(u, y, sw),
               grid=grid)
    out.update(rss=rss, valid=valid, i_best=i_best, cell=cell, lo=lo, hi=hi, dof=dof,
               rss_best=float(rss[i_best]), grid_best=float(grid[i_best]))
    if p_value > par.test_alpha:
        rl, slope, x = _line(u, y, sw)
        var = rl / (n - 2) * np.linalg.inv(x.T @ x)[1, 1]
        t = slope / math.sqrt(var) if var > 0 else math.inf
        out["status"] = kp.STATUS_NO_KNEE if t > t_dist.ppf(1 - par.test_alpha, n - 2) \
            else kp.STATUS_NO_RISE
        out["knee_candidate_pa"] = levels[0] + grid[i_best] * 1e5
        return out
    res = minimize_scalar(lambda k: _hinge_rss(u, y, sw, k)[0], method="bounded",
                          bounds=(max(grid[i_best] - cell, lo), min(grid[i_best] + cell, hi)),
                          options=dict(xatol=1e-12))
    k = float(res.x)
    r_k, c, s1, s2 = _hinge_rss(u, y, sw, k)
    if not (r_k <= rss[i_best] * (1 + 1e-12) and s2 > s1):
        k = grid[i_best]
    out["knee_candidate_pa"] = levels[0] + k * 1e5
    out["status"] = kp.STATUS_RISE_FROM_FIRST if k < np.unique(u)[1] else kp.STATUS_OK
    return out


def _random_hinge(rng):
    """A design of 5-10 levels (0-4 bar gauge, absolute Pa), 1-3 runs a level, a hinge, a
    line, a flat curve or a rise from the first level, with unequal se."""
    n_lev = int(rng.integers(5, 11))
    levels = 101325.0 + np.sort(rng.choice(np.arange(0, 41) * 1e4, n_lev, replace=False))
    p = np.repeat(levels, rng.integers(1, 4, n_lev))
    kind = int(rng.integers(0, 4))
    lo_l, hi_l = levels[0], levels[-1]
    if kind == 0:
        k = rng.uniform(lo_l + 0.3 * (hi_l - lo_l), lo_l + 0.8 * (hi_l - lo_l))
        s1, s2 = rng.uniform(0, 0.01) / 1e5, rng.uniform(0.05, 0.3) / 1e5
    elif kind == 1:
        k, s1, s2 = lo_l, 0.1 / 1e5, 0.1 / 1e5
    elif kind == 2:
        k, s1, s2 = lo_l, 0.0, 0.0
    else:
        k = lo_l + rng.uniform(0, 0.1) * (hi_l - lo_l)
        s1, s2 = 0.0, rng.uniform(0.05, 0.3) / 1e5
    se = rng.uniform(0.002, 0.01, p.size)
    y = km.hinge(p, k, 0.3, s1, s2) + rng.normal(0, 1, p.size) * se * rng.uniform(0.3, 2)
    return p, y, se


def test_fit_knee_is_the_hinge_fit_written_again_by_a_loop_of_lstsq_fits():
    """fit_knee on 30 random designs and curves (hinges, lines, flat curves, rises from the
    first level; repeats; coarse and fine grids down to the 8-cell minimum; confidence 0.8-0.99,
    test_alpha 0.01-0.2) against the reference above: status, counts, sup-F, the Monte Carlo
    p value (the same draws), the candidate and refined knee, the hinge's tau and slopes, the
    profile interval and its openness."""
    rng = np.random.default_rng(16)
    seen = set()
    for trial in range(30):
        p, y, se = _random_hinge(rng)
        par = build(kp.KneeParams, {
            "null_draws": 99, "grid_step_pa": float(rng.choice([1e4, 4e4, 1e5])),
            "confidence": float(rng.choice([0.8, 0.95, 0.99])),
            "test_alpha": float(rng.choice([0.01, 0.05, 0.2]))}, "fit.knee")
        got = km.fit_knee(p, y, se, par, np.random.default_rng(trial))
        want = _ref_fit_knee(p, y, se, par, trial)
        seen.add(got.status)
        refined = (kp.STATUS_OK, kp.STATUS_RISE_FROM_FIRST)     # which: where lmfit ends
        assert got.status == want["status"] or {got.status, want["status"]} <= set(refined), trial
        assert got.confidence == par.confidence
        if got.status == kp.STATUS_TOO_FEW:
            continue
        assert (got.n_points, got.n_levels) == (want["n_points"], want["n_levels"])
        assert got.sup_f == pytest.approx(want["sup_f"], rel=1e-7, abs=1e-9), trial
        assert got.p_value == want["p_value"], trial
        u_lv = (np.unique(p) - p.min()) / 1e5
        k_got, k_want = ((x - p.min()) / 1e5 for x in (got.knee_candidate_pa,
                                                          want["knee_candidate_pa"]))
        uyw = want["uyw"]
        if got.status in (kp.STATUS_NO_KNEE, kp.STATUS_NO_RISE):
            # a best valid grid cell: its centre, its rss the least (before the second level
            # and after the last but one the profile is flat, so the place may differ there)
            assert np.min(np.abs(want["grid"] - k_got)) < 1e-12, trial
            assert _hinge_rss(*uyw, k_got)[0] == pytest.approx(want["rss_best"], rel=1e-9)
            if u_lv[1] < k_want < u_lv[-2]:
                assert k_got == pytest.approx(k_want, abs=1e-9), trial
            assert math.isnan(got.knee_pa) and math.isnan(got.slope_above_s_pa)
            continue
        # refined from the best cell: no worse than it, and on a fine grid the reference's
        # local minimum (on a coarse one lmfit may stop in another local minimum of the
        # profile, whose kinks are at the data)
        r_got = _hinge_rss(*uyw, k_got)[0]
        assert r_got <= want["rss_best"] * (1 + 1e-9), trial
        if par.grid_step_pa == 1e4 and u_lv[1] < k_want < u_lv[-2]:
            assert k_got == pytest.approx(k_want, abs=0.5e-5), trial
        # the hinge's coefficients are the weighted least squares at the knee it reports
        _, c, s1, s2 = _hinge_rss(*uyw, k_got)
        assert got.tau_at_knee_s == pytest.approx(c, rel=1e-4)   # lmfit stops short
        assert got.slope_below_s_pa == pytest.approx(s1 / 1e5, rel=1e-2, abs=1e-9)
        assert got.slope_above_s_pa == pytest.approx(s2 / 1e5, rel=1e-2)
        if got.status == kp.STATUS_RISE_FROM_FIRST:
            assert k_got < u_lv[1]
            assert math.isnan(got.knee_pa) and not got.interval_open
            continue
        assert k_got >= u_lv[1]
        assert got.knee_pa == got.knee_candidate_pa
        # the profile interval: grid cells whose F against the knee's rss is within the
        # quantile (and valid), the best cell always, widened by half a cell, clipped to the
        # data and made to hold the knee
        inside = ((want["rss"] - r_got) / r_got * want["dof"]
                  <= f_dist.ppf(par.confidence, 1, want["dof"])) & want["valid"]
        inside[want["i_best"]] = True
        g, half = want["grid"], want["cell"] / 2
        lo_k = max(min(g[inside].min() - half, k_got), want["lo"])
        hi_k = min(max(g[inside].max() + half, k_got), want["hi"])
        assert got.knee_lo_pa == pytest.approx(p.min() + lo_k * 1e5, abs=0.5), trial
        assert got.knee_hi_pa == pytest.approx(p.min() + hi_k * 1e5, abs=0.5), trial
        assert got.interval_open == bool(inside[0] or inside[-1]), trial
    assert {kp.STATUS_OK, kp.STATUS_NO_KNEE, kp.STATUS_NO_RISE} <= seen


def test_kneedle_of_three_levels_and_of_a_curve_that_ends_where_it_began():
    """kneedle needs 3 levels, not 4 (it returns the farthest level below the chord, by hand:
    means 0, 0.1, 1 at 0, 1, 2 bar: the middle one); a curve whose last mean equals its
    first (span > 0) does not rise: NaN; one that ends a hair higher does."""
    assert km.kneedle([0.0, 1e5, 2e5], [0.0, 0.1, 1.0]) == 1e5
    assert km.kneedle([0.0, 0.0, 1e5, 2e5], [0.0, 0.0, 0.1, 1.0]) == 1e5
    assert math.isnan(km.kneedle([0.0, 1e5], [0.0, 1.0]))
    assert math.isnan(km.kneedle([0.0, 1e5, 2e5, 3e5], [1.0, 0.0, 0.5, 1.0]))
    assert km.kneedle([0.0, 1e5, 2e5, 3e5], [1.0, 0.0, 0.5, 1.0 + 1e-9]) == 1e5
    assert math.isnan(km.kneedle([0.0, 1e5, 2e5], [1.0, 1.0, 1.0]))


# --- parameter classes: defaults and every bound of check() -----------------------------------

def _packaged(section: str) -> dict:
    from pipeline.params import defaults_path, load_params
    d = load_params(defaults_path())
    for key in section.split("."):
        d = d[key]
    return d


@pytest.mark.parametrize("cls_path, section", [
    ("pipeline.analysis.knee_params:KneeParams", "fit.knee"),
    ("pipeline.analysis.stickslip:StickSlipParams", "kinematics.stick_slip")])
def test_a_params_class_built_without_values_is_the_packaged_defaults(cls_path, section):
    """pipeline/defaults/params.yaml is the one home of every default (test_params_defaults):
    the dataclass's own defaults, which a caller that builds it in code gets, must be those
    values, field by field (a moved constant in the class would give such a caller another
    knee or another stick-slip rule than the pipeline's)."""
    import importlib

    from pipeline.params import build
    mod, name = cls_path.split(":")
    cls = getattr(importlib.import_module(mod), name)
    want = build(cls, _packaged(section), section)
    assert cls() == want
    assert set(_packaged(section)) == {f.name for f in __import__("dataclasses").fields(cls)}


_KNEE_BOUNDS = {   # field: (allowed values at or near each edge, refused values past it)
    "slowdowns": ([(1e-9,), (1 - 1e-9,), (0.02, 0.5)], [(), (0.0,), (1.0,), (0.1, 1.5)]),
    "max_interp_c_re": ([1e-9, 1 - 1e-9], [0.0, 1.0]),
    "flat_fraction_of_supply": ([1e-9, 1 - 1e-9], [0.0, 1.0]),
    "rise_fraction": ([1e-9, 1 - 1e-9], [0.0, 1.0]),
    "interval_draws": ([100], [99]),
    "min_points": ([5], [4]),
    "grid_step_pa": ([1e-9, 1e12], [0.0, -1.0, math.inf, math.nan]),
    "confidence": ([0.5 + 1e-9, 1 - 1e-9], [0.5, 1.0]),
    "test_alpha": ([1e-9, 0.5 - 1e-9], [0.0, 0.5]),
    "null_draws": ([99], [98]),
    "seed": ([0], [-1]),
}


@pytest.mark.parametrize("name", sorted(_KNEE_BOUNDS))
def test_knee_params_check_takes_each_edge_and_refuses_just_past_it_naming_the_key(name):
    import dataclasses

    from pipeline.errors import ParamsError
    ok, bad = _KNEE_BOUNDS[name]
    base = kp.KneeParams()
    base.check("fit.knee")
    for value in ok:
        dataclasses.replace(base, **{name: value}).check("fit.knee")
    for value in bad:
        with pytest.raises(ParamsError, match=rf"^fit\.knee\.{name} = "):
            dataclasses.replace(base, **{name: value}).check("fit.knee")


def test_stick_slip_params_check_takes_each_edge_and_refuses_just_past_it_naming_the_key():
    import dataclasses

    from pipeline.analysis.stickslip import StickSlipParams
    from pipeline.errors import ParamsError
    base = StickSlipParams()
    base.check()
    for name in ("threshold_m_s", "min_duration_s", "reference_speed_m_s", "noise_factor"):
        dataclasses.replace(base, **{name: 1e-12}).check("k.s")
        for value in (0.0, -1.0, math.inf, math.nan):
            with pytest.raises(ParamsError, match=rf"^k\.s\.{name} = .* must be a positive"):
                dataclasses.replace(base, **{name: value}).check("k.s")
    dataclasses.replace(base, hysteresis_m_s=0.0).check("k.s")
    for value in (-1e-12, math.inf, math.nan):
        with pytest.raises(ParamsError, match=r"^k\.s\.hysteresis_m_s = .* must be >= 0"):
            dataclasses.replace(base, hysteresis_m_s=value).check("k.s")
    dataclasses.replace(base, band=(0.0, 1.0)).check("k.s")
    with pytest.raises(ParamsError, match=r"^k\.s\.band = "):
        dataclasses.replace(base, band=(0.5, 0.5)).check("k.s")
    # min_duration_s against the sampling: two samples (less a rounding of 1e-6) up to the run
    p = dataclasses.replace(base, min_duration_s=0.02)
    p.check_for(0.01, 0.02)
    p.check_for(0.01 * (1 + 0.9e-6), 5.0)
    with pytest.raises(ParamsError, match=r"shorter than 2 samples at 90.9091 Hz"):
        p.check_for(0.011, 5.0)
    with pytest.raises(ParamsError, match=r"longer than the run \(0.0199 s\)"):
        p.check_for(0.001, 0.0199)
    # the default where is the params key
    with pytest.raises(ParamsError, match=r"^kinematics\.stick_slip\.noise_factor = "):
        dataclasses.replace(base, noise_factor=0.0).check()
    with pytest.raises(ParamsError, match=r"^kinematics\.stick_slip\.min_duration_s = "):
        p.check_for(0.02, 5.0)


# --- knee_threshold.py: the design knee written again -----------------------------------------

from pipeline.analysis import knee_threshold as kt  # noqa: E402


def _ref_levels(p, y, se, cen):
    """levels_of by a plain loop over the distinct levels, with the statistics module."""
    import statistics
    out = []
    for q in sorted(set(p.tolist())):
        idx = [i for i in range(p.size) if p[i] == q]
        meas = [i for i in idx if not cen[i] and math.isfinite(y[i])]
        if meas:
            ys = [y[i] for i in meas]
            ss = [0.0 if math.isnan(se[i]) else se[i] for i in meas]
            own = math.sqrt(sum(s * s for s in ss) / len(ss) / len(ss))
            spread = statistics.stdev(ys) / math.sqrt(len(ys)) if len(ys) > 1 else 0.0
            out.append((q, statistics.fmean(ys), max(own, spread), False, len(idx)))
        else:
            out.append((q, min(y[i] for i in idx), 0.0, True, len(idx)))
    return out


def test_levels_of_is_a_loop_over_the_levels_with_the_statistics_module():
    rng = np.random.default_rng(17)
    for _ in range(200):
        n = int(rng.integers(1, 12))
        p = rng.choice([0.0, 1e5, 2e5, 3e5], n)
        y = rng.uniform(0.1, 1.0, n)
        se = rng.uniform(0.0, 0.05, n)
        se[rng.uniform(size=n) < 0.1] = np.nan
        cen = rng.uniform(size=n) < 0.3
        lv = kt.levels_of(p, y, se, cen)
        want = _ref_levels(p, y, se, cen)
        assert lv.p_pa.tolist() == [w[0] for w in want]
        np.testing.assert_allclose(lv.value_s, [w[1] for w in want], rtol=1e-12)
        np.testing.assert_allclose(lv.se_s, [w[2] for w in want], rtol=1e-12, atol=1e-15)
        assert lv.censored.tolist() == [w[3] for w in want]
        assert lv.n.tolist() == [w[4] for w in want]


def _ref_threshold_knee(lv, p_s, par, seed, deterministic):
    from scipy.stats import norm
    p, v, se, cen = lv.p_pa, lv.value_s, lv.se_s, lv.censored
    n_cen = int(cen.sum())
    if p.size < par.min_points:
        return dict(status=kp.STATUS_TOO_FEW, n_censored_levels=n_cen)
    flat = (p <= par.flat_fraction_of_supply * p_s) & ~cen
    if flat.sum() < 2:
        return dict(status=kp.STATUS_NO_FLAT, n_censored_levels=n_cen, n_flat=int(flat.sum()))

    def crossing(vals):
        f = float(np.mean(vals[flat]))
        t = f * (1 + par.rise_fraction)
        js = [i for i in range(p.size) if vals[i] > t]
        if not js:
            return math.nan, -1, t, f
        j = js[0]
        if j == 0:
            return float(p[0]), 0, t, f
        return float(np.interp(t, [vals[j - 1], vals[j]], [p[j - 1], p[j]])), j, t, f
    knee, j, thr, flat_lvl = crossing(v)
    out = dict(n_censored_levels=n_cen, tau_flat_s=flat_lvl, tau_threshold_s=thr)
    if j < 0:
        return dict(out, status=kp.STATUS_NO_RISE)
    if j == 0 or flat[j]:
        return dict(out, status=kp.STATUS_RISE_FROM_FIRST, p_j=p[j])
    z = norm.ppf(0.5 + par.confidence / 2)
    se_flat = math.sqrt(sum(se[flat] ** 2)) / flat.sum()
    thr_hi = (flat_lvl + z * se_flat) * (1 + par.rise_fraction)
    lower = [v[i] if cen[i] else v[i] - z * se[i] for i in range(p.size)]
    if not any(x > thr_hi for x in lower[j:]):
        return dict(out, status=kp.STATUS_WITHIN_NOISE)
    out.update(status=kp.STATUS_OK, knee_pa=knee, from_censored=bool(cen[j]))
    if deterministic:
        return dict(out, knee_lo_pa=math.nan, knee_hi_pa=math.nan, interval_open=False,
                    se_scale=1.0)
    fv, fs = v[flat], se[flat]
    scale = 1.0
    if np.all(fs > 0):
        scale = max(1.0, math.sqrt(sum(((fv - fv.mean()) / fs) ** 2) / (fv.size - 1)))
    rng = np.random.default_rng(seed)
    draws = rng.standard_normal((par.interval_draws, p.size)) * se * scale + v
    draws[:, cen] = v[cen]
    ks = np.array([crossing(d)[0] for d in draws])
    n_missing = int(np.sum(np.isnan(ks)))
    ks[np.isnan(ks)] = p[-1]
    a = 1 - par.confidence
    lo, hi = np.quantile(ks, [a / 2, 1 - a / 2])
    return dict(out, knee_lo_pa=min(lo, knee), knee_hi_pa=max(hi, knee), se_scale=scale,
                interval_open=n_missing / ks.size > a / 2 or bool(cen[j]))


@pytest.mark.parametrize("deterministic", [False, True])
def test_threshold_knee_is_the_design_knee_written_again(deterministic):
    """threshold_knee on 150 random curves (4-8 levels of 0-4 bar, repeats, censored levels,
    flat levels with and without se, rises large and within noise, supplies 3-6 bar, rise
    fractions 2-30 %, confidence 0.8-0.99) against the reference above: every status, the
    flat level and threshold, the knee, from_censored, the Birge scale, the interval of the
    same draws and its openness, the count of censored levels."""
    rng = np.random.default_rng(18)
    seen = set()
    n_open = 0
    for trial in range(150):
        n_lev = int(rng.integers(4, 9))
        p = np.repeat(np.arange(n_lev) * 0.5e5, rng.integers(1, 3, n_lev))
        rise = np.maximum(p - rng.uniform(0.5e5, 3e5), 0) * rng.uniform(0.0, 1.0) / 1e5
        y = 0.5 + rise + rng.normal(0, 0.01, p.size)
        se = np.full(p.size, 0.01) * rng.choice([0.0, 0.2, 1.0, 3.0])
        rf = float(rng.choice([0.02, 0.05, 0.3]))
        if rng.uniform() < 0.3:       # only the top level rises, to about the threshold
            y = 0.5 + rng.normal(0, 0.01, p.size)
            y[p == p.max()] += 0.5 * rf * rng.uniform(1.5, 3.0)
            se = np.full(p.size, 0.002)                       # the flat scatter is 5 x that
        cen = (rng.uniform(size=p.size) < 0.15) & (p > 1e5)
        if rng.uniform() < 0.1:
            cen[:] = False
            cen[p == 0] = True                                # a censored flat level
        lv = kt.levels_of(p, y, se, cen)
        par = build(kp.KneeParams, {
            "rise_fraction": rf,
            "confidence": float(rng.choice([0.8, 0.95, 0.99])), "interval_draws": 100,
            "min_points": int(rng.choice([5, 6]))}, "fit.knee")
        p_s = float(rng.choice([3e5, 5e5, 6e5]))
        got = kt.threshold_knee(lv, p_s, par, np.random.default_rng(trial),
                                **(dict(deterministic=True) if deterministic else {}))
        want = _ref_threshold_knee(lv, p_s, par, trial, deterministic)
        seen.add(got.status)
        assert got.status == want["status"], trial
        assert got.n_censored_levels == want["n_censored_levels"]
        assert bool(got.reason) == (got.status != kp.STATUS_OK)
        if got.status == kp.STATUS_TOO_FEW:
            assert got.reason == (f"{lv.p_pa.size} distinct p_r0 levels; need at least "
                                  f"{par.min_points}")
        elif got.status == kp.STATUS_RISE_FROM_FIRST:
            assert got.reason.endswith(f"already at p_r0 = {want['p_j']:.4g} Pa, inside the "
                                       f"flat region: no flat part"), trial
        elif got.status == kp.STATUS_NO_FLAT:
            assert got.reason.startswith(f"{want['n_flat']} measured level(s) at p_r0 <= ")
        if got.status in (kp.STATUS_TOO_FEW, kp.STATUS_NO_FLAT):
            assert math.isnan(got.tau_flat_s) and math.isnan(got.knee_pa)
            continue
        assert got.tau_flat_s == pytest.approx(want["tau_flat_s"], rel=1e-12)
        assert got.tau_threshold_s == pytest.approx(want["tau_threshold_s"], rel=1e-12)
        if got.status != kp.STATUS_OK:
            assert math.isnan(got.knee_pa) and not got.interval_open and not got.from_censored
            assert math.isnan(got.se_scale)
            continue
        assert got.knee_pa == pytest.approx(want["knee_pa"], rel=1e-12)
        assert got.from_censored == want["from_censored"]
        assert got.se_scale == pytest.approx(want["se_scale"], rel=1e-12)
        assert got.interval_open == want["interval_open"], trial
        n_open += got.interval_open and not got.from_censored
        for key in ("knee_lo_pa", "knee_hi_pa"):
            if deterministic:
                assert math.isnan(getattr(got, key))
            else:
                assert getattr(got, key) == pytest.approx(want[key], rel=1e-12), (trial, key)
    assert seen == {kp.STATUS_OK, kp.STATUS_TOO_FEW, kp.STATUS_NO_FLAT, kp.STATUS_NO_RISE,
                    kp.STATUS_RISE_FROM_FIRST, kp.STATUS_WITHIN_NOISE}, seen
    assert deterministic or n_open >= 3, n_open


# --- stepmeasure.py: the small pieces by brute force -------------------------------------------

from pipeline.analysis import stepmeasure as sm  # noqa: E402


def test_envelope_and_first_estimate_are_a_loop_over_the_samples():
    """envelope: the running max from the start and the running min from the end, by a loop;
    _first_estimate: the midpoint of the sample before the first at or above the level (the
    first sample if that is sample 0) and the sample after the last one below it (the last
    sample at most), NaN when never reached; random noisy rises, levels at samples exactly."""
    rng = np.random.default_rng(19)
    for _ in range(400):
        n = int(rng.integers(1, 30))
        t = np.cumsum(rng.uniform(0.1, 1.0, n))
        x = np.round(np.cumsum(rng.normal(0.3, 1.0, n)), 1)
        run_max = [max(x[: i + 1]) for i in range(n)]
        rev_min = [min(x[i:]) for i in range(n)]
        env = sm.envelope(x)
        assert env[0].tolist() == run_max and env[1].tolist() == rev_min
        for level in list(rng.choice(x, 3)) + [float(x.max()) + 0.05, float(x.min()) - 1.0]:
            at_or_above = [i for i in range(n) if x[i] >= level]
            got = sm._first_estimate(t, env, level)
            if not at_or_above:
                assert math.isnan(got)
                continue
            i_first = at_or_above[0]
            below = [i for i in range(n) if x[i] < level]
            i_last = max(below[-1] if below else -1, i_first - 1)
            a = t[i_first - 1] if i_first > 0 else t[0]
            b = t[min(i_last + 1, n - 1)]
            assert got == 0.5 * (a + b), (x, level)


def test_noise_sd_is_scipys_normal_scaled_mad_of_the_second_differences_over_root_six():
    from scipy.stats import median_abs_deviation
    rng = np.random.default_rng(20)
    for n in range(0, 40):
        x = np.cumsum(rng.normal(0.0, 1.0, n)) + rng.standard_t(3, n)
        got = sm.noise_sd_second_diff(x)
        if n < 5:                                    # fewer than 3 second differences
            assert got == 0.0
            continue
        want = median_abs_deviation(np.diff(x, 2), scale="normal") / math.sqrt(6.0)
        assert got == pytest.approx(want, rel=2e-5)   # 1.4826 against 1 / Phi^-1(3/4)
    # white noise of sd 0.01: the estimate is near 0.01 (var(d2) = 6 sigma^2)
    assert sm.noise_sd_second_diff(rng.normal(0, 0.01, 20000)) == pytest.approx(0.01, rel=0.03)


# --- stickslip.py: the threshold, the Schmitt trigger and a stroke's events by a loop ----------

from pipeline.analysis import stickslip as ss  # noqa: E402


def test_schmitt_slow_is_a_sample_by_sample_state_machine():
    rng = np.random.default_rng(21)
    for _ in range(300):
        n = int(rng.integers(0, 25))
        s = np.round(rng.uniform(0.0, 0.2, n), 2)
        s[rng.uniform(size=n) < 0.15] = np.nan
        low, high = 0.07, float(rng.choice([0.07, 0.09]))
        initial = bool(rng.integers(0, 2))
        state, want = initial, []
        for x in s:
            if x < low:
                state = True
            elif x > high:
                state = False
            want.append(state)                     # NaN, or between low and high: kept
        assert ss.schmitt_slow(s, low, high, initial).tolist() == want
        if not initial:
            assert ss.schmitt_slow(s, low, high).tolist() == want      # the default: fast


def test_rig_threshold_is_the_paper_one_unless_the_rig_cannot_arm_it_then_the_larger_scaling():
    """By hand over random rigs: a stroke speed at or above threshold + hysteresis (or NaN,
    zero, negative) keeps the paper's threshold; below it the threshold is the larger of the
    speed ratio's and noise_factor x the noise floor, the hysteresis scaled alike, and the
    basis says which."""
    p = ss.StickSlipParams()
    high = p.threshold_m_s + p.hysteresis_m_s
    for speed in (high, high * 1.5, math.nan, 0.0, -0.05, math.inf):
        r = ss.rig_threshold(p, speed, 0.001)
        assert (r.threshold_m_s, r.hysteresis_m_s, r.scale) == (p.threshold_m_s,
                                                                  p.hysteresis_m_s, 1.0)
        assert r.basis == "paper: kinematics.stick_slip.threshold_m_s"
    rng = np.random.default_rng(22)
    for _ in range(200):
        speed = rng.uniform(1e-3, high * (1 - 1e-9))
        floor = float(rng.choice([math.nan, rng.uniform(0, 0.01)]))
        r = ss.rig_threshold(p, speed, floor)
        by_speed = 0.07 * speed / 0.34
        by_noise = 5.0 * floor if math.isfinite(floor) else 0.0
        thr = max(by_speed, by_noise)
        assert r.threshold_m_s == pytest.approx(thr, rel=1e-12)
        assert r.scale == pytest.approx(thr / 0.07, rel=1e-12)
        assert r.hysteresis_m_s == pytest.approx(0.02 * thr / 0.07, rel=1e-12)
        how = (f"5 x noise floor {floor * 1e3:.3g} mm/s" if by_noise > by_speed else
               f"0.07 m/s x stroke speed {speed * 1e3:.3g} mm/s / 0.34 m/s")
        assert r.basis == f"slow rig (stroke speed {speed * 1e3:.3g} mm/s < 0.09 m/s): {how}"
    assert ss.rig_threshold(p, high * (1 - 1e-12)).scale < 1.0      # just below: scaled


def _ref_stroke_events(t, x, v, direction, stroke_m, par, stroke, run_id):
    n = t.size
    if n < 2:
        return []
    high = par.threshold_m_s + par.hysteresis_m_s
    frac = [x[i] / stroke_m if direction > 0 else 1.0 - x[i] / stroke_m for i in range(n)]
    band = [par.band[0] <= f <= par.band[1] for f in frac]            # NaN: False
    armed = [i for i in range(n) if band[i] and direction * v[i] > high]
    if not armed:
        return []
    state, cand = False, []
    for i in range(armed[0], n):
        a = abs(v[i])
        if a < par.threshold_m_s:
            state = True
        elif a > high:
            state = False
        cand.append((i, state and band[i]))
    rows, i = [], 0
    while i < len(cand):
        if not cand[i][1]:
            i += 1
            continue
        j = i
        while j < len(cand) and cand[j][1]:
            j += 1
        s = cand[i][0]
        e = cand[j][0] if j < len(cand) else n
        t0, t1 = t[s], (t[e] if e < n else t[-1])
        if t1 - t0 >= par.min_duration_s:
            seg = [abs(v[k]) for k in range(s, e) if not math.isnan(v[k])]
            rows.append((run_id, stroke, "stall" if e >= n else "stick-slip", t0, t1, t1 - t0,
                         min(seg) if seg else math.nan, x[s], frac[s]))
        i = j
    return rows


def test_stroke_events_are_the_loop_over_the_strokes_samples():
    """stroke_events on 300 random strokes (both directions, speeds that dip below the
    threshold and stay between the edges, NaN speeds and positions, stalls at the end, events
    shorter and longer than min_duration_s, bands of 5-95 % and 0-100 %, slices of a longer
    record) against a plain loop: each event's kind, times, duration, slowest speed, position
    and travel fraction."""
    rng = np.random.default_rng(23)
    n_rows = n_stall = 0
    for _ in range(300):
        n = int(rng.integers(1, 60))
        t = np.cumsum(rng.uniform(0.004, 0.012, n + 10))
        direction = int(rng.choice([1, -1]))
        stroke_m = 0.2
        x = np.linspace(0.0, stroke_m, n + 10)[:: direction] + rng.normal(0, 0.002, n + 10)
        v = direction * np.abs(rng.choice([0.3, 0.08, 0.05, 0.0, 0.2], n + 10)
                               + rng.normal(0, 0.01, n + 10))
        v[rng.uniform(size=n + 10) < 0.05] = np.nan
        x[rng.uniform(size=n + 10) < 0.03] = np.nan
        par = ss.StickSlipParams(min_duration_s=float(rng.choice([0.005, 0.02])),
                                 band=tuple(rng.choice([(0.05, 0.95), (0.0, 1.0)])))
        i0 = int(rng.integers(0, 6))
        got = ss.stroke_events(t, x, v, i0, i0 + n, direction, stroke_m=stroke_m, params=par,
                               stroke=7, run_id="r")
        want = _ref_stroke_events(t[i0:i0 + n], x[i0:i0 + n], v[i0:i0 + n], direction,
                                  stroke_m, par, 7, "r")
        assert len(got) == len(want), (t, x, v)
        for g, w in zip(got, want):
            assert g[:3] == w[:3]
            np.testing.assert_allclose(np.array(g[3:], float), np.array(w[3:], float),
                                       rtol=1e-12, atol=1e-15)
        n_rows += len(got)
        n_stall += sum(g[2] == "stall" for g in got)
    assert n_rows > 100 and n_stall > 10


# --- knee.py: C_re of a knee and the level abscissae by hand ------------------------------------

from pipeline.analysis import knee as kn  # noqa: E402
from pipeline.errors import AnalysisError  # noqa: E402


def test_c_re_of_random_knees_is_eq_10_gauge_and_absolute_with_eq_2_and_its_interval_check():
    """c_re on 300 random knees, supplies and ambients against eq. 10 by hand (gauge:
    (k - p_atm) / (P_s - p_atm); absolute: k / P_s; each end of the interval alike), eq. 2 for
    C_r at kappa 1.1-1.67, and C_r in the absolute interval with both ends inclusive."""
    rng = np.random.default_rng(24)
    n_in = 0
    for _ in range(300):
        p_atm = rng.uniform(0.8e5, 1.1e5)
        p_s = p_atm + rng.uniform(1e5, 8e5)
        k, lo, hi = np.sort(rng.uniform(p_atm, p_s, 3))[[1, 0, 2]]
        kappa = float(rng.choice([1.1, 1.4, 5 / 3]))
        fit = km.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=k, knee_lo_pa=lo, knee_hi_pa=hi)
        r = kn.c_re(fit, p_s, p_atm, kappa)
        g = p_s - p_atm
        cr = (2 / (kappa + 1)) ** (kappa / (kappa - 1))
        assert (r.c_re, r.c_re_lo, r.c_re_hi) == pytest.approx(
            ((k - p_atm) / g, (lo - p_atm) / g, (hi - p_atm) / g), rel=1e-12)
        assert (r.c_re_abs, r.c_re_abs_lo, r.c_re_abs_hi) == pytest.approx(
            (k / p_s, lo / p_s, hi / p_s), rel=1e-12)
        assert r.c_r == pytest.approx(cr, rel=1e-12)
        assert kn.critical_pressure_ratio(kappa) == pytest.approx(cr, rel=1e-12)
        assert r.c_re_abs_minus_c_r == pytest.approx(k / p_s - cr, rel=1e-9, abs=1e-15)
        assert r.c_r_in_interval == (lo / p_s <= cr <= hi / p_s)
        n_in += r.c_r_in_interval
    assert 0 < n_in < 300
    # both ends inclusive: an interval that ends exactly at C_r holds it
    cr = kn.critical_pressure_ratio()
    for lo, hi in ((cr * 5e5, 4e5), (2e5, cr * 5e5)):
        fit = km.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=3e5, knee_lo_pa=lo, knee_hi_pa=hi)
        assert kn.c_re(fit, 5e5, 1e5).c_r_in_interval
    # refusals: a knee not ok, a supply not above ambient, no ambient, kappa not above 1
    fit = km.KneeFit(kp.STATUS_OK, "", 9, 9, knee_pa=3e5, knee_lo_pa=2e5, knee_hi_pa=4e5)
    with pytest.raises(AnalysisError, match="no C_re for a knee with status 'no_knee': why"):
        kn.c_re(km.KneeFit(kp.STATUS_NO_KNEE, "why", 9, 9), 5e5, 1e5)
    for p_s, p_atm in ((1e5, 1e5), (0.9e5, 1e5), (5e5, 0.0), (5e5, -1.0)):
        with pytest.raises(AnalysisError, match=r"must exceed ambient"):
            kn.c_re(fit, p_s, p_atm)
    kn.c_re(fit, 1e5 + 1e-6, 1e5)
    for kappa in (1.0, 0.5):
        with pytest.raises(AnalysisError, match=f"heat capacity ratio k = {kappa} must be above 1"):
            kn.critical_pressure_ratio(kappa)
    assert kn.critical_pressure_ratio(1.0 + 1e-9) > 0


def test_level_abscissae_are_the_mean_measured_p_r0_per_level_with_its_se_by_a_loop():
    """_level_abscissae on 300 random step tables (repeats, missing measurements and se, no
    measurement columns): per nominal level the mean measured p_r0 and the larger of the
    runs' rms se / sqrt(n) and the spread's sd / sqrt(n); the nominal with se 0 where nothing
    was measured; the nominal levels when the means are not strictly increasing."""
    import statistics

    import pandas as pd
    rng = np.random.default_rng(25)
    n_fallback = 0
    for _ in range(300):
        n = int(rng.integers(1, 12))
        nom = rng.choice([0.0, 0.5e5, 1e5, 1.5e5], n)
        meas = nom + rng.normal(0, 1e3, n) * rng.choice([1.0, 40.0])
        meas[rng.uniform(size=n) < 0.2] = np.nan
        se = rng.uniform(10, 500, n)
        se[rng.uniform(size=n) < 0.2] = np.nan
        cols = dict(p_r0_gauge_pa=nom)
        if rng.uniform() < 0.9:
            cols["p_r0_measured_gauge_pa"] = meas
            if rng.uniform() < 0.9:
                cols["se_p_r0_pa"] = se
        use = pd.DataFrame(cols)
        lv = kt.levels_of(nom, np.ones(n), np.zeros(n), np.zeros(n, bool))
        got_p, got_se = kn._level_abscissae(use, lv)
        want_p, want_se = [], []
        for q in lv.p_pa:
            at = [i for i in range(n) if nom[i] == q and "p_r0_measured_gauge_pa" in cols
                  and math.isfinite(meas[i])]
            if at:
                ms = [meas[i] for i in at]
                ss = [0.0 if "se_p_r0_pa" not in cols or math.isnan(se[i]) else se[i]
                      for i in at]
                want_p.append(statistics.fmean(ms))
                own = math.sqrt(sum(s * s for s in ss) / len(at) / len(at))
                spread = statistics.stdev(ms) / math.sqrt(len(at)) if len(at) > 1 else 0.0
                want_se.append(max(own, spread))
            else:
                want_p.append(q)
                want_se.append(0.0)
        if any(b <= a for a, b in zip(want_p, want_p[1:])):
            want_p = list(lv.p_pa)
            n_fallback += 1
        np.testing.assert_allclose(got_p, want_p, rtol=1e-12)
        np.testing.assert_allclose(got_se, want_se, rtol=1e-12, atol=1e-12)
    assert 10 < n_fallback < 290
