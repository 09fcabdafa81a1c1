"""The stroke table's small helpers, with their shortcuts: the first / last finite position of
a stroke (NaN where the sensor dropped out at its ends) and the first sample meeting a test."""
from __future__ import annotations

import math

import numpy as np

from pipeline.analysis import strokes


def test_first_and_last_finite_skip_dropouts_at_the_ends():
    a = np.array([np.nan, np.inf, 0.25, 0.5, 0.75, np.nan])
    assert strokes._first_finite(a) == 0.25 and strokes._last_finite(a) == 0.75
    b = np.array([0.1, np.nan, 0.3])
    assert strokes._first_finite(b) == 0.1 and strokes._last_finite(b) == 0.3
    for empty in (np.array([]), np.array([np.nan, np.nan])):
        assert math.isnan(strokes._first_finite(empty))
        assert math.isnan(strokes._last_finite(empty))


def test_first_true_is_the_first_index_or_none():
    assert strokes._first_true(np.array([False, False, True, True])) == 2
    assert strokes._first_true(np.array([True])) == 0
    assert strokes._first_true(np.array([False, False])) is None
    assert strokes._first_true(np.array([], dtype=bool)) is None
