"""The decision's C_re intervals (issue 15, part 6): C_re predicted from a calibration and every
what-if row carry an interval propagated from the calibration's parameter draws
(validate.decision.c_re_from_draws, written once for every model variant)."""
from __future__ import annotations

import dataclasses
import functools
import json
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.calibrate import CalibrationResult, knob_value
from pipeline.analysis.validate import ValidateParams, clean
from pipeline.analysis.validate.decision import (PREDICTION_CAVEAT, Variant, c_re_from_draws,
                                                 c_re_sweep, linearize, sweep_curve,
                                                 threshold_c_re, whatif_table)
from pipeline.model.params import model_params
from pipeline.params import build, load_params
from pipeline.analysis.fitparams import FitParams

PARAMS = load_params("params.yaml")
VP = build(ValidateParams, PARAMS["validate"], "validate")
FIT = build(FitParams, PARAMS["fit"], "fit")
DP = VP.decision
MODEL = model_params(PARAMS, "emulated")
PS = 4e5                                   # 8 p_r0 levels: the cheapest sweep of the three
BOUNDS = {"Cf": (0.3, 1.0), "hose_volume_r_m3": (0.0, 3e-3), "dead_volume_m3": (2e-6, 1.5e-4)}


def _cal(sd: dict[str, float], n: int = 200, seed: int = 1) -> CalibrationResult:
    """A calibration of MODEL whose draws scatter each knob by sd[knob] around its value."""
    names = tuple(BOUNDS)
    x = np.array([knob_value(MODEL, k) for k in names])
    draws = x + np.random.default_rng(seed).standard_normal((n, len(names))) * \
        np.array([sd.get(k, 0.0) for k in names])
    est = [{"name": k, "value": float(v), "min": BOUNDS[k][0], "max": BOUNDS[k][1],
            "identifiable": True} for k, v in zip(names, x)]
    return CalibrationResult(model=MODEL, start_model=MODEL, estimates=est, correlation={},
                             rms_before=1.0, rms_after=1.0, n_points=100, nfev=1, success=True,
                             message="", runs=("r",), synthetic=True, seconds=0.0,
                             draws=draws, knobs=names)


OPTS = dict(n_draws=DP.c_re_draws, rel_step=DP.c_re_rel_step,
            static_over_coulomb=VP.calibration.static_over_coulomb)


def test_the_interval_propagates_the_draws_with_the_point_s_estimator():
    cal = _cal({"Cf": 0.02})
    lin = linearize(MODEL, cal, PS, DP, FIT, rel_step=DP.c_re_rel_step,
                    static_over_coulomb=OPTS["static_over_coulomb"])
    r = c_re_from_draws(cal, PS, DP, FIT, **OPTS, lin=lin)
    # the point is the what-if's (the knee stage's estimator on the noise-free sweep), and the
    # draws are knee-fitted by the same estimator: on the unshifted curve it gives the point
    assert r["c_re"] == c_re_sweep(MODEL, PS, DP, FIT, "t")["c_re"]
    assert threshold_c_re(sweep_curve(MODEL, PS, DP, FIT, "t")[1], PS, FIT) == \
        pytest.approx(r["c_re"], abs=1e-12)
    assert r["draws"] + r["draws_failed"] == 200 and r["draws"] >= 190
    assert r["c_re_lo"] < r["c_re"] < r["c_re_hi"]
    # twice the parameter spread, about twice the C_re interval (a linear propagation)
    wide = c_re_from_draws(_cal({"Cf": 0.04}), PS, DP, FIT, **OPTS, lin=lin)
    ratio = (wide["c_re_hi"] - wide["c_re_lo"]) / (r["c_re_hi"] - r["c_re_lo"])
    assert 1.6 < ratio < 2.4, ratio
    # no spread, no interval; no draws, NaN with the reason
    still = c_re_from_draws(_cal({}), PS, DP, FIT, **OPTS, lin=lin)
    assert still["c_re_lo"] == still["c_re_hi"] == pytest.approx(still["c_re"], abs=1e-12)
    none = c_re_from_draws(dataclasses.replace(cal, draws=None), PS, DP, FIT, **OPTS)
    assert math.isnan(none["c_re_lo"]) and none["draws"] == 0
    assert none["interval_reason"] == "the calibration has no parameter draws"


def test_a_set_reservoir_volume_leaves_the_hose_volume_without_effect():
    """The hose volume only adds to the reservoir's: a what-if at a set effective volume does
    not move with it (its own or the shared Jacobian), the model as calibrated does."""
    cal = _cal({"hose_volume_r_m3": 2e-4})
    lin = linearize(MODEL, cal, PS, DP, FIT, rel_step=DP.c_re_rel_step,
                    static_over_coulomb=OPTS["static_over_coulomb"])
    own = linearize(MODEL, cal, PS, DP, FIT, rel_step=DP.c_re_rel_step,
                    static_over_coulomb=OPTS["static_over_coulomb"], variant=Variant(1e-3))
    assert not own.jac_s[:, 1].any() and lin.jac_s[:, 1].any()
    here = c_re_from_draws(cal, PS, DP, FIT, **OPTS, lin=lin)
    assert here["c_re_hi"] - here["c_re_lo"] > 1e-3
    for shared in (lin, own):
        at_1l = c_re_from_draws(cal, PS, DP, FIT, **OPTS, lin=shared, variant=Variant(1e-3))
        assert at_1l["c_re_lo"] == at_1l["c_re_hi"] == pytest.approx(at_1l["c_re"], abs=1e-12)


@functools.lru_cache(maxsize=None)
def _whatif() -> tuple[dict, ...]:
    dp = dataclasses.replace(DP, whatif_volumes_m3=(3e-3, 1e-3), whatif_supply_area_factors=(2.0,))
    return tuple(whatif_table(MODEL, PS, dp, FIT, "emu-x", _cal({"Cf": 0.02}),
                              static_over_coulomb=OPTS["static_over_coulomb"]))


def test_every_what_if_row_carries_an_interval_and_its_draws():
    rows = [dict(r) for r in _whatif()]
    assert [(r["as_calibrated"], round(r["reservoir_volume_m3"], 6), r["supply_area_factor"])
            for r in rows] == [(True, MODEL.reservoir_volume_m3, 1.0), (False, 3e-3, 1.0),
                               (False, 1e-3, 1.0), (False, MODEL.reservoir_volume_m3, 2.0)]
    for r in rows:
        assert r["status"] == "ok" and r["draws"] + r["draws_failed"] == 200
        assert r["c_re_lo"] < r["c_re"] < r["c_re_hi"], r
        assert "Jacobian shared" in r["interval_reason"]
        assert PREDICTION_CAVEAT in r["interval_reason"]    # the out-of-family caveat
    assert rows[3]["supply_area_m2"] == pytest.approx(2 * MODEL.supply_area_m2)
    json.dumps(clean(rows), allow_nan=False)           # what validation.json carries


def test_the_report_s_what_if_table_shows_each_interval_in_order():
    from pipeline.report.data import Absent, Inputs
    from pipeline.report.tables import whatif_table as report_table

    rows = clean([dict(r) for r in _whatif()])
    a = Absent("not given")
    t = report_table(Inputs(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                            validation={"whatif": rows[::-1]}, metrics=a))
    shown = [[c.text for c in row] for row in t.rows]
    # as calibrated first, then the volumes in order, then the areas
    assert [r[2] for r in shown] == ["2.2 (as calibrated)", "1", "3", "2.2"]
    for r, row in zip(sorted(rows, key=lambda r: (not r["as_calibrated"],
                                                 r["supply_area_factor"] != 1.0,
                                                 r["reservoir_volume_m3"])), shown):
        lo, hi = row[5].split("[")[1].rstrip("]").split(", ")
        assert float(lo) == pytest.approx(r["c_re_lo"], abs=1e-4)
        assert float(hi) == pytest.approx(r["c_re_hi"], abs=1e-4)
        assert row[6] == f"{r['draws']} / {r['draws_failed']}"


def test_the_interval_covers_a_truth_inside_the_draws_and_misses_one_outside():
    """The mechanism of bench/trials_predicted_cre.py: the truth's C_re (the same estimator
    on its noise-free sweep) lies in the predicted interval when the draws hold the truth's
    knob, and outside when they are too narrow for it."""
    truth = MODEL.replace(Cf=MODEL.Cf + 0.03)
    true_c = c_re_sweep(truth, PS, DP, FIT, "truth")["c_re"]
    lin = linearize(MODEL, _cal({"Cf": 0.03}), PS, DP, FIT, rel_step=DP.c_re_rel_step,
                    static_over_coulomb=OPTS["static_over_coulomb"])
    wide = c_re_from_draws(_cal({"Cf": 0.03}), PS, DP, FIT, **OPTS, lin=lin)
    narrow = c_re_from_draws(_cal({"Cf": 0.003}), PS, DP, FIT, **OPTS, lin=lin)
    assert abs(true_c - wide["c_re"]) > 3e-4          # the truth's C_re differs from the point
    assert wide["c_re_lo"] <= true_c <= wide["c_re_hi"], (true_c, wide)
    assert not narrow["c_re_lo"] <= true_c <= narrow["c_re_hi"], (true_c, narrow)


def test_the_shared_jacobian_follows_the_rise_and_matches_each_row_s_own():
    """One linearization (at the model as calibrated) serves the what-if grid, carried to each
    row by where its levels sit on the rise (jacobian_on): its interval is close to the one
    from the row's own linearization (taken by p_r0 alone it was 0.35x at 1 L, shipped)."""
    cal = _cal({"Cf": 0.02, "dead_volume_m3": 3e-6})
    lin = linearize(MODEL, cal, PS, DP, FIT, rel_step=DP.c_re_rel_step,
                    static_over_coulomb=OPTS["static_over_coulomb"])
    for var in (Variant(volume_m3=1e-3), Variant(supply_area_factor=0.5)):
        shared = c_re_from_draws(cal, PS, DP, FIT, **OPTS, lin=lin, variant=var)
        own = c_re_from_draws(cal, PS, DP, FIT, **OPTS, variant=var)
        ratio = (shared["c_re_hi"] - shared["c_re_lo"]) / (own["c_re_hi"] - own["c_re_lo"])
        # measured: within 0.8-1.25 with lsoda; 1.28 (rtol 1e-5) and 1.29 (rtol 1e-8) for the
        # halved supply area with dopri5, the default since issue 23 (a property of the shared
        # linearization, not of solver noise); the curve knee (issue 25) leans on four levels,
        # the design knee on two: 1.27 at 1 L with lsoda
        assert 0.8 < ratio < 1.35, (var, ratio, shared, own)


# --- issue 25: predictive verdicts, withheld predictions, one decision rule --------------------

def test_knee_verdict_is_a_predictive_z_from_both_uncertainties():
    from pipeline.analysis.validate.scalars import predictive_check

    exp = {"c_re": 0.5262, "c_re_lo": 0.5258, "c_re_hi": 0.5266}
    sim = {"c_re": 0.5252, "c_re_lo": 0.5247, "c_re_hi": 0.5257}
    row = {"experiment": 0.5262, "simulation": 0.5252, "verdict": "pass"}   # +-0.1: passes
    out = predictive_check("c_re", exp, sim, row, 6e5)
    assert out["verdict_method"] == "predictive_z" and out["verdict"] == "fail"
    assert out["z"] == pytest.approx(-2.9, abs=0.2) and out["verdict_tolerance"] == "pass"
    wide = predictive_check("c_re", {**exp, "c_re_lo": 0.51, "c_re_hi": 0.54}, sim, row, 6e5)
    assert wide["verdict"] == "pass"
    # a deterministic simulation: its interpolation part is its uncertainty
    det = predictive_check("c_re", exp, {"c_re": 0.5252, "interp_half_width_pa": 3000.0}, row,
                           6e5)
    assert det["se_simulation"] == pytest.approx(3000.0 / 6e5 / math.sqrt(3))
    none = predictive_check("c_re", {"c_re": 0.5}, {"c_re": 0.6}, row, 6e5)
    assert none["verdict_method"] == "tolerance" and "verdict" not in none


def test_predicted_c_re_withheld_from_a_calibration_that_misfits():
    from types import SimpleNamespace

    from pipeline.analysis.validate.decision import prediction_withheld_reason

    good = SimpleNamespace(rms_after=1.2, phi=0.3, estimates=[{"identifiable": True}])
    assert prediction_withheld_reason(good, DP) == ""
    bad = SimpleNamespace(rms_after=7.0, phi=0.989, estimates=[{"identifiable": False}] * 3)
    why = prediction_withheld_reason(bad, DP)
    assert "rms 7 in its scales" in why and "0.989" in why and "0 of 3 knobs" in why


def test_predicted_c_re_withheld_when_the_misfit_test_flags_the_rig_out_of_family():
    """issue 25: a rig outside the calibrated family (bench/trials_predicted_cre.py --family
    out: 0/10 covered, none withheld before) misfits its capture run's reservoir pressure 14-19x
    its noise; inside the family every run channel is 1.0-2.0. Withheld above
    predict_max_misfit_over_noise (3) with the run, channel and ratio named; published below."""
    from pipeline.analysis.validate.decision import prediction_withheld_reason

    def cal(misfit):
        return dataclasses.replace(_cal({}), rms_after=0.1, misfit_over_noise=misfit)

    inside = cal({"a:x_m": 1.11, "r:x_m": 1.07, "r:p_b_pa": 1.99, "r:p_r_pa": 1.0})
    assert prediction_withheld_reason(inside, DP) == ""
    out = cal({"a:x_m": 2.81, "r:x_m": 4.26, "r:p_b_pa": 1.7, "r:p_r_pa": 19.47})
    why = prediction_withheld_reason(out, DP)
    assert "19.5x" in why and "r:p_r_pa" in why and "2 of 4 run channels" in why
    assert "outside the calibrated family" in why
    loose = dataclasses.replace(DP, predict_max_misfit_over_noise=20.0)
    assert prediction_withheld_reason(out, loose) == ""
    with pytest.raises(Exception, match="predict_max_misfit_over_noise"):
        dataclasses.replace(DP, predict_max_misfit_over_noise=0.5).check("validate.decision")


def test_one_decision_rule_and_the_other_criterion_says_so():
    from pipeline.analysis.validate.decision import stop_pressure

    knee = {"status": "ok", "knee_gauge_pa": 1.93e5, "knee_lo_gauge_pa": 1.90e5,
            "knee_hi_gauge_pa": 1.96e5, "rise_fraction": 0.05}
    s = stop_pressure(knee, None)
    assert s["stop_gauge_pa"] == 1.93e5 and s["criterion"] == "knee"
    assert "knee point" in s["decision_rule"] and "5 %" in s["decision_rule"]
    cyc = {"speed_fall_p_r_gauge_pa": 0.82e5, "speed_fall_p_r_before_gauge_pa": 0.7e5}
    c = stop_pressure(None, cyc)
    assert c["criterion"] == "speed_drop" and "another criterion" in c["decision_rule"]
    c = stop_pressure(None, {**cyc, "strokes_before_slowdown": 5, "strokes_before_slowdown_lo": 4})
    assert (c["strokes_before_slowdown_lo"], c["strokes_before_slowdown"]) == (4, 5)


def test_adiabatic_exergy_beside_the_isothermal_one():
    from pipeline.analysis.validate.decision import closed_exergy_hot_j, closed_exergy_j

    p = np.array([2e5, 5e5])
    iso = closed_exergy_j(p, 2e-3, 1e5)
    np.testing.assert_allclose(closed_exergy_hot_j(p, 2e-3, 1e5, 293.0, 287.0, 1.4,
                                                   t_k=np.full(2, 293.0)), iso)
    hot = closed_exergy_hot_j(p, 2e-3, 1e5, 293.0, 287.0, 1.4)
    assert np.all(hot < iso) and np.all(hot > 0)


def test_speed_fall_is_a_bracket_from_the_strokes_on_either_side():
    from pipeline.analysis.validate.scalars import speed_fall

    strokes = pd.DataFrame({"direction": ["extend", "retract", "extend", "retract"],
                            "peak_v_m_s": [0.34, 0.30, 0.34, 0.25],
                            "p_r_start_pa": [1.3e5, 2.0e5, 3.5e5, 4.2e5],
                            "t_start_s": [0.0, 1.0, 2.0, 3.0]})
    out = speed_fall(strokes, 5e5, 1e5, 0.05)
    assert out["speed_fall_ratio"] == pytest.approx(3.2e5 / 5e5)
    assert out["speed_fall_ratio_lo"] == pytest.approx(2.5e5 / 5e5)
    # strokes before the slowdown: the same bracket in strokes (3 full strokes at speed before
    # the first slower one, the 4th, started; 2 before the last one that kept it started)
    assert (out["strokes_before_slowdown_lo"], out["strokes_before_slowdown"]) == (2, 3)
    never = speed_fall(strokes.assign(peak_v_m_s=0.34), 5e5, 1e5, 0.05)
    assert math.isnan(never["strokes_before_slowdown"])


def test_what_if_rows_of_a_calibration_that_cannot_carry_a_prediction_are_withheld():
    """The what-if table's as-calibrated row is the predicted C_re: when validation withholds
    the prediction (issue 25), the what-if rows of that rig and supply carry no C_re either,
    and the report says 'withheld' with the same reason."""
    from pipeline.analysis.validate.report import withhold
    from pipeline.report.data import Absent, Inputs
    from pipeline.report.tables import whatif_table as report_table

    rows = clean([dict(r) for r in _whatif()])
    assert all(not r["withheld"] and r["c_re"] is not None for r in withhold(rows, ""))
    reason = "calibration residuals 9x their noise"
    held = withhold(rows, reason)
    assert all(r["c_re"] is None and r["c_re_lo"] is None and r["c_re_hi"] is None
               and r["knee_gauge_pa"] is None and r["withheld_reason"] == reason for r in held)
    a = Absent("not given")
    t = report_table(Inputs(inventory=a, kin_runs=a, strokes=a, stick_slip=a, steps=a, knee=a,
                            validation={"whatif": held}, metrics=a))
    assert {row[5].text for row in t.rows} == {"withheld"}
    assert reason in t.note
