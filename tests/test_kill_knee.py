"""pipeline/analysis/knee.py's small rules (issue 28 item 5: survivors of the seed-2 mutation
draw, docs/mutation.md)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import pandas as pd

from pipeline.analysis import knee
from pipeline.analysis import knee_params as kp
from pipeline.analysis import knee_threshold as kt
from pipeline.analysis.knee_params import KneeParams
from pipeline.params import build
from pipeline.schema import P_ATM_DEFAULT_PA


def test_the_primary_rise_fraction_is_always_among_the_slowdowns():
    """docs: rise_fraction (the primary one) is always added to the slowdowns (seed-2 survivor
    knee.py:324, the `not` dropped: a missing primary was not added)."""
    p = dataclasses.replace(KneeParams(), rise_fraction=0.07, slowdowns=(0.02, 0.10))
    assert knee._slowdowns(p) == (0.02, 0.07, 0.10)
    assert knee._primary_index(p) == 1
    q = dataclasses.replace(KneeParams(), rise_fraction=0.05, slowdowns=(0.05, 0.02))
    assert knee._slowdowns(q) == (0.02, 0.05)


def _sim_steps(tau_by_bar: dict, p_s: float = 5e5):
    """A deterministic (source sim) steps table, one run per level (as tests/test_knee.py)."""
    return pd.DataFrame([{"source": "sim", "rig_id": "sim", "p_s_gauge_pa": p_s,
                          "p_r0_gauge_pa": b * 1e5, "p_atm_pa": P_ATM_DEFAULT_PA, "tau_c_s": tau,
                          "se_tau_c_s": 0.0, "status": "ok", "knee_role": "measured"}
                         for b, tau in tau_by_bar.items()])


FAST = build(KneeParams, {"null_draws": 199}, "fit.knee")
RISING = {0.0: 0.60, 0.5: 0.60, 1.0: 0.62, 1.5: 0.62, 2.0: 0.63, 2.5: 0.66, 3.0: 0.75,
          3.5: 0.90, 4.0: 1.20}


def test_slowdown_rows_give_the_design_knee_as_a_ratio_of_the_supply():
    """c_re_design = knee_design_gauge_pa / supply (seed-2 survivor knee.py:357, / -> x)."""
    _, slow = knee.knee_tables(_sim_steps(RISING), FAST, 1)
    assert len(slow) and np.isfinite(slow["knee_design_gauge_pa"]).all()
    np.testing.assert_allclose(slow["c_re_design"], slow["knee_design_gauge_pa"] / 5e5,
                               rtol=1e-12)
    assert ((slow["c_re_design"] > 0.3) & (slow["c_re_design"] < 0.9)).all()


def test_deterministic_knee_of_a_flat_curve_is_nan():
    """No knee (a flat curve): NaN, a number the what-if sweeps can test (seed-2 survivor
    knee.py:308 returned None there)."""
    flat = {b: 0.6 for b in RISING}
    lv = kt.levels_of(np.array(list(flat)) * 1e5, np.array(list(flat.values())), np.zeros(9),
                      np.zeros(9, bool))
    v = knee.deterministic_knee(lv, 5e5, FAST)
    assert isinstance(v, float) and math.isnan(v)
    lv = kt.levels_of(np.array(list(RISING)) * 1e5, np.array(list(RISING.values())),
                      np.zeros(9), np.zeros(9, bool))
    assert 2.0e5 < knee.deterministic_knee(lv, 5e5, FAST) < 2.5e5


def test_a_hinge_fit_that_fails_has_no_open_interval():
    """KneeFit's interval_open is False unless an OK fit's interval reaches the grid's end
    (seed-2 survivor knee_methods.py:64, the default False -> True)."""
    from pipeline.analysis import knee_methods as km
    p = 101325.0 + np.arange(3) * 0.5e5                         # 3 levels: too few
    f = km.fit_knee(p, np.array([0.6, 0.6, 0.7]), np.full(3, 1e-3), FAST,
                    np.random.default_rng(0))
    assert not f.ok and f.interval_open is False


def test_the_flat_levels_birge_ratio_scales_their_se():
    """Flat levels 0.60, 0.64, 0.60, 0.64 s with se 0.01: chi2 = 16 over 3 degrees of freedom,
    the se scale sqrt(16 / 3)."""
    v = np.array([0.60, 0.64, 0.60, 0.64, 0.66, 0.75, 0.90, 1.2, 1.5])
    lv = kt.levels_of(np.arange(9) * 0.5e5, v, np.full(9, 0.01), np.zeros(9, bool))
    tk = kt.threshold_knee(lv, 5e5, FAST, np.random.default_rng(0))
    assert tk.se_scale == pytest.approx(math.sqrt(16.0 / 3.0), rel=1e-9)
    # two flat levels (0 and 1 bar of 5; flat up to 1.5 bar) are enough: chi2 8 over 1
    # (seed-2 survivor knee_threshold.py:140, at least 2 -> 3 flat levels)
    lv = kt.levels_of(np.arange(9) * 1e5, v, np.full(9, 0.01), np.zeros(9, bool))
    tk = kt.threshold_knee(lv, 5e5, FAST, np.random.default_rng(0))
    assert tk.se_scale == pytest.approx(math.sqrt(8.0), rel=1e-9)


def test_hermite_crossing_agrees_with_scipy():
    """kneecurve's crossing of one cubic Hermite segment against scipy's CubicHermiteSpline
    (written reading the seed-2 draw; it does not kill kneecurve.py:123, docs/mutation.md)."""
    from scipy.interpolate import CubicHermiteSpline

    from pipeline.analysis import kneecurve as kc
    a, b, ya, yb, da, db = 1.0e5, 1.5e5, 0.62, 0.70, 0.3e-6, 2.5e-6
    for thr in (0.63, 0.66, 0.69):
        want = [r for r in CubicHermiteSpline([a, b], [ya, yb], [da, db]).solve(thr)
                if a <= r <= b][0]
        assert kc._hermite_root(a, b, ya, yb, da, db, thr) == pytest.approx(want, rel=1e-9)


def test_a_knee_between_the_first_and_second_level_is_interpolated():
    """The second level is the first above the threshold: the curve knee lies between the
    first two levels, not at the first."""
    from pipeline.analysis import kneecurve as kc
    p = np.arange(4) * 1e5
    v = np.array([0.60, 0.70, 0.80, 0.90])
    flat = np.array([True, False, False, False])
    k_curve, k_chord, j, thr, flat_lvl = kc._crossings(p, v, np.full(4, 0.01), flat, 0.05)
    assert j == 1 and thr == pytest.approx(0.63)
    assert 0.0 < k_curve < 1e5 and 0.0 < k_chord < 1e5
    assert k_chord == pytest.approx(0.3e5)                      # the chord: 0.03 of 0.10


def test_a_curve_already_above_at_its_first_level_names_that_level():
    """A censored first level (a lower bound, 0.9 s) above the flat levels' threshold: the
    monotone fit exceeds it from the first level on, and the reason names p_r0 = 0 Pa (seed-2
    survivor kneecurve.py:142, the j returned 0 -> 1 named the second level)."""
    from pipeline.analysis import kneecurve as kc
    p = np.arange(5) * 1e5
    v = np.array([0.9, 0.6, 0.6, 0.7, 0.8])
    cen = np.array([True, False, False, False, False])
    flat = np.array([False, True, True, False, False])
    ck = kc.curve_knee(p, v, np.full(5, 0.01), cen, np.zeros(5), flat, 5e5, 0.05,
                       draws=FAST.interval_draws, confidence=FAST.confidence, se_scale=1.0,
                       max_interp_c_re=FAST.max_interp_c_re, rng=None, deterministic=True)
    assert ck.status == kp.STATUS_RISE_FROM_FIRST
    assert ck.reason == "tau_c exceeds 0.63 s already at p_r0 = 0 Pa, inside the flat region"
