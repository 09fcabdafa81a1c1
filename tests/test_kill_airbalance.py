"""pipeline/analysis/airbalance.py against values worked out by hand (issue 28 item 5: the
mutation run's own fast test set for the air-balance check)."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.airbalance import balance_check, cycle_balance, supplied_mass_kg

BORE_M, STROKE_M, R, T = 0.04, 0.2, 287.0, 300.0
AREA_M2 = math.pi * BORE_M ** 2 / 4


def test_supplied_mass_extend_and_retract_by_hand():
    x = np.array([0.02, 0.08, 0.15, 0.18])
    p = np.array([1.5e5, 2.5e5, 3.5e5, 4.5e5])
    # extend: chamber A, V = A x; end at sample 2, start at 1
    ext = supplied_mass_kg(x, p, 1, 2, "extend", BORE_M, STROKE_M, R, T)
    assert ext == pytest.approx((3.5e5 * AREA_M2 * 0.15 - 2.5e5 * AREA_M2 * 0.08) / (R * T),
                                rel=1e-12)
    # retract: chamber B, V = A (stroke - x)
    ret = supplied_mass_kg(x, p, 0, 3, "retract", BORE_M, STROKE_M, R, T)
    assert ret == pytest.approx((4.5e5 * AREA_M2 * 0.02 - 1.5e5 * AREA_M2 * 0.18) / (R * T),
                                rel=1e-12)
    assert ret < 0 < ext


def test_supplied_mass_end_index_clipped_to_the_trace():
    x = np.array([0.0, 0.1, 0.2])
    p = np.array([1e5, 2e5, 3e5])
    clipped = supplied_mass_kg(x, p, 0, 99, "extend", BORE_M, STROKE_M, R, T)
    assert clipped == pytest.approx(3e5 * AREA_M2 * 0.2 / (R * T), rel=1e-12)
    assert clipped == supplied_mass_kg(x, p, 0, 2, "extend", BORE_M, STROKE_M, R, T)


@pytest.mark.parametrize("bore, stroke, i0, i1", [
    (math.nan, STROKE_M, 0, 2), (BORE_M, math.nan, 0, 2), (BORE_M, math.inf, 0, 2),
    (BORE_M, STROKE_M, 2, 2), (BORE_M, STROKE_M, 2, 1)])
def test_supplied_mass_not_estimable(bore, stroke, i0, i1):
    x = np.array([0.0, 0.1, 0.2])
    p = np.array([1e5, 2e5, 3e5])
    assert math.isnan(supplied_mass_kg(x, p, i0, i1, "extend", bore, stroke, R, T))


def _strokes(rows):
    return pd.DataFrame(rows, columns=["stroke", "direction", "i_start", "i_end", "stalled",
                                       "m_captured_kg", "p_r_end_pa"])


def test_cycle_balance_pairs_strokes_and_picks_each_directions_chamber():
    x = np.array([0.0, 0.1, 0.2, 0.1, 0.0])
    p_a = np.array([1e5, 2e5, 4e5, 2e5, 1e5])
    p_b = np.array([3e5, 2e5, 1e5, 2e5, 5e5])
    m_ext = (4e5 * AREA_M2 * 0.2 - 0.0) / (R * T)                  # A: 0 -> 2
    m_ret = (5e5 * AREA_M2 * 0.2 - 1e5 * AREA_M2 * 0.0) / (R * T)  # B: 2 -> 4, V = A (0.2 - x)
    strokes = _strokes([
        [0, "extend", 0, 2, False, 0.5 * m_ext, 1.2e5],
        [1, "retract", 2, 4, False, 0.25 * m_ret, 1.3e5],
        [2, "extend", 0, 2, True, 0.1 * m_ext, 1.4e5],
        [3, "retract", 2, 4, False, "", 1.5e5],
    ])
    cyc = cycle_balance(strokes, x, p_a, p_b, BORE_M, STROKE_M, R, T)
    assert [c.cycle for c in cyc] == [1, 2]
    assert [c.strokes for c in cyc] == [(0, 1), (2, 3)]
    assert cyc[0].supplied_kg == pytest.approx(m_ext + m_ret, rel=1e-12)
    assert cyc[0].captured_kg == pytest.approx(0.5 * m_ext + 0.25 * m_ret, rel=1e-12)
    assert cyc[0].ratio == pytest.approx((0.5 * m_ext + 0.25 * m_ret) / (m_ext + m_ret))
    assert cyc[0].stalled is False and cyc[1].stalled is True
    assert cyc[0].p_r_end_pa == 1.3e5 and cyc[1].p_r_end_pa == 1.5e5   # the cycle's last
    # an empty captured mass counts as none (min_count=1 sum of the numeric ones)
    assert cyc[1].captured_kg == pytest.approx(0.1 * m_ext, rel=1e-12)


def test_cycle_ratio_nan_without_captured_mass_or_positive_supply():
    x = np.array([0.0, 0.1, 0.2])
    p = np.array([1e5, 2e5, 3e5])
    none_captured = cycle_balance(_strokes([[0, "extend", 0, 2, False, "", 1e5]]),
                                  x, p, p, BORE_M, STROKE_M, R, T)
    assert math.isnan(none_captured[0].captured_kg) and math.isnan(none_captured[0].ratio)
    falling = np.array([3e5, 2e5, 0.0])        # p V falls over the stroke: supply <= 0
    no_supply = cycle_balance(_strokes([[0, "extend", 0, 2, False, 1e-4, 1e5]]),
                              x, falling, falling, BORE_M, STROKE_M, R, T)
    assert no_supply[0].supplied_kg <= 0 and math.isnan(no_supply[0].ratio)
    unknown_bore = cycle_balance(_strokes([[0, "extend", 0, 2, False, 1e-4, 1e5]]),
                                 x, p, p, math.nan, STROKE_M, R, T)
    assert math.isnan(unknown_bore[0].ratio)


def _cycle(ratio, stalled=False, captured=1.0):
    from pipeline.analysis.airbalance import CycleBalance
    return CycleBalance(1, (0, 1), captured, captured / ratio if ratio else math.nan, ratio,
                        stalled, 1e5)


def test_balance_check_mean_of_unstalled_finite_cycles_within_tolerance():
    cycles = [_cycle(1.10, captured=2.0), _cycle(1.30, captured=4.0),
              _cycle(5.0, stalled=True, captured=100.0), _cycle(math.nan, captured=50.0)]
    chk = balance_check(cycles, 0.25)
    assert chk["n_cycles"] == 2
    assert chk["ratio"] == pytest.approx(1.2, rel=1e-12)
    assert chk["captured_kg"] == pytest.approx(3.0, rel=1e-12)
    assert chk["passed"] is True and chk["tolerance_rel"] == 0.25
    assert balance_check(cycles, 0.2 + 1e-9)["passed"] is True     # |1.2 - 1| to rounding
    assert balance_check(cycles, 0.2 - 1e-9)["passed"] is False
    assert balance_check([_cycle(0.75)], 0.25)["passed"] is True   # exact in binary
    assert balance_check([_cycle(1.25)], 0.25)["passed"] is True
    assert balance_check([_cycle(0.74)], 0.25)["passed"] is False


def test_balance_check_without_usable_cycles_says_so():
    chk = balance_check([_cycle(1.0, stalled=True), _cycle(math.nan)], 0.1)
    assert chk["n_cycles"] == 0 and chk["passed"] is None and math.isnan(chk["ratio"])
    assert chk["tolerance_rel"] == 0.1 and "captured_kg" not in chk
    assert balance_check([], 0.1)["n_cycles"] == 0


def test_cycle_ratio_nan_when_the_supplied_estimate_is_zero():
    x = np.array([0.1, 0.1, 0.1])                 # no travel, constant pressure: p V unchanged
    p = np.full(3, 2e5)
    cyc = cycle_balance(_strokes([[0, "extend", 0, 2, False, 1e-4, 1e5]]),
                        x, p, p, BORE_M, STROKE_M, R, T)
    assert cyc[0].supplied_kg == 0.0 and math.isnan(cyc[0].ratio)
