"""Survivors of the seed-5 fresh draw (docs/mutation.md, "A fresh draw after the class tests
(seed 5)"), written after its rate was recorded (session 11, helper "mut13")."""
from __future__ import annotations

import math

import numpy as np

from pipeline.analysis import knee
from pipeline.ingest import checks
from test_kill_seed4 import _group


def test_the_figures_knee_curve_of_a_group_without_measured_runs_is_nan_on_the_grid():
    """Every run excluded: knee_curve gives NaN at every grid point, in the grid's shape
    (seed-5 survivor knee.py:331, the early return made None)."""
    g = _group({0.0: 0.6, 1e5: 0.7})
    g["knee_role"] = "excluded"
    out = knee.knee_curve(g, np.array([[0.0, 0.5e5], [1e5, 2e5]]))
    assert isinstance(out, np.ndarray) and out.shape == (2, 2) and np.all(np.isnan(out))


def test_a_column_shorter_than_the_median_sample_count_is_used_whole():
    """_subsample keeps every value of a column of at most _MEDIAN_SAMPLES values and every
    k-th of a longer one, k = size // _MEDIAN_SAMPLES (seed-5 survivor checks.py:295, the
    smallest step 1 -> 2, took every second value of a short column)."""
    n = checks._MEDIAN_SAMPLES
    for size in (1, 2, 7, n - 1, n):
        col = np.arange(size, dtype=float)
        np.testing.assert_array_equal(checks._subsample(col), col)
    col = np.arange(3 * n + 5, dtype=float)
    np.testing.assert_array_equal(checks._subsample(col), col[::3])
    assert math.isclose(float(np.median(checks._subsample(np.arange(9.0)))), 4.0)


def test_one_line_right_after_the_end_marker_is_noted():
    """The one non-blank line just after the end marker is counted (seed-5 survivor
    dialects.py:131, `lines[stop + 1:]` -> `stop + 2` in the test for any, skipped it)."""
    from test_kill_dialects import CSV, PROFILE, _read
    prof = PROFILE.replace('decimal: "."', 'decimal: ".", end_marker: EOF')
    run = _read(CSV + "EOF\nx\n", prof)
    assert "1 line(s) after the end marker 'EOF' (line 4) ignored" in run.notes
    assert not any("after the end marker" in n for n in _read(CSV + "EOF\n\n", prof).notes)


def test_censored_phi_needs_eight_samples_and_takes_eight():
    """censored_phi of an unclipped segment (its largest and smallest values once each): NaN
    below 8 samples, a correlation from 8 on (seed-5 survivor stepmeasure.py:316, 8 -> 9)."""
    from pipeline.analysis.stepmeasure import censored_phi
    r = np.array([0.3, -0.1, 0.5, 0.2, -0.4, 0.1, 0.6, -0.2, 0.25])
    assert math.isnan(censored_phi(r[:7]))
    for n in (8, 9):
        phi = censored_phi(r[:n])
        assert math.isfinite(phi) and -1.0 < phi < 1.0
