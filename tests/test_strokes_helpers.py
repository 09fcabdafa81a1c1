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
