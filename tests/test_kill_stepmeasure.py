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
