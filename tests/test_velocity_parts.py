"""The velocity's one-pass scans split over threads (velocity._scan_steps, _runs_of_slow)
give what one pass over the whole run gives, also where a run or a step crosses a part."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis import velocity as V
from pipeline.analysis import velocity_kernels as K


def _one(v, still, flags, exclude):
    return K.runs_of_slow(v, still, flags, exclude)


@pytest.mark.parametrize("workers", [2, 3])
def test_slow_runs_across_part_bounds_are_joined(workers):
    n = V.SPLIT_MIN * 2 + 7
    rng = np.random.default_rng(3)
    v = rng.choice([0.0, 0.5], n, p=[0.4, 0.6])
    bounds = V._even_bounds(n, workers)
    assert len(bounds) == workers + 1
    for b in bounds[1:-1]:
        v[b - 50:b + 50] = 0.0          # a still run over each bound
    v[bounds[1]] = 0.5                  # ... and a run that ends exactly at the next bound
    v[bounds[1] - 1] = 0.0
    v[-3:] = 0.0                        # a run to the end of the run
    flags = np.zeros(n, np.uint8)
    flags[rng.integers(0, n, 500)] = V.FLAG_NEAR_GAP
    for exclude in (0, int(V.FLAG_NEAR_GAP)):
        a1, b1 = _one(v, 0.1, flags, exclude)
        a2, b2 = V._runs_of_slow(v, 0.1, flags, exclude, workers)
        assert np.array_equal(a1, a2) and np.array_equal(b1, b2)
    v[:] = 0.0                           # one run over every part
    a2, b2 = V._runs_of_slow(v, 0.1, flags, 0, workers)
    assert a2.tolist() == [0] and b2.tolist() == [n]


@pytest.mark.parametrize("workers", [2, 3])
def test_step_scan_in_parts_is_the_one_pass_scan(workers):
    n = V.SPLIT_MIN * 2 + 1
    t = np.arange(n) * 1e-3
    x = np.zeros(n)
    b = V._even_bounds(n, workers)[1]
    one = K.scan_steps(t, x, 1e-3, V.UNIFORM_TOLERANCE)
    assert V._scan_steps(t, x, 1e-3, workers) == one
    t2 = t.copy()
    t2[b:] += 0.5                                 # the long step lies between two parts
    assert V._scan_steps(t2, x, 1e-3, workers) == K.scan_steps(t2, x, 1e-3,
                                                               V.UNIFORM_TOLERANCE)
    assert V._scan_steps(t2, x, 1e-3, workers)[1] is True
    t3 = t.copy()
    t3[b] = t3[b - 1] + 1e-4                      # the smallest step between two parts
    got = V._scan_steps(t3, x, 1e-3, workers)
    assert got == K.scan_steps(t3, x, 1e-3, V.UNIFORM_TOLERANCE) and got[0] < 2e-4
    t4 = t.copy()
    t4[-5] = np.nan                               # a NaN step in the last part only
    assert math.isnan(V._scan_steps(t4, x, 1e-3, workers)[0])
    x5 = x.copy()
    x5[-1] = np.inf
    assert V._scan_steps(t, x5, 1e-3, workers)[2] is False
