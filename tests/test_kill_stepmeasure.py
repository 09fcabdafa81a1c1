"""pipeline/analysis/stepmeasure.py's noise helpers on hand-made residuals (issue 28 item 5:
kills what tests/test_stepfit.py let survive; stepmeasure's internals are not changed here)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis.stepmeasure import ar1_phi, noise_sd_second_diff


def test_noise_from_second_differences_by_hand():
    # d2 = [-2, 3, -4]: median -2, absolute deviations [0, 5, 2], their median 2
    assert noise_sd_second_diff(np.array([0.0, 1.0, 0.0, 2.0, 0.0])) == pytest.approx(
        1.4826 * 2 / math.sqrt(6.0))
    assert noise_sd_second_diff(np.array([0.0, 1.0, 0.0, 2.0])) == 0.0     # 2 differences
    rng = np.random.default_rng(0)
    x = 0.5 * np.arange(20000) * 1e-3 + rng.normal(0, 0.01, 20000)        # a ramp + noise
    assert noise_sd_second_diff(x) == pytest.approx(0.01, rel=0.05)


def _ar1(n, phi, rng):
    e = rng.normal(size=n)
    x = np.empty(n)
    x[0] = e[0] / math.sqrt(1 - phi ** 2)
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def test_ar1_phi_pooling_a_segment_with_itself_changes_nothing():
    seg = _ar1(200, 0.6, np.random.default_rng(1))
    one = ar1_phi(seg)
    assert 0.4 < one < 0.8
    assert ar1_phi(seg, seg) == pytest.approx(one, abs=1e-9)


def test_ar1_phi_long_segments_use_their_last_samples():
    rng = np.random.default_rng(2)
    seg = _ar1(1000, 0.6, rng)
    assert ar1_phi(seg) == pytest.approx(ar1_phi(seg[-400:]), abs=1e-9)
    design = np.column_stack([np.ones(1000), np.arange(1000.0)])
    fit = seg - design @ np.linalg.lstsq(design, seg, rcond=None)[0]
    tail = design[-400:]
    assert ar1_phi((fit, design)) == pytest.approx(ar1_phi((fit[-400:], tail)), abs=1e-9)


def test_ar1_phi_short_segments_of_three_samples_count():
    """Centred 3-sample segments always have a lag-1 sum <= 0; [1, 0, -1] has 0, which is
    above what centring alone gives (negative): the estimate is positive. Fewer than 3
    samples in a segment carry no lag information and are dropped."""
    segs = [np.array([1.0, 0.0, -1.0])] * 10
    assert ar1_phi(*segs) > 0.1
    assert ar1_phi(*[np.array([1.0, -1.0])] * 20) == 0.0        # all dropped: no estimate


def test_ar1_phi_leaves_out_a_clipped_segment_when_enough_clean_samples_remain():
    rng = np.random.default_rng(3)
    clean = _ar1(100, 0.3, rng)
    clipped = np.r_[np.zeros(60), 0.001 + np.cumsum(np.abs(rng.normal(size=40)))]  # at 0 at rest
    assert ar1_phi(clean, clipped) == pytest.approx(ar1_phi(clean), abs=1e-12)
    assert abs(ar1_phi(clean, clipped[60:]) - ar1_phi(clean)) > 1e-3     # unclipped: it counts


def test_misfit_floor_is_1e_4_of_the_level_on_a_noise_free_record():
    """docs/fits.md: the misfit test's noise is floored at 1e-4 of the level (a noise-free
    record has no noise from the second differences). A noise-free ramp with a kink at the
    crossing: the first window's residual sd is 6 x 1.05e-4 of the level (above MISFIT_RATIO x
    the floor: the window is halved); with a kink of 0.9 of that it stays whole (seed-1
    survivor stepmeasure.py:70, the floor x 1.1)."""
    from pipeline.analysis.stepmeasure import MISFIT_RATIO, _local_crossing, envelope, local_crossing
    t = np.arange(0.0, 1.0, 1e-3)
    level = 0.05
    for kink, halved in ((2.2e-3, True), (1.9e-3, False)):
        x = 0.1 * t + kink * np.maximum(t - 0.5, 0.0)
        assert noise_sd_second_diff(x) < 1e-15                          # noise-free
        whole = _local_crossing(t, x, level, 0.01, 1, 20, envelope(x))
        ratio = whole.resid_sd_m / (MISFIT_RATIO * level)
        assert (1.0e-4 < ratio < 1.1e-4) if halved else (0.9e-4 < ratio < 1.0e-4)
        c = local_crossing(t, x, level, 0.01, 1, 20)
        assert (c.n < whole.n) is halved


def test_root_near_zero_takes_the_rising_crossing_nearest_zero():
    """Two rising crossings in the window (a cubic with roots -0.6, -0.2, 0.1, slopes below
    1): the one nearest 0 is 0.1, not the first one a bisection of the bracket would find
    (seed-1 survivor stepmeasure.py:156, Newton given up at slopes <= 1)."""
    from pipeline.analysis.stepmeasure import _root_near_zero
    coef = 0.5 * np.poly([-0.6, -0.2, 0.1])
    assert _root_near_zero(coef, 0.0, -1.0, 0.3) == pytest.approx(0.1, abs=1e-12)
    # a level: the same cubic raised by 0.01 crosses 0.01 where the original crosses 0
    coef_up = coef.copy()
    coef_up[-1] += 0.01
    assert _root_near_zero(coef_up, 0.01, -1.0, 0.3) == pytest.approx(0.1, abs=1e-12)


# --- the seed-2 draw's survivors (docs/mutation.md)


def test_median_draws_of_no_values_are_nan():
    from pipeline.analysis.stepmeasure import median_draws
    out = median_draws(np.array([]), 4, np.random.default_rng(0))
    assert out.shape == (4,) and np.isnan(out).all()
    v = np.arange(9.0)
    assert set(median_draws(v, 50, np.random.default_rng(1))) <= set(v)


def test_censored_phi_is_nan_not_none_where_it_has_no_estimate():
    """No estimate: clipped at both ends, too short, or a segment holding NaN (its variance is
    NaN: the `den > 0` guard; seed-2 survivor stepmeasure.py:324 returned None there)."""
    from pipeline.analysis.stepmeasure import censored_phi
    seg = np.r_[np.zeros(30), np.linspace(0.1, 1.0, 30)]
    assert math.isfinite(censored_phi(seg))
    with_nan = seg.copy()
    with_nan[40] = np.nan
    for r in (with_nan, np.r_[np.zeros(20), np.ones(20)], seg[:5]):
        v = censored_phi(r)
        assert isinstance(v, float) and math.isnan(v)
