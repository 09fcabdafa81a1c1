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


# --- the unjudged survivors of the seed-2 and seed-3 draws (session 10, helper "mut12")

def test_measured_abscissae_in_order_by_under_a_pascal_are_kept_and_equal_ones_are_not():
    """_level_abscissae keeps the measured p_r0 of the levels unless they are out of order:
    means that rise by 0.5 Pa are in order and kept; means that are equal fall back to the
    nominal p_r0 (seed-3 survivor knee.py:145, now :147, `np.diff(p_out) <= 0` -> `<= 1`)."""
    use = pd.DataFrame({"p_r0_gauge_pa": [1e5, 2e5, 3e5],
                        "p_r0_measured_gauge_pa": [1.5e5, 1.5e5 + 0.5, 3e5 + 10.0],
                        "se_p_r0_pa": [2.0, 2.0, 2.0]})
    lv = kt.levels_of(use["p_r0_gauge_pa"], np.ones(3), np.ones(3), np.zeros(3, bool))
    p, se = knee._level_abscissae(use, lv)
    np.testing.assert_array_equal(p, [1.5e5, 1.5e5 + 0.5, 3e5 + 10.0])
    np.testing.assert_array_equal(se, [2.0, 2.0, 2.0])
    tied = use.assign(p_r0_measured_gauge_pa=[1.5e5, 1.5e5, 3e5 + 10.0])
    p2, _ = knee._level_abscissae(tied, lv)
    np.testing.assert_array_equal(p2, [1e5, 2e5, 3e5])


def test_a_curve_of_two_measured_levels_says_its_hinge_had_too_few_points():
    """Two measured levels (a hinge needs min_points): the knee row's hinge_status is
    too_few_points, not empty (seed-3 survivor knee.py:208, now :251, the hinge cross-check
    from 2 -> 3 measured levels, left hinge_status NaN)."""
    row = knee.knee_table(_sim_steps({0.0: 0.6, 0.5: 0.6}), FAST, 1).iloc[0]
    assert row["hinge_status"] == kp.STATUS_TOO_FEW
    row = knee.knee_table(_sim_steps({0.0: 0.6, 0.5: 0.6, 1.0: 0.7}), FAST, 1).iloc[0]
    assert row["hinge_status"] == kp.STATUS_TOO_FEW
    # one level: no hinge cross-check is tried, and the row says so the same way (it was
    # empty, unlike two levels)
    row = knee.knee_table(_sim_steps({0.0: 0.6}), FAST, 1).iloc[0]
    assert row["hinge_status"] == kp.STATUS_TOO_FEW


@pytest.mark.parametrize("seed", range(4))
def test_the_hinge_interval_is_the_profile_f_set_to_within_half_a_grid_cell(seed):
    """The hinge's profile interval {k : (RSS(k) - RSS_min) / (RSS_min / (n - 4)) <= F(1, n - 4;
    0.95), s2 > s1} (module docstring), here on a 5 Pa grid of our own (the linear
    coefficients solved by numpy at each k): fit_knee's cell-centred grid takes each cell
    inside whole, so both ends lie within half a cell (plus our 5 Pa) of that set's ends
    (seed-2 survivor knee_methods.py:241, `hi_k + half` -> `hi_k - half`, put the upper end a
    cell lower)."""
    from scipy import stats

    from pipeline.analysis import knee_methods as km
    p = 101325.0 + np.arange(9) * 0.5e5
    se = np.full(9, 5e-3)
    y = km.hinge(p, p[0] + 2.2e5, 0.2, 0.005e-5, 0.15e-5) + \
        np.random.default_rng(seed).normal(0, 5e-3, 9)
    f = km.fit_knee(p, y, se, FAST, np.random.default_rng(seed))
    assert f.ok and not f.interval_open
    ks = np.arange(p[0] + 2.5, p[-1], 5.0)
    d = p[None, :] - ks[:, None]
    x = np.stack([np.ones_like(d), np.minimum(d, 0), np.maximum(d, 0)], axis=-1) / se[:, None]
    xtx = np.einsum("gni,gnj->gij", x, x)
    beta = np.linalg.solve(xtx, np.einsum("gni,n->gi", x, y / se)[..., None])[..., 0]
    rss = np.sum((np.einsum("gni,gi->gn", x, beta) - y / se) ** 2, axis=1)
    steeper = beta[:, 2] > beta[:, 1]
    rss_min = rss[steeper].min()
    inside = ks[steeper & ((rss - rss_min) / rss_min * 5 <= stats.f.ppf(0.95, 1, 5))]
    half_cell = 0.5 * (p[-1] - p[0]) / math.ceil((p[-1] - p[0]) / FAST.grid_step_pa)
    assert abs(f.knee_lo_pa - inside.min()) <= half_cell + 5.0
    assert abs(f.knee_hi_pa - inside.max()) <= half_cell + 5.0


def test_the_curve_knee_does_not_depend_on_the_unit_of_tau():
    """The same levels in s and scaled by 1e-9 (or 1e9): the monotone curve's crossing is the
    same knee (the test for a vanishing cubic term is relative to the segment's other
    coefficients; seed-2 survivor kneecurve.py:123, `1e-15 * max(...)` -> `1e-15 / max(...)`,
    took the scaled-down segment for a quadratic and moved the knee 9 kPa)."""
    from pipeline.analysis import kneecurve as kc
    p = np.arange(1, 6) * 1e5
    flat = np.array([True, True, False, False, False])
    for v in ([1.0, 1.0, 1.1, 1.5, 2.0], [1.0, 1.0, 1.02, 1.3, 2.0]):
        knees = [kc.curve_knee(p, np.asarray(v) * scale, np.zeros(5), np.zeros(5, bool),
                               np.zeros(5), flat, 5e5, 0.2, draws=10, confidence=0.95,
                               se_scale=1.0, max_interp_c_re=1.0, rng=None,
                               deterministic=True).knee_pa for scale in (1.0, 1e-9, 1e9)]
        assert 3e5 < knees[0] < 4e5
        assert knees[1] == pytest.approx(knees[0], rel=1e-12)
        assert knees[2] == pytest.approx(knees[0], rel=1e-12)


def test_the_interpolation_dither_spans_the_half_width_and_no_more():
    """Levels without uncertainty (se 0, p_se 0): every draw is the curve knee k plus u x
    |k - chord knee|, u uniform on [-1, 1], so the 95 % interval lies inside k +- that half
    width and reaches past 0.9 of it on both sides (seed-3 survivor kneecurve.py:188, the
    dither's range -1.0 or 1.0 -> 1.1, reached past it)."""
    from pipeline.analysis import kneecurve as kc
    p = np.arange(1, 6) * 1e5
    ck = kc.curve_knee(p, np.array([1.0, 1.0, 1.02, 1.3, 2.0]), np.zeros(5), np.zeros(5, bool),
                       np.zeros(5), np.array([True, True, False, False, False]), 5e5, 0.2,
                       draws=400, confidence=0.95, se_scale=1.0, max_interp_c_re=1.0,
                       rng=np.random.default_rng(3))
    w = ck.interp_half_width_pa
    assert w == abs(ck.knee_pa - ck.knee_design_pa) and w > 5e3
    assert -1.0 <= (ck.knee_lo_pa - ck.knee_pa) / w < -0.9
    assert 0.9 < (ck.knee_hi_pa - ck.knee_pa) / w <= 1.0


def test_the_design_knee_interval_is_open_exactly_when_it_reaches_the_top_level():
    """Flat levels that scatter 4 x their se (the Birge scale), a last level just above the
    threshold: in some curves more than a/2 of the draws cross nowhere and count as the top
    level, so the interval's upper end is the top level; interval_open says so exactly then
    (seed-3 survivor knee_threshold.py:152, now :160, `> a / 2` -> `> a * 2`, left intervals
    that end at the top level closed)."""
    p = np.arange(9) * 0.5e5
    seen = set()
    for top in (0.66, 0.67, 0.675, 0.70):
        v = np.array([0.60, 0.62, 0.58, 0.60, 0.60, 0.61, 0.61, 0.62, top])
        lv = kt.Levels(p, v, np.full(9, 0.005), np.zeros(9, bool), np.ones(9, int))
        tk = kt.threshold_knee(lv, 4e5, KneeParams(), np.random.default_rng(1))
        assert tk.status == kp.STATUS_OK and tk.se_scale > 3.9
        assert tk.interval_open == (tk.knee_hi_pa == p[-1]), top
        seen.add(tk.interval_open)
    assert seen == {True, False}
