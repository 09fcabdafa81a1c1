"""One rule for "full strokes before the stall" (issue 28: validation, the report's page 1 and
the nightly trends counted it three ways). schema.strokes_before_stall is the rule; the
report's summary, the validation scalars and the nightly trends must give its number on a run
whose strokes disagree between the old rules: a short first stroke that reached its end, and a
full stroke that stalled near its end."""
from __future__ import annotations

import pandas as pd

from pipeline.analysis.validate.scalars import cyclic_extras
from pipeline.nightly.trends import stroke_trends
from pipeline.report.summary import strokes_to_stall
from pipeline.schema import strokes_before_stall

# stroke, full, stalled: a short first stroke (from mid-travel, reached its end), 3 full,
# then one that travelled 92 % (full) but never reached its end (stalled), then short ones
ROWS = [(0, False, False), (1, True, False), (2, True, False), (3, True, False),
        (4, True, True), (5, False, True), (6, False, True)]


def _strokes(rows=ROWS, run_id="c1") -> pd.DataFrame:
    return pd.DataFrame({"run_id": run_id, "stroke": [r[0] for r in rows],
                         "direction": ["extend" if r[0] % 2 == 0 else "retract" for r in rows],
                         "full": [r[1] for r in rows], "stalled": [r[2] for r in rows],
                         "peak_v_m_s": 0.3, "t_start_s": [float(r[0]) for r in rows],
                         "t_end_s": [r[0] + 1.0 for r in rows], "p_r_start_pa": 2e5})


def test_the_rule_counts_full_strokes_before_the_first_stalled_one():
    assert strokes_before_stall(_strokes()) == (3, True)
    # out of order in the table: the stroke number decides
    assert strokes_before_stall(_strokes().iloc[::-1]) == (3, True)
    # never stalls: every full stroke, not stalled
    assert strokes_before_stall(_strokes(ROWS[:4])) == (3, False)
    # truth strokes (no stalled column): the first stroke that is not full is the stall
    truth = _strokes([(0, True, False), (1, True, False), (2, False, False), (3, True, False)])
    assert strokes_before_stall(truth.drop(columns="stalled")) == (2, True)


def test_report_validation_and_trends_use_the_one_rule():
    st = _strokes()
    assert strokes_to_stall(pd.concat([st, _strokes(ROWS[:2], "other")]), "c1") == (3, True)
    runs = pd.DataFrame([("c1", "2026-12-04", "emulated", "e1", "cyclic", "reservoir", 5e5)],
                        columns=["run_id", "night", "source", "rig_id", "experiment",
                                 "exhaust", "p_s_gauge_pa"])
    t = pd.DataFrame(stroke_trends(st, runs))
    assert t.loc[t["quantity"] == "strokes_to_stall", "value"].tolist() == [3.0]
    # validation: the speed fall falls back to the end of the last full stroke before the stall
    out = cyclic_extras({"exhaust": "reservoir"}, st, 0.1, 0.07)
    assert out["speed_fall_time_s"] == 4.0
