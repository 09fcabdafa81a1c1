"""The stroke table's small helpers, with their shortcuts: the first finite position of a
stroke's first samples (NaN where the sensor dropped out). The per-stroke values are the
compiled pass's (tests/test_strokes_compiled.py)."""
from __future__ import annotations

import math

import numpy as np

from pipeline.analysis import strokes


def test_first_finite_skips_dropouts_at_the_start():
    a = np.array([np.nan, np.inf, 0.25, 0.5, 0.75, np.nan])
    assert strokes._first_finite(a) == 0.25
    b = np.array([0.1, np.nan, 0.3])
    assert strokes._first_finite(b) == 0.1
    for empty in (np.array([]), np.array([np.nan, np.nan])):
        assert math.isnan(strokes._first_finite(empty))


def test_rest_offset_takes_the_extremes_of_the_finite_positions():
    """The one-pass fmin/fmax (NaN skipped) and the filtered copy where an infinity or no
    finite value is there: the same extremes as min/max of the finite values."""
    params = strokes.StrokeParams()
    rng = np.random.default_rng(8)
    base = rng.uniform(-0.002, 0.3, 500)
    cases = [base, np.where(rng.random(500) < 0.1, np.nan, base),
             np.concatenate([base, [np.inf]]), np.concatenate([[-np.inf, np.nan], base]),
             np.concatenate([[np.inf, -np.inf], base])]
    for x in cases:
        f = x[np.isfinite(x)]
        lo, span, _ = strokes.rest_offset(x, 0.3, params)
        assert lo == f.min() and span == f.max() - f.min()
    for x in (np.array([]), np.array([np.nan, np.nan]), np.array([np.inf, np.nan])):
        lo, span, note = strokes.rest_offset(x, 0.3, params)
        assert math.isnan(lo) and math.isnan(span) and note == "no finite position"
