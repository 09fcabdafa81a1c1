"""Trends per rig across nights and drift alarms (pipeline.nightly.trends): exact values on
hand-made tables, a knee recovered from a known hinge, alarms exactly at the limit."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.knee import KneeParams
from pipeline.errors import AnalysisError
from pipeline.nightly.params import NightlyParams
from pipeline.nightly.trends import TREND_COLUMNS, add_drift, stroke_trends, trend_table

P = NightlyParams()
P_ATM = 101325.0


def info(rows):
    return pd.DataFrame(rows, columns=["run_id", "night", "source", "rig_id", "experiment",
                                       "exhaust", "p_s_gauge_pa"])


def steps_for(run_ids, p_s, p_r0s, taus, status="ok"):
    return pd.DataFrame({"run_id": run_ids, "p_s_gauge_pa": p_s, "p_r0_gauge_pa": p_r0s,
                         "tau_c_s": taus, "se_tau_c_s": 0.002, "p_atm_pa": P_ATM,
                         "status": status, "source": "rig", "rig_id": "r1"})


def test_tau_c_at_p0_is_the_median_per_night_and_supply():
    runs = info([(f"a{i}", "2026-12-01", "rig", "r1", "step", "reservoir", 5e5) for i in range(3)]
                + [("b0", "2026-12-02", "rig", "r1", "step", "reservoir", 5e5),
                   ("c0", "2026-12-02", "rig", "r1", "step", "reservoir", 6e5)])
    steps = steps_for(["a0", "a1", "a2", "b0", "c0"], [5e5, 5e5, 5e5, 5e5, 6e5],
                      [0.0, 500.0, 0.0, 0.0, 0.0], [0.30, 0.36, 0.31, 0.40, 0.50])
    steps.loc[2, "status"] = "stalled"                       # not ok: left out
    t = trend_table(runs, steps, None, P, KneeParams(null_draws=19), 1.4, 1)
    tau = t[t["quantity"] == "tau_c_p0_s"]
    got = {(r.night, r.p_s_gauge_pa): (r.value, r.n_runs) for r in tau.itertuples()}
    assert got == {("2026-12-01", 5e5): (pytest.approx(0.33), 2),
                   ("2026-12-02", 5e5): (0.40, 1), ("2026-12-02", 6e5): (0.50, 1)}
    assert set(tau["condition"]) == {"p_s=5bar", "p_s=6bar"}
    assert tau["synthetic"].eq(False).all() and list(t.columns) == list(TREND_COLUMNS)


def test_knee_of_one_night_is_found_near_the_true_hinge():
    rng = np.random.default_rng(20261213)
    p_r0 = np.arange(0.0, 4.01e5, 0.5e5)
    knee_g = 2.0e5
    tau = 0.30 + 2.0e-6 * np.maximum(p_r0 - knee_g, 0.0) + rng.normal(0, 0.002, p_r0.size)
    ids = [f"k{i}" for i in range(p_r0.size)]
    runs = info([(r, "2026-12-03", "rig", "r1", "step", "reservoir", 5e5) for r in ids])
    t = trend_table(runs, steps_for(ids, 5e5, p_r0, tau), None, P,
                    KneeParams(null_draws=99), 1.4, 7)
    knee = t[t["quantity"] == "knee_gauge_pa"].iloc[0]
    c_re = t[t["quantity"] == "c_re"].iloc[0]
    assert knee["note"] == "" and abs(knee["value"] - knee_g) < 0.2e5
    assert c_re["value"] == pytest.approx(knee["value"] / 5e5, rel=1e-9)   # gauge ratio
    assert knee["n_runs"] == p_r0.size


def test_stroke_trends_peak_speeds_and_strokes_to_stall():
    runs = info([("c1", "2026-12-04", "emulated", "e1", "cyclic", "reservoir", 5e5),
                 ("c2", "2026-12-04", "emulated", "e1", "cyclic", "reservoir", 5e5),
                 ("c3", "2026-12-04", "emulated", "e1", "cyclic", "atmosphere", 5e5)])
    rows = []
    # c1: 3 full strokes, then a stall; c2: 1 full, 1 partial (not stalled), 1 full, stall
    for i, (full, stalled, v) in enumerate([(1, 0, .34), (1, 0, -.30), (1, 0, .33), (0, 1, .1)]):
        rows.append(("c1", i, "extend" if v > 0 else "retract", bool(full), bool(stalled), v))
    for i, (full, stalled, v) in enumerate([(1, 0, .32), (0, 0, -.2), (1, 0, .31), (0, 1, -.05)]):
        rows.append(("c2", i, "extend" if v > 0 else "retract", bool(full), bool(stalled), v))
    rows += [("c3", 0, "extend", True, False, .40), ("c3", 1, "retract", True, False, -.36)]
    strokes = pd.DataFrame(rows, columns=["run_id", "stroke", "direction", "full", "stalled",
                                          "peak_v_m_s"])
    t = pd.DataFrame(stroke_trends(strokes, runs))
    stall = t[t["quantity"] == "strokes_to_stall"]
    assert list(stall["value"]) == [2.5] and list(stall["n_runs"]) == [2]   # median(3, 2)
    assert stall["condition"].item() == "cyclic/reservoir p_s=5bar"
    peak = {(r.condition, r.direction): r.value for r in t[t["quantity"] == "peak_v_m_s"]
            .itertuples()}
    assert peak == {("cyclic/atmosphere p_s=5bar extend", "extend"): 0.40,
                    ("cyclic/atmosphere p_s=5bar retract", "retract"): 0.36,
                    ("cyclic/reservoir p_s=5bar extend", "extend"): pytest.approx(0.325),
                    ("cyclic/reservoir p_s=5bar retract", "retract"): 0.30}
    assert t["synthetic"].all()


def _series(values, quantity="tau_c_p0_s"):
    return pd.DataFrame({"night": [f"2026-12-{d:02d}" for d in range(1, len(values) + 1)],
                         "source": "rig", "rig_id": "r1", "quantity": quantity,
                         "condition": "p_s=5bar", "value": values})


def test_drift_alarm_against_the_baseline_median():
    # baseline = median(1.0, 1.2, 0.8) = 1.0; limit 0.15: 1.15 is not beyond it, 1.1501 is
    out = add_drift(_series([1.0, 1.2, 0.8, 1.15, 1.1501, 0.84, math.nan]), P)
    assert out["baseline"].tolist()[:6] == [1.0] * 6
    assert out["alarm"].tolist() == [False, False, False, False, True, True, False]
    assert out["drift_rel"].iloc[4] == pytest.approx(0.1501)
    assert out["drift_rel"].iloc[:3].isna().all() and math.isnan(out["drift_rel"].iloc[6])


def test_no_baseline_no_alarm_and_limits_per_quantity():
    out = add_drift(_series([1.0, 5.0]), P)                  # fewer nights than the baseline
    assert out["alarm"].eq(False).all() and out["baseline"].isna().all()
    p = NightlyParams(baseline_nights=1, drift_limits_rel={"strokes_to_stall": 0.5})
    out = add_drift(_series([4.0, 5.9, 6.1], "strokes_to_stall"), p)
    assert out["alarm"].tolist() == [False, False, True] and out["limit_rel"].eq(0.5).all()


def test_missing_tables_and_bad_input():
    runs = info([("a", "2026-12-01", "rig", "r1", "step", "reservoir", 5e5)])
    t = trend_table(runs, None, None, P, KneeParams(), 1.4, 1)
    assert t.empty and list(t.columns) == list(TREND_COLUMNS)
    with pytest.raises(AnalysisError, match="runs_info lacks column"):
        trend_table(runs.drop(columns=["night"]), None, None, P, KneeParams(), 1.4, 1)
