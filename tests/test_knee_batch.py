"""knee.deterministic_knees (one compiled loop over many level sets of one curve: the what-if
table's calibration draws) against knee.deterministic_knee called once per set: the same bits,
on random curves that reach every branch of the threshold knee and of the curve knee."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.analysis import knee
from pipeline.analysis.knee_params import KneeParams
from pipeline.analysis.knee_threshold import Levels
from pipeline.errors import AnalysisError

PS = 5e5


def _curve(rng) -> tuple[Levels, np.ndarray]:
    """A random curve (levels) and a random set of shifted level values for it (rows)."""
    n = int(rng.integers(3, 16))
    p = np.unique(np.round(rng.uniform(0.0, PS, n), -3))
    if rng.random() < 0.5:
        p = np.arange(0.0, PS, 0.5e5)[: max(3, p.size)]       # the sweeps' regular design
    n = p.size
    knee_at = rng.uniform(0.0, PS)
    v = 0.6 + np.where(p > knee_at, (p - knee_at) / 1e5 * rng.uniform(0.0, 0.8), 0.0)
    v += rng.normal(0.0, rng.choice([0.0, 0.002, 0.02]), n)
    kind = rng.integers(0, 3)
    se = (np.zeros(n) if kind == 0 else np.abs(rng.normal(0.005, 0.01, n)) if kind == 1
          else np.where(rng.random(n) < 0.3, np.nan, 0.01))
    cen = rng.random(n) < rng.choice([0.0, 0.15])
    lv = Levels(p, v, se, cen, np.ones(n, int))
    rows = v[None, :] + rng.normal(0.0, rng.choice([0.001, 0.02, 0.1]), (int(rng.integers(1, 40)), n))
    if rng.random() < 0.2:
        rows[rng.random(rows.shape) < 0.05] = np.nan
    return lv, rows


def _one_by_one(lv: Levels, rows: np.ndarray, params: KneeParams) -> np.ndarray:
    return np.array([knee.deterministic_knee(Levels(lv.p_pa, r, lv.se_s, lv.censored, lv.n),
                                             PS, params) for r in rows])


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("seed", range(4))
def test_the_batch_gives_the_per_call_knees_to_the_bit(seed):
    rng = np.random.default_rng([20261222, seed])
    params = dataclasses.replace(KneeParams(), rise_fraction=float(rng.choice([0.05, 0.06, 0.2])),
                                 confidence=float(rng.choice([0.9, 0.95])))
    found, nan = 0, 0
    for _ in range(150):
        lv, rows = _curve(rng)
        want = _one_by_one(lv, rows, params)
        got = knee.deterministic_knees(lv, rows, PS, params)
        assert got.shape == want.shape
        assert np.array_equal(_bits(got), _bits(want)), (lv, rows, got, want)
        found += int(np.isfinite(want).sum())
        nan += int(np.isnan(want).sum())
    assert found > 500 and nan > 500        # both outcomes well covered


def test_the_batch_takes_the_too_few_levels_and_no_flat_region_answers():
    params = KneeParams()
    p = np.array([0.0, 1e5, 2e5, 3e5])         # 4 levels < min_points 5
    lv = Levels(p, np.array([0.6, 0.6, 0.7, 1.0]), np.zeros(4), np.zeros(4, bool), np.ones(4))
    assert np.isnan(knee.deterministic_knees(lv, lv.value_s[None, :], PS, params)).all()
    p = np.array([1e5, 2e5, 3e5, 4e5, 4.5e5])  # one level in the flat region (<= 1.5e5)
    lv = Levels(p, np.array([0.6, 0.6, 0.7, 1.0, 1.2]), np.zeros(5), np.zeros(5, bool), np.ones(5))
    assert math.isnan(knee.deterministic_knee(lv, PS, params))
    assert np.isnan(knee.deterministic_knees(lv, lv.value_s[None, :], PS, params)).all()
    assert knee.deterministic_knees(lv, np.empty((0, 5)), PS, params).shape == (0,)


def test_the_batch_refuses_values_of_another_shape():
    lv = Levels(np.arange(6.0) * 1e5, np.full(6, 0.6), np.zeros(6), np.zeros(6, bool), np.ones(6))
    with pytest.raises(AnalysisError, match="draws x levels"):
        knee.deterministic_knees(lv, np.zeros((3, 5)), PS, KneeParams())


def test_load_knee_kernels_loads_the_signatures_the_knee_calls():
    """knee.load_knee_kernels (validate, before it forks its pool) loads the compiled code of
    exactly the signatures a knee table and the what-if draws call: computing them afterwards
    adds no overload (a fresh process)."""
    import subprocess
    import sys

    code = """
import numpy as np
from pipeline.analysis import knee, kneecurve_kernels as kk
from pipeline.analysis.knee_params import KneeParams
from pipeline.analysis.knee_threshold import Levels
names = ("crossings", "draw_knees", "deterministic_knees")
assert all(not getattr(kk, n).overloads for n in names)
knee.load_knee_kernels()
before = {n: len(getattr(kk, n).overloads) for n in names}
assert all(before.values()), before
p = np.arange(8.0) * 0.5e5
v = 0.6 + np.where(p > 2e5, (p - 2e5) / 1e5 * 0.3, 0.0)
lv = Levels(p, v, np.full(8, 0.004), np.zeros(8, bool), np.ones(8, int))
knee.deterministic_knees(lv, v[None, :] + np.zeros((3, 8)), 4e5, KneeParams())
knee.deterministic_knee(lv, 4e5, KneeParams())
from pipeline.analysis.kneecurve import curve_knee
curve_knee(p, v, lv.se_s, lv.censored, np.full(8, 30.0), p <= 1.2e5, 4e5, 0.05, draws=100,
           confidence=0.95, se_scale=1.0, max_interp_c_re=0.01, rng=np.random.default_rng(1))
after = {n: len(getattr(kk, n).overloads) for n in names}
assert after == before, (before, after)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
