"""Survivors of the seed-5 fresh draw (docs/mutation.md, "A fresh draw after the class tests
(seed 5)"), written after its rate was recorded (session 11, helper "mut13")."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.analysis import knee
from pipeline.analysis import knee_methods as km
from pipeline.analysis import knee_params as kp
from pipeline.ingest import checks
from pipeline.params import build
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


def test_the_hinge_takes_lmfits_refinement_only_when_it_succeeded_and_fits_no_worse(monkeypatch):
    """fit_knee refines the grid's best hinge with lmfit and keeps the refinement only if
    lmfit succeeded, its rss is no larger than the grid's and the hinge still rises (seed-4
    survivor knee_methods.py:229 and seed-5 :247, `and` -> `or`: a failed or worse refinement
    taken). lmfit's result is replaced by one with the knee moved, success and rss chosen: a
    failed or a worse one leaves the grid's knee; a successful better one moves it."""
    from types import SimpleNamespace

    import pipeline.analysis.knee_methods as kmod
    real = kp.lmfit_module()
    p = np.repeat(np.linspace(0.0, 4e5, 9), 2)
    se = np.full(p.size, 0.004)
    y = km.hinge(p, 2.6e5, 0.3, 0.0, 0.4 / 1e5) + np.random.default_rng(3).normal(0, 0.004, p.size)
    par = build(kp.KneeParams, {"null_draws": 99}, "fit.knee")

    def with_refinement(success: bool, rss_factor: float, shift: float):
        def minimize(resid, pars, method):
            out = real.minimize(resid, pars, method=method)
            v = dict(out.params.valuesdict())
            v["knee"] += shift
            fake = SimpleNamespace(valuesdict=lambda: v)
            return SimpleNamespace(success=success, params=fake,
                                   residual=out.residual * math.sqrt(rss_factor))
        monkeypatch.setattr(kmod, "lmfit_module",
                            lambda: SimpleNamespace(Parameters=real.Parameters, minimize=minimize))
        return km.fit_knee(p, y, se, par, np.random.default_rng(1))

    grid = with_refinement(False, 4.0, 0.3)            # rejected by any reading of the rule
    assert grid.status == kp.STATUS_OK
    moved = with_refinement(True, 0.25, 0.3)           # taken: the knee moves by 0.3 x 1e5 Pa
    assert moved.knee_pa != pytest.approx(grid.knee_pa, abs=1e3)
    assert with_refinement(True, 4.0, 0.3).knee_pa == grid.knee_pa      # worse rss: not taken
    assert with_refinement(False, 0.25, 0.3).knee_pa == grid.knee_pa    # failed: not taken
