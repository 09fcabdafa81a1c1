"""The cross-check knees (knee_methods.py): the hinge fit's recovery, profile-interval coverage,
the no-knee test and its Wald error; Kneedle."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis import knee_methods as km
from pipeline.analysis import knee_params as kp
from pipeline.errors import AnalysisError
from pipeline.params import build

P_ATM = 101325.0
P_R0_PA = P_ATM + np.arange(9) * 0.5e5          # the paper's design: 0 .. 4 bar gauge
FAST = build(kp.KneeParams, {"null_draws": 199}, "fit.knee")
TAU0_S, SLOPE_BELOW, SLOPE_ABOVE = 0.20, 0.005 / 1e5, 0.15 / 1e5   # s, s/Pa
SD_S = 0.005


def curve(rng, knee_pa, sd_s=SD_S, p_pa=P_R0_PA):
    """(tau_c_s noisy, se_s, true tau_c_s) of a hinge with known knee."""
    true = km.hinge(p_pa, knee_pa, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    return true + rng.normal(0.0, sd_s, p_pa.size), np.full(p_pa.size, sd_s), true


def test_hinge_exact():
    y = km.hinge(np.array([0.0, 1.0, 2.0, 3.0]), 1.0, 5.0, 0.5, 2.0)
    np.testing.assert_array_equal(y, [4.5, 5.0, 7.0, 9.0])


def test_noiseless_knee_exact_to_grid():
    knee = P_ATM + 2.2e5
    y = km.hinge(P_R0_PA, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    f = km.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(0))
    # noiseless: both segments hold >= 2 points, so they pin the knee exactly
    assert f.ok, f.reason
    assert f.knee_pa == pytest.approx(knee, abs=50.0)
    assert f.slope_above_s_pa == pytest.approx(SLOPE_ABOVE, rel=1e-4)
    assert f.knee_lo_pa <= knee <= f.knee_hi_pa
    assert f.knee_hi_pa - f.knee_lo_pa < 2000.0


@pytest.mark.parametrize("knee_gauge_pa", [2.2e5, 3.3e5])   # mid-range; near the end
def test_knee_recovery_and_coverage(knee_gauge_pa):
    """9 points, known knee: within 0.25 bar in every trial; interval covers >= 93 % of 200."""
    knee = P_ATM + knee_gauge_pa
    rng = np.random.default_rng(int(knee_gauge_pa))
    n, covered, worst = 200, 0, 0.0
    for _ in range(n):
        y, se, _ = curve(rng, knee)
        f = km.fit_knee(P_R0_PA, y, se, FAST, rng)
        assert f.ok, f.reason
        worst = max(worst, abs(f.knee_pa - knee))
        covered += f.knee_lo_pa <= knee <= f.knee_hi_pa
    assert worst < 0.25e5
    assert covered / n >= 0.93


def test_straight_line_is_no_knee():
    rng = np.random.default_rng(11)
    statuses = []
    for _ in range(100):
        y = 0.2 + 0.1 * (P_R0_PA - P_ATM) / 1e5 + rng.normal(0, SD_S, 9)
        statuses.append(km.fit_knee(P_R0_PA, y, np.full(9, SD_S), FAST, rng).status)
    assert statuses.count(kp.STATUS_NO_KNEE) >= 90     # the test's level is 5 %
    assert statuses.count(kp.STATUS_OK) <= 10
    exact = km.fit_knee(P_R0_PA, 0.2 + 0.1 * (P_R0_PA - P_ATM) / 1e5 + 1e-4 * (-1.0) ** np.arange(9),
                        np.full(9, SD_S), FAST, np.random.default_rng(1))
    assert exact.status == kp.STATUS_NO_KNEE and math.isnan(exact.knee_pa)
    assert "straight line" in exact.reason


def test_flat_curve_is_no_rise():
    y = TAU0_S + 1e-3 * np.array([1, -1, 0.5, -0.5, 0, 1, -1, 0.5, -0.5])
    f = km.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(2))
    assert f.status == kp.STATUS_NO_RISE and math.isnan(f.knee_pa)


def test_too_few_points():
    f = km.fit_knee(P_R0_PA[:4], np.arange(4.0), np.ones(4), FAST, np.random.default_rng(0))
    assert f.status == kp.STATUS_TOO_FEW and "4 distinct" in f.reason
    # repeats do not count as levels
    p = np.repeat(P_R0_PA[:3], 3)
    f = km.fit_knee(p, np.arange(9.0), np.ones(9), FAST, np.random.default_rng(0))
    assert f.status == kp.STATUS_TOO_FEW


def test_rise_from_first_point():
    # the rise starts at 0.2 bar, before the second level: only the first point is "flat"
    knee = P_ATM + 0.2e5
    y = km.hinge(P_R0_PA, knee, TAU0_S, 0.0, SLOPE_ABOVE) + 1e-4 * (-1.0) ** np.arange(9)
    f = km.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(3))
    assert f.status == kp.STATUS_RISE_FROM_FIRST
    assert math.isnan(f.knee_pa) and f.knee_candidate_pa < P_R0_PA[1]


def test_repeated_runs_spread_widens_interval():
    """Three runs per level: more spread between repeats -> a wider interval."""
    knee = P_ATM + 2.2e5
    p = np.repeat(P_R0_PA, 3)
    true = km.hinge(p, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    z = np.random.default_rng(4).standard_normal(p.size)
    se = np.full(p.size, SD_S)
    narrow = km.fit_knee(p, true + 0.003 * z, se, FAST, np.random.default_rng(5))
    wide = km.fit_knee(p, true + 0.012 * z, se, FAST, np.random.default_rng(5))
    assert narrow.ok and wide.ok and narrow.n_points == 27 and narrow.n_levels == 9
    assert (wide.knee_hi_pa - wide.knee_lo_pa) > 2 * (narrow.knee_hi_pa - narrow.knee_lo_pa)
    assert narrow.knee_lo_pa <= knee <= narrow.knee_hi_pa


def test_weights_follow_standard_errors():
    """A wild point with a huge standard error barely moves the knee."""
    knee = P_ATM + 2.2e5
    y = km.hinge(P_R0_PA, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    y = y + 1e-4 * (-1.0) ** np.arange(9)
    se = np.full(9, 1e-3)
    y_bad = y.copy()
    y_bad[2] += 0.2
    se_bad = se.copy()
    se_bad[2] = 10.0
    f = km.fit_knee(P_R0_PA, y_bad, se_bad, FAST, np.random.default_rng(6))
    assert f.ok and abs(f.knee_pa - knee) < 0.05e5


def test_bad_inputs_raise():
    with pytest.raises(AnalysisError, match="one length"):
        km.fit_knee(P_R0_PA, np.zeros(8), np.ones(9), FAST, np.random.default_rng(0))
    with pytest.raises(AnalysisError, match="tau_c_s has non-finite"):
        km.fit_knee(P_R0_PA, np.full(9, np.nan), np.ones(9), FAST, np.random.default_rng(0))
    with pytest.raises(AnalysisError, match="se_tau_c_s must be positive"):
        km.fit_knee(P_R0_PA, np.zeros(9), np.zeros(9), FAST, np.random.default_rng(0))


def test_kneedle_cross_check():
    p = np.arange(9) * 0.5e5
    y = km.hinge(p, 2.0e5, 0.2, 0.0, 1e-6)
    assert km.kneedle(p, y) == 2.0e5                    # exact on a noiseless hinge
    assert km.kneedle(p[:6], y[:6]) == 2.0e5
    assert math.isnan(km.kneedle(p, -y))                # falling: no knee
    assert math.isnan(km.kneedle(p[:2], y[:2]))


def test_wald_se_is_the_analytic_one_in_fixed_order_not_lmfits():
    """knee_se_wald_pa = sqrt(rss / (n - 4) (J'J)^-1[knee, knee]) at the reported hinge, J the
    analytic Jacobian (issue 23: computed by fsum / a plain-float Cholesky, the same bits on
    every BLAS kernel; lmfit's MINPACK covariance differs from it by ~1e-6 and in its last
    bits by kernel)."""
    y, se, _ = curve(np.random.default_rng(21), P_ATM + 2.2e5)
    f = km.fit_knee(P_R0_PA, y, se, FAST, np.random.default_rng(21))
    assert f.ok, f.reason
    d = P_R0_PA - f.knee_candidate_pa
    s1, s2 = f.slope_below_s_pa, f.slope_above_s_pa
    r = km.hinge(P_R0_PA, f.knee_candidate_pa, f.tau_at_knee_s, s1, s2) - y
    jac = np.stack([-np.where(d < 0, s1, np.where(d > 0, s2, 0.0)), np.ones(9),
                    np.minimum(d, 0), np.maximum(d, 0)], axis=1)
    want = math.sqrt(float(np.sum(r * r)) / (9 - 4) * np.linalg.inv(jac.T @ jac)[0, 0])
    assert f.knee_se_wald_pa == pytest.approx(want, rel=1e-9)


def test_no_rise_reports_the_weighted_line_slopes_t_statistic():
    """No knee and no significant rise: the reason gives the straight line's slope t: weighted
    least squares (weights 1 / se^2), t = slope / sqrt(s^2 (X'WX)^-1[1, 1]), s^2 the weighted
    residual variance on n - 2; with equal weights scipy's linregress t."""
    import re

    from scipy import stats

    y = TAU0_S + 1e-3 * np.array([1, -1, 0.5, -0.5, 0, 1, -1, 0.5, 0.2])

    def reported_t(se):
        f = km.fit_knee(P_R0_PA, y, se, FAST, np.random.default_rng(2))
        assert f.status == kp.STATUS_NO_RISE, f.reason
        return float(re.search(r"line slope t = ([-0-9.e+]+)", f.reason).group(1))

    lr = stats.linregress(P_R0_PA, y)
    assert reported_t(np.full(9, 1e-3)) == pytest.approx(lr.slope / lr.stderr, rel=5e-3)
    se = 1e-3 * np.array([1, 3, 1, 2, 1, 0.5, 1, 2, 1])
    w = 1 / se ** 2
    X = np.stack([np.ones(9), (P_R0_PA - P_ATM) / 1e5], axis=1)
    xtwx = X.T @ (X * w[:, None])
    beta = np.linalg.solve(xtwx, X.T @ (w * y))
    s2 = float(np.sum(w * (y - X @ beta) ** 2)) / (9 - 2)
    t_w = beta[1] / math.sqrt(s2 * np.linalg.inv(xtwx)[1, 1])
    assert abs(t_w - lr.slope / lr.stderr) > 0.05 * abs(t_w)      # the weights matter here
    assert reported_t(se) == pytest.approx(t_w, rel=5e-3)


def test_five_points_are_enough():
    """min_points 5 and four parameters: five distinct levels leave one degree of freedom."""
    p = P_R0_PA[::2]
    y = km.hinge(p, P_ATM + 2.2e5, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE) + 1e-4 * (-1.0) ** np.arange(5)
    f = km.fit_knee(p, y, np.full(5, 1e-3), FAST, np.random.default_rng(0))
    assert f.status != kp.STATUS_TOO_FEW and f.n_points == 5


def test_a_clear_knee_has_the_smallest_monte_carlo_p_value():
    """p = (1 + #{null sup-F >= observed}) / (draws + 1): no null draw reaches a noiseless
    knee's sup-F, so p is 1 / (draws + 1) exactly."""
    y = km.hinge(P_R0_PA, P_ATM + 2.2e5, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    f = km.fit_knee(P_R0_PA, y + 1e-5 * (-1.0) ** np.arange(9), np.full(9, 1e-3), FAST,
                    np.random.default_rng(0))
    assert f.ok and f.p_value == 1.0 / (FAST.null_draws + 1)


def test_refined_knee_minimises_the_weighted_rss():
    """Unequal standard errors: the knee is the minimiser of sum(((hinge - y) / se)^2) over the
    continuous knee (here found independently on a 10 Pa grid, the linear coefficients solved
    at each knee), not a point of the profile's 1 kPa grid or of another weighting."""
    rng = np.random.default_rng(8)
    se = rng.uniform(0.5e-3, 4e-3, 9)
    y = km.hinge(P_R0_PA, P_ATM + 2.23e5, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE) + rng.normal(0, se)
    f = km.fit_knee(P_R0_PA, y, se, FAST, np.random.default_rng(8))
    assert f.ok, f.reason
    w = 1.0 / se
    ks = np.arange(P_R0_PA[1], P_R0_PA[-2], 10.0)
    rss = []
    for k in ks:
        d = P_R0_PA - k
        X = np.stack([np.ones(9), np.minimum(d, 0), np.maximum(d, 0)], axis=1) * w[:, None]
        beta, *_ = np.linalg.lstsq(X, y * w, rcond=None)
        rss.append(float(np.sum((X @ beta - y * w) ** 2)))
    k_star = ks[int(np.argmin(rss))]
    assert abs(f.knee_pa - k_star) <= 20.0
