"""Hinge knee of tau_c(p_r0): recovery, profile-interval coverage, the no-knee test, C_re."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis import knee as kn
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build

P_ATM = 101325.0
P_R0_PA = P_ATM + np.arange(9) * 0.5e5          # the paper's design: 0 .. 4 bar gauge
PARAMS = kn.KneeParams()
FAST = build(kn.KneeParams, {"null_draws": 199}, "fit.knee")
TAU0_S, SLOPE_BELOW, SLOPE_ABOVE = 0.20, 0.005 / 1e5, 0.15 / 1e5   # s, s/Pa
SD_S = 0.005


def curve(rng, knee_pa, sd_s=SD_S, p_pa=P_R0_PA):
    """(tau_c_s noisy, se_s, true tau_c_s) of a hinge with known knee."""
    true = kn.hinge(p_pa, knee_pa, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    return true + rng.normal(0.0, sd_s, p_pa.size), np.full(p_pa.size, sd_s), true


def test_hinge_exact():
    y = kn.hinge(np.array([0.0, 1.0, 2.0, 3.0]), 1.0, 5.0, 0.5, 2.0)
    np.testing.assert_array_equal(y, [4.5, 5.0, 7.0, 9.0])


def test_critical_pressure_ratio_eq2():
    assert kn.critical_pressure_ratio(1.4) == pytest.approx(0.528282, abs=1e-6)
    with pytest.raises(AnalysisError, match="must be above 1"):
        kn.critical_pressure_ratio(1.0)


def test_noiseless_knee_exact_to_grid():
    knee = P_ATM + 2.2e5
    y = kn.hinge(P_R0_PA, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    f = kn.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(0))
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
        f = kn.fit_knee(P_R0_PA, y, se, FAST, rng)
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
        statuses.append(kn.fit_knee(P_R0_PA, y, np.full(9, SD_S), FAST, rng).status)
    assert statuses.count(kn.STATUS_NO_KNEE) >= 90     # the test's level is 5 %
    assert statuses.count(kn.STATUS_OK) <= 10
    exact = kn.fit_knee(P_R0_PA, 0.2 + 0.1 * (P_R0_PA - P_ATM) / 1e5 + 1e-4 * (-1.0) ** np.arange(9),
                        np.full(9, SD_S), FAST, np.random.default_rng(1))
    assert exact.status == kn.STATUS_NO_KNEE and math.isnan(exact.knee_pa)
    assert "straight line" in exact.reason


def test_flat_curve_is_no_rise():
    y = TAU0_S + 1e-3 * np.array([1, -1, 0.5, -0.5, 0, 1, -1, 0.5, -0.5])
    f = kn.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(2))
    assert f.status == kn.STATUS_NO_RISE and math.isnan(f.knee_pa)


def test_too_few_points():
    f = kn.fit_knee(P_R0_PA[:4], np.arange(4.0), np.ones(4), FAST, np.random.default_rng(0))
    assert f.status == kn.STATUS_TOO_FEW and "4 distinct" in f.reason
    # repeats do not count as levels
    p = np.repeat(P_R0_PA[:3], 3)
    f = kn.fit_knee(p, np.arange(9.0), np.ones(9), FAST, np.random.default_rng(0))
    assert f.status == kn.STATUS_TOO_FEW


def test_rise_from_first_point():
    # the rise starts at 0.2 bar, before the second level: only the first point is "flat"
    knee = P_ATM + 0.2e5
    y = kn.hinge(P_R0_PA, knee, TAU0_S, 0.0, SLOPE_ABOVE) + 1e-4 * (-1.0) ** np.arange(9)
    f = kn.fit_knee(P_R0_PA, y, np.full(9, 1e-3), FAST, np.random.default_rng(3))
    assert f.status == kn.STATUS_RISE_FROM_FIRST
    assert math.isnan(f.knee_pa) and f.knee_candidate_pa < P_R0_PA[1]


def test_repeated_runs_spread_widens_interval():
    """Three runs per level: more spread between repeats -> a wider interval."""
    knee = P_ATM + 2.2e5
    p = np.repeat(P_R0_PA, 3)
    true = kn.hinge(p, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    z = np.random.default_rng(4).standard_normal(p.size)
    se = np.full(p.size, SD_S)
    narrow = kn.fit_knee(p, true + 0.003 * z, se, FAST, np.random.default_rng(5))
    wide = kn.fit_knee(p, true + 0.012 * z, se, FAST, np.random.default_rng(5))
    assert narrow.ok and wide.ok and narrow.n_points == 27 and narrow.n_levels == 9
    assert (wide.knee_hi_pa - wide.knee_lo_pa) > 2 * (narrow.knee_hi_pa - narrow.knee_lo_pa)
    assert narrow.knee_lo_pa <= knee <= narrow.knee_hi_pa


def test_weights_follow_standard_errors():
    """A wild point with a huge standard error barely moves the knee."""
    knee = P_ATM + 2.2e5
    y = kn.hinge(P_R0_PA, knee, TAU0_S, SLOPE_BELOW, SLOPE_ABOVE)
    y = y + 1e-4 * (-1.0) ** np.arange(9)
    se = np.full(9, 1e-3)
    y_bad = y.copy()
    y_bad[2] += 0.2
    se_bad = se.copy()
    se_bad[2] = 10.0
    f = kn.fit_knee(P_R0_PA, y_bad, se_bad, FAST, np.random.default_rng(6))
    assert f.ok and abs(f.knee_pa - knee) < 0.05e5


def test_c_re_gauge_and_absolute():
    f = kn.KneeFit(kn.STATUS_OK, "", 9, 9, knee_pa=P_ATM + 2.5e5, knee_lo_pa=P_ATM + 2.0e5,
                   knee_hi_pa=P_ATM + 3.0e5)
    c = kn.c_re(f, P_ATM + 5e5, P_ATM)
    assert c.c_re == pytest.approx(0.5)
    assert (c.c_re_lo, c.c_re_hi) == (pytest.approx(0.4), pytest.approx(0.6))
    assert c.c_re_abs == pytest.approx((P_ATM + 2.5e5) / (P_ATM + 5e5))
    assert c.c_r == pytest.approx(0.528282, abs=1e-6)
    assert c.c_r_in_interval          # 0.5 .. 0.67 absolute
    assert c.c_re_abs_minus_c_r == pytest.approx(c.c_re_abs - c.c_r)
    bad = kn.KneeFit(kn.STATUS_NO_KNEE, "straight", 9, 9)
    with pytest.raises(AnalysisError, match="status 'no_knee'"):
        kn.c_re(bad, P_ATM + 5e5, P_ATM)


def test_bad_inputs_raise():
    with pytest.raises(AnalysisError, match="one length"):
        kn.fit_knee(P_R0_PA, np.zeros(8), np.ones(9), FAST, np.random.default_rng(0))
    with pytest.raises(AnalysisError, match="tau_c_s has non-finite"):
        kn.fit_knee(P_R0_PA, np.full(9, np.nan), np.ones(9), FAST, np.random.default_rng(0))
    with pytest.raises(AnalysisError, match="se_tau_c_s must be positive"):
        kn.fit_knee(P_R0_PA, np.zeros(9), np.zeros(9), FAST, np.random.default_rng(0))


@pytest.mark.parametrize("key,value,match", [
    ("min_points", 4, "min_points"), ("confidence", 1.0, "confidence"),
    ("null_draws", 10, "null_draws"), ("grid_step_pa", 0.0, "grid_step_pa"),
])
def test_params_are_validated(key, value, match):
    with pytest.raises(ParamsError, match=match):
        build(kn.KneeParams, {key: value}, "fit.knee")
