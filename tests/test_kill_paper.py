"""pipeline/analysis/validate/paper.py row by row on the shipped reference file with hand-made
values of each side (issue 28 item 5: the mutation run's fast test set for the paper table)."""
from __future__ import annotations

import math
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.analysis.validate.common import Tolerance
from pipeline.analysis.validate.paper import (NUMERIC_CLAIM_KEYS, PAPER_SPECS,
                                              agreement_by_construction, levels_of,
                                              paper_summary, paper_table, reference_value)
from pipeline.model.params import ModelParams

ROOT = Path(__file__).resolve().parents[1]
REF = yaml.safe_load((ROOT / "reference" / "paper-reference.yaml").read_text())
TOL = {k: Tolerance(abs=0.0, rel=0.1, reason=f"test {k}") for k in NUMERIC_CLAIM_KEYS}


def sides():
    sim_res = {"full_strokes_before_stop": 8, "stop_time_s": 30.0, "peak_v_extend_m_s": 0.41,
               "peak_v_retract_m_s": 0.38, "speed_fall_time_s": 8.5,
               "p_r_at_8s_gauge_pa": 2.5e5, "p_r_final_gauge_pa": 4.9e5,
               "supply_gauge_pa": 5e5}
    exp_res = {"full_strokes_before_stop": 9, "peak_v_extend_m_s": 0.28,
               "peak_v_retract_m_s": 0.35, "rise_per_stroke_pa": 0.56e5,
               "moving_strokes_after_stop": 3, "threshold_m_s": 0.07,
               "reservoir_volume_m3": 2.3e-3, "speed_fall_ratio": 0.6,
               "speed_fall_ratio_lo": 0.44}
    return {"simulation": {"atmosphere": {"all_strokes_full": True}, "reservoir": sim_res},
            "simulation_table1": {"reservoir": dict(sim_res, full_strokes_before_stop=5)},
            "experiment": {"atmosphere": {"peak_v_extend_m_s": 0.35, "peak_v_retract_m_s": 0.2,
                                          "speed_constant": False},
                           "reservoir": exp_res}}


def table(**kw):
    knee = pd.DataFrame({"p_s_gauge_pa": [4e5, 5e5, 6e5], "status": ["ok", "ok", "failed"],
                         "c_re": [0.53, 0.62, 0.5], "c_re_lo": [0.47, 0.58, 0.4],
                         "c_re_hi": [0.6, 0.7, 0.6]})
    args = dict(sides=sides(), knees={"experiment": knee, "simulation": knee.iloc[:1]},
                steps_levels={"experiment": ([0.0, 2.0], [5.0])},
                table1=ModelParams("table1", Cf=0.65) if "Cf" in ModelParams.__dataclass_fields__
                else ModelParams("table1"),
                tolerances=TOL, sim_variant="paper-figures", exp_synthetic=True)
    args.update(kw)
    rows = paper_table(REF, **args)
    return {r["key"]: r for r in rows}, rows


def test_every_claim_row_its_value_and_verdict():
    by, rows = table()
    expect = {   # key: (value judged, verdict); tolerance 10 % of the paper's number
        "simulation.atmosphere.keeps_cycling": (True, "pass"),
        "simulation.reservoir.strokes_before_stop": (8, "pass"),
        "simulation.reservoir.stop_time_s": (30.0, "fail"),            # 24 +- 2.4
        "simulation.reservoir.peak_speed_m_s": (0.41, "pass"),          # the larger peak
        "simulation.reservoir.constant_speed_until_s": (8.5, "pass"),
        "simulation.reservoir.tank_pressure_at_constant_speed_end_bar": (2.5, "pass"),
        "simulation.reservoir.stop_cause": (0.98, "pass"),              # 4.9 / 5 against 1
        "experiment.atmosphere.peak_speed_m_s.one_direction": (0.35, "pass"),
        "experiment.atmosphere.peak_speed_m_s.other_direction": (0.2, "fail"),
        "experiment.atmosphere.speed_constant_over_cycles": (False, "fail"),
        "experiment.reservoir.tank_rise_per_stroke_bar": (0.56, "fail"),   # 0.5 +- 0.05
        "experiment.reservoir.strokes_before_stop": (9, "fail"),          # [7, 8] +- 0.8
        "experiment.reservoir.residual_oscillation_cycles": (1.5, "fail"),  # 2 +- 0.2
        "experiment.reservoir.peak_speed_m_s.low": (0.28, "pass"),
        "experiment.reservoir.peak_speed_m_s.high": (0.35, "pass"),
        "experiment.reservoir.speed_independent_until_ratio": (0.6, "pass"),  # [0.44, 0.6]
    }
    for key, (value, verdict) in expect.items():
        r = by[key]
        side = r["claim_of"]
        assert r["kind"] == "claim" and r["judged_against"] == side, key
        assert r[side] == pytest.approx(value), key
        assert r["verdict"] == verdict == r[f"verdict_{side}"], key
    # the simulation claims are not shown against the experiment
    assert by["simulation.reservoir.stop_time_s"]["experiment"] is None
    assert by["simulation.reservoir.strokes_before_stop"]["simulation_table1"] == 5
    assert by["simulation.reservoir.strokes_before_stop"]["verdict_simulation_table1"] == "fail"
    r = by["experiment.reservoir.speed_independent_until_ratio"]
    assert r["interval_experiment"] == [0.44, 0.6] and "bracket" in r["note"]
    assert by["simulation.reservoir.stop_cause"]["paper"] == 1.0
    assert by["simulation.reservoir.stop_cause"]["note"].startswith("paper: 'reservoir pressure")
    r = by["experiment.reservoir.tank_rise_per_stroke_bar"]
    assert r["allowed"] == pytest.approx(0.05) and r["tolerance_rel"] == 0.1
    assert r["tolerance_abs"] == 0.0 and r["tolerance_reason"] == \
        "test experiment.reservoir.tank_rise_per_stroke_bar"
    assert r["simulation_variant"] == "paper-figures" and r["experiment_synthetic"] is True
    assert by["simulation.atmosphere.keeps_cycling"]["allowed"] is None


def test_inputs_definitions_and_duplicates_are_listed_not_judged():
    by, rows = table()
    assert by["simulation.table1.Cf"]["kind"] == "input"
    assert by["simulation.table1.Cf"]["verdict"] == "input"
    assert by["simulation.table1.Cf"]["simulation_table1"] == ModelParams("table1").Cf
    assert by["simulation.table1.Ps_pa"]["simulation_table1"] == ModelParams("table1").Ps_pa
    r = by["experiment.reservoir.reservoir_volume_m3"]
    assert r["kind"] == r["verdict"] == "input" and r["experiment"] == 2.3e-3
    assert r["simulation"] is None and r["judged_against"] is None and r["allowed"] is None
    r = by["simulation.reservoir.full_cycles_before_stop"]
    assert r["kind"] == "duplicate" and r["simulation"] == 4.0
    assert r["duplicate_of"] == "simulation.reservoir.strokes_before_stop"
    assert by["experiment.reservoir.stick_slip_below_m_s"]["experiment"] == 0.07
    assert by["experiment.reservoir.stick_slip_below_m_s"]["verdict"] == "definition"
    assert by["experiment.step.p_r0_bar"]["experiment"] == [0.0, 2.0]
    assert by["experiment.step.supply_bar"]["experiment"] == [5.0]
    assert by["experiment.step.supply_bar"]["paper"] == [4.0, 5.0, 6.0]
    assert by["experiment.step.tau_c_flat_until_ratio"]["kind"] == "duplicate"
    # every spec of the reference is a row, in the order of PAPER_SPECS after Table 1
    keys = [r["key"] for r in rows if not r["key"].startswith("simulation.table1.")]
    order = [s.key for s in PAPER_SPECS]
    assert [k.split(".ps")[0] for k in keys] == sorted(
        [k.split(".ps")[0] for k in keys], key=order.index)


def test_c_re_rows_per_supply_with_our_interval():
    by, _ = table()
    r4, r5, r6 = (by[f"experiment.step.c_re.ps{p}bar"] for p in (4, 5, 6))
    assert r4["experiment"] == 0.53 and r4["interval_experiment"] == [0.47, 0.6]
    assert r4["verdict"] == "pass"                            # 0.50 in [0.47, 0.60]
    assert r5["verdict"] == "fail"                            # 0.50 below [0.58 - 0.05, ...]
    assert math.isnan(r6["experiment"]) and r6["verdict"] == "n/a"   # knee failed
    assert "experiment failed" in r6["note"] and "simulation missing" in r6["note"]
    assert r4["simulation"] == 0.53 and r4["verdict_simulation"] == "pass"
    assert "simulation ok" in r4["note"] and "experiment ok" in r4["note"]
    by, _ = table(knees={"experiment": None})
    assert not [k for k in by if k.startswith("experiment.step.c_re.ps")]


def test_paper_summary_counts_each_claim_once():
    by, rows = table()
    s = paper_summary(rows)
    claims = [r for r in rows if r["kind"] == "claim"]
    assert s["claims"] == len(claims) == 16 + 3
    assert (s["pass"], s["fail"], s["n/a"]) == (11, 7, 1)
    assert s["simulation_claims"] == {"pass": 6, "fail": 1, "n/a": 0}
    assert s["experiment_claims"] == {"pass": 5, "fail": 6, "n/a": 1}
    n_table1 = len(REF["simulation"]["table1"])
    assert s["not_counted"] == {"input": n_table1 + 3, "definition": 3, "duplicate": 2}


def test_reference_value_dotted_keys_lists_and_missing():
    assert reference_value(REF, "experiment.step.c_re") == 0.5
    assert reference_value(REF, "experiment.reservoir.peak_speed_m_s.low") == 0.30
    assert reference_value(REF, "experiment.reservoir.peak_speed_m_s.high") == 0.34
    assert reference_value({"a": [3, 1]}, "a.low") == 1 and reference_value({"a": [3, 1]}, "a.high") == 3
    assert reference_value(REF, "experiment.atmosphere.peak_speed_m_s.one_direction") == 0.34
    assert reference_value(REF, "experiment.nothing") is None
    assert reference_value({"a": [1, 2, 3]}, "a.low") is None
    assert reference_value({"a": 1}, "a.b") is None


def test_levels_of_step_table():
    steps = pd.DataFrame({"p_r0_gauge_pa": [1.5e5, 0.0, 1.5e5 + 1], "p_s_gauge_pa": [6e5, 5e5, 5e5]})
    assert levels_of(steps) == ([0.0, 1.5], [5.0, 6.0])
    assert levels_of(None) == ([], []) and levels_of(steps.iloc[:0]) == ([], [])


def test_agreement_by_construction_lists_what_is_built_in():
    a = agreement_by_construction(0.1, [0.05, 0.1, 0.2], "table1", False)
    assert [x["quantity"] for x in a] == ["C_re"]
    assert "s = 0.1 " in a[0]["reason"] and "s = 0.05, 0.1, 0.2)" in a[0]["reason"]
    a = agreement_by_construction(0.1, [0.1], "paper-figures", True)
    assert [x["quantity"] for x in a] == ["C_re", "simulation claims", "experiment claims"]
    assert "'paper-figures'" in a[1]["reason"] and "SYNTHETIC" in a[2]["reason"]
    assert len(agreement_by_construction(0.1, [0.1], "paper-x", False)) == 2
    assert len(agreement_by_construction(0.1, [0.1], "calibrated", True)) == 2


def test_judge_bounds_are_inclusive():
    from pipeline.analysis.validate.paper import judge
    # a range from the paper widened by the tolerance: the ends count (to 1e-12)
    assert judge([7, 8], 8.5, Tolerance(abs=0.5)) == "pass"
    assert judge([7, 8], 6.5, Tolerance(abs=0.5)) == "pass"
    assert judge([7, 8], 8.8, Tolerance(rel=0.1)) == "pass"
    assert judge([7, 8], 8.51, Tolerance(abs=0.5)) == "fail"
    # the paper's number in our interval widened by the tolerance (binary-exact ends)
    iv = (0.5, 1.5)
    assert judge(0.25, 1.0, Tolerance(abs=0.25), iv) == "pass"
    assert judge(1.75, 1.0, Tolerance(abs=0.25), iv) == "pass"
    assert judge(0.24, 1.0, Tolerance(abs=0.25), iv) == "fail"
    assert judge(True, 1, None) == "pass" and judge(False, 0.0, None) == "pass"
    assert judge(True, "yes", None) == "n/a" and judge(True, math.nan, None) == "n/a"
    assert judge(0.5, 0.5, None) == "n/a" and judge(math.nan, 0.5, Tolerance(abs=1)) == "n/a"


def test_c_re_sides_matched_by_supply_within_one_pascal():
    exp = pd.DataFrame({"p_s_gauge_pa": [5e5], "status": ["ok"], "c_re": [0.5],
                        "c_re_lo": [0.45], "c_re_hi": [0.55]})
    sim = exp.assign(p_s_gauge_pa=[5e5 + 1.0], c_re=[0.7])
    by, _ = table(knees={"experiment": exp, "simulation": sim})
    r = by["experiment.step.c_re.ps5bar"]
    assert "simulation missing" in r["note"] and r["simulation"] is None
    assert r["experiment"] == 0.5 and r["verdict"] == "pass"
    r = by["experiment.step.c_re.ps5.00001bar"]
    assert r["simulation"] == 0.7 and "experiment missing" in r["note"]
    close = sim.assign(p_s_gauge_pa=[5e5 + 0.9])
    by, _ = table(knees={"experiment": exp, "simulation": close})
    assert by["experiment.step.c_re.ps5bar"]["simulation"] == 0.7


def test_allowed_of_a_range_or_a_non_number_is_the_absolute_part_of_the_tolerance():
    """The `allowed` column: the tolerance at the paper's number; a paper range [7, 8] has no
    one number to scale the relative part with, so it shows the absolute part alone (seed-1
    survivor paper.py:215, the stand-in 0.0 -> 1.0)."""
    tol = {k: Tolerance(abs=0.02, rel=0.1, reason="t") for k in NUMERIC_CLAIM_KEYS}
    by, _ = table(tolerances=tol)
    r = by["experiment.reservoir.strokes_before_stop"]
    assert r["paper"] == [7, 8] and r["allowed"] == pytest.approx(0.02)
    r = by["experiment.reservoir.tank_rise_per_stroke_bar"]          # 0.5: 0.02 + 0.1 x 0.5
    assert r["paper"] == 0.5 and r["allowed"] == pytest.approx(0.07)


def test_levels_of_step_table_are_rounded_to_the_millibar():
    """Levels and supplies in bar to 3 decimals (a millibar): a supply read 40 Pa off is the
    same supply (seed-2 survivor paper.py:304, 3 -> 4 decimals)."""
    steps = pd.DataFrame({"p_r0_gauge_pa": [1.5e5 + 40, 1.5e5, 2e5 + 60],
                          "p_s_gauge_pa": [5e5 + 40, 5e5, 5e5 + 60]})
    assert levels_of(steps) == ([1.5, 2.001], [5.0, 5.001])


def test_stop_ratio_is_nan_without_a_supply_or_a_final_pressure():
    """p_r final / supply, NaN when either is missing or the supply is 0 (seed-2 survivor
    paper.py:50, `and` -> `or`: divided by zero or by a missing value)."""
    from pipeline.analysis.validate.paper import _stop_ratio
    side = {"reservoir": {"p_r_final_gauge_pa": 4.9e5, "supply_gauge_pa": 5e5}}
    assert _stop_ratio(side) == pytest.approx(0.98)
    for res in ({"p_r_final_gauge_pa": 4.9e5, "supply_gauge_pa": 0.0},
                {"p_r_final_gauge_pa": 4.9e5}, {"supply_gauge_pa": 5e5},
                {"p_r_final_gauge_pa": None, "supply_gauge_pa": 5e5}):
        assert math.isnan(_stop_ratio({"reservoir": res})), res
