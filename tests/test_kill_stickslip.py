"""pipeline/analysis/stickslip.py on hand-made traces and parameter edges (issue 28 item 5:
kills what tests/test_stickslip.py let survive)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.stickslip import (StickSlipParams, rig_threshold, schmitt_slow,
                                         stick_slip_events, stroke_events)
from pipeline.errors import ParamsError

P = StickSlipParams()


@pytest.mark.parametrize("name", ["threshold_m_s", "min_duration_s", "reference_speed_m_s",
                                  "noise_factor"])
def test_positive_parameters(name):
    dataclasses.replace(P, **{name: 0.5}).check()
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ParamsError, match=rf"kinematics.stick_slip.{name} = .* must be a "
                                              "positive number"):
            dataclasses.replace(P, **{name: bad}).check()


def test_hysteresis_zero_allowed_negative_not():
    dataclasses.replace(P, hysteresis_m_s=0.0).check()
    for bad in (-0.01, math.nan):
        with pytest.raises(ParamsError, match="hysteresis_m_s = .* must be >= 0"):
            dataclasses.replace(P, hysteresis_m_s=bad).check()


def test_min_duration_against_the_sample_step_and_the_run():
    p = dataclasses.replace(P, min_duration_s=0.02)
    p.check_for(0.01, 1.0)                                 # exactly 2 samples
    p.check_for(0.01 * (1 + 0.9e-6), 1.0)                  # rounding of dt tolerated
    with pytest.raises(ParamsError, match="shorter than 2 samples at 99.9999 Hz"):
        p.check_for(0.01 * (1 + 1.05e-6) / (1 - 1.0e-12), 1.0)
    p.check_for(0.001, 0.02)                               # as long as the run: allowed
    with pytest.raises(ParamsError, match=r"longer than the run \(0.019 s\)"):
        p.check_for(0.001, 0.019)


def test_rig_threshold_paper_fast_and_slow_rigs():
    high = P.threshold_m_s + P.hysteresis_m_s               # 0.09
    fast = rig_threshold(P, 0.34)
    assert (fast.threshold_m_s, fast.hysteresis_m_s, fast.scale) == (0.07, 0.02, 1.0)
    assert fast.basis.startswith("paper")
    assert rig_threshold(P, high).scale == 1.0             # at threshold + hysteresis: fast
    assert rig_threshold(P, math.nan).scale == 1.0 and rig_threshold(P, 0.0).scale == 1.0
    slow = rig_threshold(P, 0.085)
    assert slow.threshold_m_s == pytest.approx(0.07 * 0.085 / 0.34)
    assert slow.scale == pytest.approx(0.085 / 0.34)
    assert slow.hysteresis_m_s == pytest.approx(0.02 * 0.085 / 0.34)
    assert "slow rig (stroke speed 85 mm/s < 0.09 m/s)" in slow.basis
    noisy = rig_threshold(P, 0.085, noise_floor_m_s=0.01)   # 5 x 10 mm/s = 0.05 > 0.0175
    assert noisy.threshold_m_s == pytest.approx(0.05) and "5 x noise floor 10 mm/s" in noisy.basis
    quiet = rig_threshold(P, 0.085, noise_floor_m_s=1e-4)
    assert quiet.threshold_m_s == pytest.approx(0.0175)


def test_schmitt_slow_hysteresis_and_nan():
    s = np.array([0.2, 0.05, 0.08, np.nan, 0.1, 0.08, 0.07, 0.06])
    assert schmitt_slow(s, 0.07, 0.09).tolist() == [False, True, True, True, False, False,
                                                     False, True]
    assert schmitt_slow(np.array([np.nan, 0.08]), 0.07, 0.09, initial=True).tolist() == [True,
                                                                                        True]


def _stroke(v, dt=0.001, stroke_m=0.2):
    v = np.asarray(v, float)
    x = np.concatenate([[0.02], 0.02 + np.cumsum(v[:-1]) * dt]) if v.size else v
    t = np.arange(v.size) * dt
    return t, x, v


def test_events_of_one_extending_stroke_by_hand():
    # 0.3 m/s, then 30 ms at 0.01 m/s (stick-slip), then 0.3 m/s again, then slow to the end
    v = np.r_[np.full(100, 0.3), np.full(30, 0.01), np.full(100, 0.3), np.full(25, 0.02)]
    t, x, vv = _stroke(v)
    rows = stroke_events(t, x, vv, 0, v.size, 1, stroke_m=0.2, params=P, stroke=3, run_id="r")
    kinds = [r[2] for r in rows]
    assert kinds == ["stick-slip", "stall"]
    run_id, stroke, kind, t0, t1, dur, vmin, x0, frac0 = rows[0]
    assert (run_id, stroke) == ("r", 3)
    assert t0 == pytest.approx(0.100) and t1 == pytest.approx(0.130)
    assert dur == pytest.approx(0.030) and vmin == pytest.approx(0.01)
    assert x0 == pytest.approx(0.02 + 0.3 * 0.1) and frac0 == pytest.approx(x0 / 0.2)
    assert rows[1][3] == pytest.approx(0.230) and rows[1][4] == pytest.approx(v.size * 0.001 - 0.001)
    # shorter than min_duration_s: not an event
    short = np.r_[np.full(100, 0.3), np.full(15, 0.01), np.full(100, 0.3)]
    t, x, vv = _stroke(short)
    assert stroke_events(t, x, vv, 0, short.size, 1, stroke_m=0.2, params=P) == []


def test_a_retracting_stroke_counts_its_travel_from_the_other_end():
    v = -np.r_[np.full(100, 0.3), np.full(30, 0.01), np.full(100, 0.3)]
    t = np.arange(v.size) * 0.001
    x = 0.18 + np.concatenate([[0.0], np.cumsum(v[:-1]) * 0.001])
    rows = stroke_events(t, x, v, 0, v.size, -1, stroke_m=0.2, params=P)
    assert [r[2] for r in rows] == ["stick-slip"]
    assert rows[0][8] == pytest.approx(1.0 - rows[0][7] / 0.2)
    # the same trace read as extending never arms (it moves the other way)
    assert stroke_events(t, x, v, 0, v.size, 1, stroke_m=0.2, params=P) == []


def test_events_only_inside_the_band_and_after_arming():
    v = np.r_[np.full(30, 0.01), np.full(100, 0.3), np.full(30, 0.01), np.full(10, 0.3)]
    t, x, vv = _stroke(v)
    rows = stroke_events(t, x, vv, 0, v.size, 1, stroke_m=0.2, params=P)
    assert len(rows) == 1 and rows[0][3] == pytest.approx(0.130)    # not the slow start
    narrow = dataclasses.replace(P, band=(0.05, 0.2))              # the slow part is at 0.26
    assert stroke_events(t, x, vv, 0, v.size, 1, stroke_m=0.2, params=narrow) == []
    assert stroke_events(t[:1], x[:1], vv[:1], 0, 1, 1, stroke_m=0.2, params=P) == []


def test_events_of_a_run_by_stroke_table():
    v = np.r_[np.full(100, 0.3), np.full(30, 0.01), np.full(100, 0.3)]
    t, x, vv = _stroke(v)
    t2 = np.r_[t, t + t[-1] + 0.001]
    x2, v2 = np.r_[x, x], np.r_[vv, vv]
    strokes = pd.DataFrame({"stroke": [0, 1], "direction": ["extend", "extend"],
                            "i_start": [0, v.size], "i_end": [v.size, 2 * v.size]})
    ev = stick_slip_events(t2, x2, v2, strokes, stroke_m=0.2, params=P, run_id="r")
    assert ev["stroke"].tolist() == [0, 1] and ev["stroke"].dtype == np.int64
    assert ev["t_start_s"].tolist() == pytest.approx([t2[100], t2[v.size + 100]])
    from pipeline.errors import AnalysisError
    for bad in (0.0, -0.2, math.nan):
        with pytest.raises(AnalysisError, match="stroke_m = .* must be positive"):
            stick_slip_events(t2, x2, v2, strokes, stroke_m=bad, params=P)


def test_a_stroke_without_its_number_is_stroke_0_with_no_run_id():
    """stroke_events' defaults, as a caller outside the pipeline meets them (seed-2 survivor
    stickslip.py:132, the default stroke 0 -> 1)."""
    v = np.r_[np.full(100, 0.3), np.full(30, 0.01), np.full(100, 0.3)]
    t, x, vv = _stroke(v)
    rows = stroke_events(t, x, vv, 0, v.size, 1, stroke_m=0.2, params=P)
    assert [r[:3] for r in rows] == [("", 0, "stick-slip")]


def test_a_slow_rigs_threshold_says_how_it_was_scaled_in_mm_per_s():
    """RigThreshold.basis (runs.csv): the stroke speed in mm/s (seed-2 survivor
    stickslip.py:107, the mm/s factor 1e3 -> 1.1e3)."""
    slow = rig_threshold(P, 0.045, noise_floor_m_s=0.0)
    assert slow.basis == ("slow rig (stroke speed 45 mm/s < 0.09 m/s): 0.07 m/s x stroke speed "
                          f"45 mm/s / {P.reference_speed_m_s:g} m/s")
