"""The omitted-direction score test of a calibration (issue 25 item 4): a rig outside the
calibrated family whose misfit stays below the misfit test (a 3 ms valve delay alone: 1.5x
the noise, its predicted C_re 0/5 covered) is detected from the structure of its residuals
(calibrate.omitted_direction_test, OMITTED_DIRECTIONS) and its predicted C_re withheld
(decision.omitted_rejections, prediction_withheld_reason)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pipeline.analysis.calibrate import (OMITTED_DIRECTIONS, CalibrationParams, calibrate,
                                         omitted_direction_test, omitted_directions_for)
from pipeline.analysis.validate import ValidateParams
from pipeline.analysis.validate.decision import omitted_rejections, prediction_withheld_reason
from pipeline.params import build, load_params

PARAMS = load_params("params.yaml")
DP = build(ValidateParams, PARAMS["validate"], "validate").decision


def _linear_problem(rng, delta, n_blocks=14, per_block=60, block_sd=0.5):
    """A linear least-squares fit without the direction g: measured = J b + g delta + noise
    (white plus one offset per block, the within-stroke correlation of model error); the
    residuals simulated - measured at the fitted b. g lies 70 % (of its norm^2) in J's span,
    its other 30 % mostly constant within a block (as a change of the rig shifts a stroke)."""
    n = n_blocks * per_block
    jac = rng.standard_normal((n, 3))
    q = np.linalg.qr(jac)[0]
    # what the knobs cannot mimic varies from stroke to stroke but is smooth within one
    out = np.repeat(rng.standard_normal(n_blocks), per_block) + 0.3 * rng.standard_normal(n)
    out -= q @ (q.T @ out)
    g = math.sqrt(0.7) * q[:, 0] * math.sqrt(n) + math.sqrt(0.3) * out / np.linalg.norm(out) * math.sqrt(n)
    blocks = np.repeat(np.arange(n_blocks) + 1, per_block)         # strokes 1.. of run 0
    noise = rng.standard_normal(n) + block_sd * np.repeat(rng.standard_normal(n_blocks), per_block)
    meas = g * delta + noise
    r = -(meas - q @ (q.T @ meas))                                 # sim - meas at the fit
    return jac, r, g, blocks


def test_the_score_test_recovers_the_omitted_change_beyond_what_the_knobs_mimic():
    """theta is the change the residuals ask for (the part of g the knobs cannot mimic):
    without removing g's projection on J it would come out at 0.3 x delta."""
    t = omitted_direction_test(*_linear_problem(np.random.default_rng(3), delta=1.5))
    assert t["mimicked"] == pytest.approx(0.7, abs=0.01)
    assert t["theta"] == pytest.approx(1.5, abs=3 * t["se"]) and t["se"] < 0.25
    assert t["dof"] == 14 - 2                                      # blocks - strata (extend, retract)
    assert abs(t["z"]) > 5


def test_the_score_test_s_z_is_a_t_inside_the_family_with_correlated_model_error():
    """delta = 0 with within-block correlated residuals: z by the block sandwich has about the
    spread of a t (1.1 at 12 dof; measured 1.29 with 14 blocks); a white-noise standard error
    gives 7.5 here (58 % of |z| above 4)."""
    rng = np.random.default_rng(11)
    z = np.array([omitted_direction_test(*_linear_problem(rng, 0.0, block_sd=2.0))["z"]
                  for _ in range(300)])
    assert 0.85 < np.std(z) < 1.6, np.std(z)
    assert np.mean(np.abs(z) > 4.0) < 0.03


def test_a_knob_that_already_fits_a_direction_takes_it_off_the_list():
    assert omitted_directions_for(["Cf", "dead_volume_m3"]) == list(OMITTED_DIRECTIONS)
    assert "valve_delay_s" not in omitted_directions_for(["Cf", "valve_delay_s"])
    assert "dead_volume_split" not in omitted_directions_for(["dead_volume_b_m3"])


def _with_omitted(z, dof=8, theta=0.003):
    from types import SimpleNamespace
    return SimpleNamespace(rms_after=0.3, phi=0.3, estimates=[{"identifiable": True}],
                           omitted={"valve_delay_s": {"what": "valve delay", "unit": "s",
                                                      "theta": theta, "z": z, "dof": dof},
                                    "dead_volume_split": {"what": "split", "unit": "",
                                                          "theta": 0.0, "z": 0.3, "dof": dof}})


def test_predicted_c_re_withheld_when_the_residuals_ask_for_an_omitted_change():
    """Bonferroni over the two directions tested: t_8 at 1 - 0.01 / 4 is 3.83; z 27.7 (a 3 ms valve
    delay in the trials) is withheld with its name, estimate and z; 2.3 (the largest inside
    the family in 20 trials) is not."""
    crit = omitted_rejections(_with_omitted(27.7), DP)[0][2]
    assert crit == pytest.approx(3.83, abs=0.01)
    why = prediction_withheld_reason(_with_omitted(27.7), DP)
    assert "valve delay by +3 ms if alone (z = +27.7)" in why and "8 dof" in why and "split" not in why
    assert prediction_withheld_reason(_with_omitted(2.3), DP) == ""
    assert prediction_withheld_reason(_with_omitted(-5.0), DP) != ""      # two-sided
    assert prediction_withheld_reason(_with_omitted(5.0, dof=0), DP) == ""  # untestable
    with pytest.raises(Exception, match="predict_omitted_alpha"):
        dataclasses.replace(DP, predict_omitted_alpha=0.0).check("validate.decision")


@pytest.fixture(scope="module")
def calibrations():
    """Real calibrations (the trial bench's runs, knobs of params.yaml): truth inside the
    family and the same truth with a 2 ms valve delay (9 s runs), and with the delay and a
    supply path 1.2 x against the exhaust paths (18 s runs)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from trials_predicted_cre import emulated_run, out_of_family, truth_model

    from pipeline.analysis.validate.insample import calibration_task
    from pipeline.model.params import model_params

    vp = build(ValidateParams, PARAMS["validate"], "validate")
    cp = dataclasses.replace(vp.calibration, max_duration_s=9.0)
    start = model_params(PARAMS, vp.model_set)
    out = {}
    for tag in ("in", "valve", "valve+supply"):
        rng = np.random.default_rng(12345)
        truth, _ = truth_model(start, list(cp.parameters), rng, cp.static_over_coulomb)
        if tag != "in":
            truth = out_of_family(truth, tag.split("+"), valve_delay_s=0.002)
        # the two-change rig over the shipped calibration's 18 s (8 dof, as raw/'s rigs): at 9 s
        # (2 dof) no score test can reject a change that size
        t_end = 9.0 if tag != "valve+supply" else vp.calibration.max_duration_s
        runs = [emulated_run(truth, PARAMS, ex, t_end, rng) for ex in ("atmosphere", "reservoir")]
        out[tag] = calibrate(*calibration_task(
            start, runs, cp if tag != "valve+supply" else vp.calibration))
    return out


def test_a_valve_delay_below_the_misfit_test_is_caught_and_the_family_passes(calibrations):
    inside, valve = calibrations["in"], calibrations["valve"]
    assert set(inside.omitted) == set(OMITTED_DIRECTIONS)
    assert inside.summary()["omitted_directions"]["valve_delay_s"]["z"] == inside.omitted["valve_delay_s"]["z"]
    assert prediction_withheld_reason(inside, DP) == ""
    assert valve.worst_misfit[1] < DP.predict_max_misfit_over_noise   # the misfit test misses it
    t = valve.omitted["valve_delay_s"]
    assert t["theta"] == pytest.approx(0.002, abs=0.0004)            # the delay, estimated
    assert "valve delay" in prediction_withheld_reason(valve, DP)


def test_the_as_calibrated_interval_holds_the_omitted_changes_the_test_cannot_reject():
    """decision.omitted_allowance: a calibration whose valve-delay test is theta 0 +- se (not
    rejected) publishes a C_re interval that holds the C_re of the model with the delay at
    either end of the range not rejected (theta +- crit x se); its draws alone (no spread here)
    give a point. The knobs' mimicking drift enters: mimic the Cf drift per second of delay."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from test_decision_intervals import FIT, MODEL, OPTS, PS, _cal

    from pipeline.analysis.validate.decision import c_re_from_draws, c_re_sweep, linearize

    se, dof = 3e-4, 8
    cal = dataclasses.replace(_cal({}), omitted={"valve_delay_s": {
        "what": "valve delay", "unit": "s", "step": 1e-3, "theta": 0.0, "se": se, "z": 0.0,
        "dof": dof, "mimic": [0.0, 0.0, 0.0]}})
    lin = linearize(MODEL, cal, PS, DP, FIT, rel_step=OPTS["rel_step"],
                    static_over_coulomb=OPTS["static_over_coulomb"])
    pred = c_re_from_draws(cal, PS, DP, FIT, **OPTS, lin=lin)
    crit = omitted_rejections(dataclasses.replace(cal, omitted={"v": {**cal.omitted[
        "valve_delay_s"], "z": 1e9}}), DP)[0][2]
    point = pred["c_re"]
    end = c_re_sweep(MODEL.replace(valve_delay_s=MODEL.valve_delay_s + crit * se), PS, DP, FIT,
                     "om")["c_re"]
    assert abs(end - point) > 1e-4                      # the delay moves C_re
    assert pred["c_re_lo"] - 2e-5 <= end <= pred["c_re_hi"] + 2e-5, (pred, end)
    assert pred["c_re_hi"] - pred["c_re_lo"] > 1.5 * abs(end - point)    # both ends
    assert pred["omitted_allowance_lo"] < 0 < pred["omitted_allowance_hi"]
    assert "omitted changes the score test cannot reject" in pred["interval_reason"]
    # the knobs' drift: a Cf that mimics the delay moves the truth's C_re the other way too
    drift = dataclasses.replace(cal, omitted={"valve_delay_s": {
        **cal.omitted["valve_delay_s"], "mimic": [-50.0, 0.0, 0.0]}})
    assert c_re_from_draws(drift, PS, DP, FIT, **OPTS, lin=lin)["omitted_allowance_hi"] != \
        pytest.approx(pred["omitted_allowance_hi"], rel=0.05)


def _two_directions(rng, d1, d2, n_blocks=16, per_block=50):
    """A linear fit (3 knobs) without two directions g1, g2 that overlap each other outside
    the knobs' span (as a valve delay and a supply path that is too wide both move the stroke
    starts): measured = g1 d1 + g2 d2 + noise, residuals simulated - measured at the fit."""
    n = n_blocks * per_block
    q = np.linalg.qr(rng.standard_normal((n, 3)))[0]
    a, b = (np.repeat(rng.standard_normal(n_blocks), per_block) + 0.3 * rng.standard_normal(n)
            for _ in range(2))
    g1 = a + 0.5 * q[:, 0] * math.sqrt(n)
    g2 = 0.8 * a + 0.6 * b + 0.4 * q[:, 1] * math.sqrt(n)
    blocks = np.repeat(np.arange(n_blocks) + 1, per_block)
    meas = g1 * d1 + g2 * d2 + 0.5 * rng.standard_normal(n)
    r = -(meas - q @ (q.T @ meas))
    return q * 3.0, r, np.column_stack([g1, g2]), blocks


def test_two_omitted_changes_estimated_together_are_told_apart():
    """Each direction alone takes on the other's effect (g1 tested alone reads d1 + 0.8 d2 of
    their shared part); together both come out: calibrate.omitted_joint_estimate. With one
    column it is the one-direction test (theta and se to round-off)."""
    from pipeline.analysis.calibrate import omitted_joint_estimate
    jac, r, gs, blocks = _two_directions(np.random.default_rng(5), 1.0, -2.0)
    alone = omitted_direction_test(jac, r, gs[:, 0], blocks)
    assert alone["theta"] < 0                                   # the wrong sign: d1 is +1
    joint = omitted_joint_estimate(jac, r, gs, blocks)
    for est, se, truth in zip(joint["theta"], joint["se"], (1.0, -2.0)):
        assert abs(est - truth) < max(4 * se, 0.05) and se < 0.2, joint
    assert joint["dof"] == alone["dof"] == 16 - 2
    one = omitted_joint_estimate(jac, r, gs[:, :1], blocks)
    assert one["theta"][0] == pytest.approx(alone["theta"], rel=1e-9)
    assert one["se"][0] == pytest.approx(alone["se"], rel=1e-9)
    # collinear columns are not told apart: no estimate rather than an arbitrary split
    same = omitted_joint_estimate(jac, r, np.column_stack([gs[:, 0], 2 * gs[:, 0]]), blocks)
    assert all(math.isnan(v) for v in same["theta"])


def test_a_valve_delay_with_a_wider_supply_path_is_named_with_its_sign(calibrations):
    """raw/'s emulated rig in small: a 2 ms valve delay and a supply path 1.2 x against the
    exhaust paths (Cf scales all paths alike). The valve-delay test alone reads the delay with
    the wrong sign (-1.26 ms: the supply path's effect on the stroke starts taken for a
    delay); the supply direction (OMITTED_DIRECTIONS "supply_area_ratio") rejects, and the
    joint estimate has the delay's sign and is 4x closer (+1.34 ms: linearized at a
    calibration that misfits 4x); the reason says both."""
    both = calibrations["valve+supply"]
    t = both.omitted["valve_delay_s"]
    assert t["theta"] < 0                                        # alone: the wrong sign
    assert t["theta_joint"] == pytest.approx(0.002, abs=0.00075)
    assert both.omitted["supply_area_ratio"]["theta_joint"] > 0.05
    assert "supply_area_ratio" in {n for n, *_ in omitted_rejections(both, DP)}
    why = prediction_withheld_reason(both, DP)
    assert "estimated together" in why and "supply path" in why
    inside = calibrations["in"]
    for name, t in inside.omitted.items():                     # inside the family: near 0
        assert abs(t["theta_joint"]) < 5 * t["se_joint"] + 1e-12, (name, t)
