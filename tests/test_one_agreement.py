"""One rule for "agrees with the paper" (issue 28): the report's page 1 (summary.verdict) and
validation's paper table (paper.judge) decided it two ways. On random values, intervals,
ranges and tolerances both must give the same answer."""
from __future__ import annotations

import numpy as np

from pipeline.analysis.validate.common import Tolerance
from pipeline.analysis.validate.paper import judge
from pipeline.report.summary import verdict


def test_page_one_and_the_paper_table_agree_on_random_cases():
    rng = np.random.default_rng(2828)
    seen = {"pass": 0, "fail": 0}
    for _ in range(3000):
        paper = round(float(rng.uniform(0.3, 0.7)), 2)
        value = paper + float(rng.normal(0, 0.02))
        tol = Tolerance(abs=float(rng.choice([0.0, 0.005, 0.01])), rel=float(rng.choice([0.0, 0.02])))
        allowed = tol.allowed(paper)
        if rng.uniform() < 0.5:
            half = float(rng.uniform(0, 0.02))
            lo, hi = value - half * rng.uniform(0.2, 1.8), value + half * rng.uniform(0.2, 1.8)
            interval = (lo, hi)
        else:
            lo = hi = interval = None
        j = judge(paper, value, tol, interval)
        text, cls = verdict(value, paper, lo=lo, hi=hi, allowed=allowed)
        assert (j == "pass") == (cls == "agree"), (paper, value, tol, interval, j, text)
        seen[j] += 1
        # a range: the paper's [lo, hi] (whole strokes), widened at each end
        rlo, rhi = sorted(round(float(x)) for x in rng.uniform(5, 9, 2))
        n = float(round(rng.uniform(3, 11)))
        j = judge([rlo, rhi], n, Tolerance(abs=0.0), None)
        assert (j == "pass") == (verdict(n, rlo, rhi, allowed=0.0)[1] == "agree"), (rlo, rhi, n)
    assert min(seen.values()) > 300        # both answers were exercised


def test_page_one_judges_a_bracket_as_the_paper_table_does():
    """The speed-constancy limit is a bracket (the strokes on either side, issue 25): the
    paper table judges the bracket; page 1 must give that verdict and show the bracket, not
    judge the bracket's upper end alone."""
    from pipeline.report.data import Absent, Inputs
    from pipeline.report.summary import validation_findings

    rows = [{"key": "experiment.reservoir.speed_independent_until_ratio", "paper": 0.5,
             "allowed": 0.005, "simulation": 0.6447, "interval_simulation": [0.4868, 0.6447],
             "verdict_simulation": "pass"},
            {"key": "experiment.reservoir.tank_rise_per_stroke_bar", "paper": 0.5,
             "allowed": 0.05, "simulation": 0.7949, "verdict_simulation": "fail"}]
    a = Absent("not needed here")
    inputs = Inputs(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                    validation={"paper": {"rows": rows, "rig_id": ""}}, metrics=a)
    got = {f.quantity: f for f in validation_findings(inputs)}
    speed = got["speed constant up to p_r/P_s"]
    assert speed.cls == "agree" and "0.49 to 0.64" in speed.value, (speed.value, speed.verdict)
    assert got["reservoir rise per stroke (bar)"].cls == "differ"
