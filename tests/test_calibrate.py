"""Calibration (pipeline/analysis/calibrate.py): recovery of known parameters from emulated
data generated with them, unidentifiable parameters reported as such, the covariance, knobs."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis.calibrate import (CalibrationParams, apply_knobs, calibrate,
                                         calibration_run, choose_interval_method, covariance,
                                         fewest_strokes_per_stratum, knob_value,
                                         sandwich_covariance)
from pipeline.analysis.validate import spec_for_run
from pipeline.errors import AnalysisError, ParamsError
from pipeline.model.emulate import SensorParams, measure
from pipeline.model.params import model_params
from pipeline.model.scenarios import scenario_specs
from pipeline.model.simulate import simulate
from pipeline.params import build, load_params

PARAMS = load_params("params.yaml")
START = model_params(PARAMS, "paper-figures")
TRUTH_KNOBS = {"Cf": 0.55, "hose_volume_r_m3": 4.0e-4, "dead_volume_m3": 2.0e-5,
               "coulomb_extend_n": 15.0, "B_kg_s": 20.0}


def emulated_runs(model, rng, t_end_s=12.0, fs_fit=50.0, sensor=SensorParams()):
    spec = dataclasses.replace(scenario_specs(PARAMS, "cyclic-reservoir")[0], t_end_s=t_end_s,
                               sample_rate_hz=200.0)
    sim = simulate(model, spec)
    samples = pd.DataFrame({"t_s": sim.t_s, **measure(sim, sensor, rng)})
    meta = {**sim.meta, "source": "emulated", "run_id": "emu_cal"}
    return [calibration_run(meta, samples, spec_for_run(meta, samples), fs_fit)]


@pytest.fixture(scope="module")
def recovery():
    truth = apply_knobs(START, TRUTH_KNOBS)
    runs = emulated_runs(truth, np.random.default_rng(20261213))
    cp = build(CalibrationParams, {
        "parameters": {
            "Cf": {"min": 0.3, "max": 1.0, "initial": 0.65},
            "hose_volume_r_m3": {"min": 0.0, "max": 2.0e-3, "initial": 2.0e-4},
            "dead_volume_m3": {"min": 2.0e-6, "max": 1.0e-4, "initial": 3.0e-5},
            "coulomb_extend_n": {"min": 0.0, "max": 100.0, "initial": 5.0},
            "B_kg_s": {"min": 0.0, "max": 200.0, "initial": 50.0},
            # the Stribeck velocity: little information in this run
            "stribeck_velocity_m_s": {"min": 0.005, "max": 0.1, "initial": 0.02},
        },
        "channels": ["x_m", "p_r_pa"], "max_nfev": 200}, "validate.calibration")
    return calibrate(START, runs, cp)


def test_calibration_recovers_identifiable_parameters_within_10_percent(recovery):
    est = {e["name"]: e for e in recovery.estimates}
    assert recovery.success, recovery.message
    assert recovery.synthetic is True
    for name, truth in TRUTH_KNOBS.items():
        e = est[name]
        assert e["identifiable"], (name, e)
        assert abs(e["value"] - truth) <= 0.10 * truth, (name, e["value"], truth)
    # the fit is down to the sensor noise: rms of scaled residuals (x 0.2 mm / 1 mm, p 300 Pa /
    # 5 kPa, half of the points each) against its start
    assert recovery.rms_after < 0.2 < recovery.rms_before
    assert recovery.model.reservoir_volume_m3 == pytest.approx(
        START.Vr_m3 + est["hose_volume_r_m3"]["value"])


def test_calibration_reports_its_misfit_over_the_noise_per_run_and_channel(recovery):
    """Inside the family the residuals are the sensor noise: every run channel's rms over its
    sample-to-sample noise is about 1 (issue 25: the misfit test of a predicted C_re)."""
    assert set(recovery.misfit_over_noise) == {"emu_cal:x_m", "emu_cal:p_r_pa"}
    assert all(0.9 < v < 1.3 for v in recovery.misfit_over_noise.values()), recovery.misfit_over_noise
    s = recovery.summary()
    assert s["misfit_over_noise_max"] == max(recovery.misfit_over_noise.values())
    assert s["misfit_over_noise_worst"] in recovery.misfit_over_noise


def test_misfit_over_noise_is_one_for_noise_and_large_where_the_model_misses():
    from pipeline.analysis.calibrate import misfit_over_noise

    rng = np.random.default_rng(5)
    white = rng.standard_normal(4000)
    assert misfit_over_noise([white]) == pytest.approx(1.0, abs=0.05)
    ar = np.empty(4000)                  # AR(1) sensor noise, phi 0.6: 1 / sqrt(1 - phi)
    ar[0] = white[0]
    for i in range(1, ar.size):
        ar[i] = 0.6 * ar[i - 1] + 0.8 * white[i]
    assert misfit_over_noise([ar]) == pytest.approx(1 / np.sqrt(0.4), rel=0.06)
    # a misfit smooth at the sampling rate, 4x the noise: the differences do not see it
    miss = white + 4.0 * np.sin(np.arange(4000) / 40.0)
    assert misfit_over_noise([miss]) > 3.0
    assert misfit_over_noise([white[:5], white[5:]]) == pytest.approx(misfit_over_noise(
        [white[:5], white[5:]]))
    assert np.isnan(misfit_over_noise([white[:2]]))


def test_calibration_reports_unidentifiable_parameters_as_such(recovery):
    est = {e["name"]: e for e in recovery.estimates}
    s = est["stribeck_velocity_m_s"]
    # it only shapes the friction at |v| < a few cm/s, seen during a few ms per stroke
    assert not s["identifiable"] and "not identifiable" in s["reason"]
    assert s["hi"] - s["value"] > 0.10 * s["value"]          # a wide interval, not a number
    # hose and dead volume both set how fast the reservoir fills: strongly correlated, reported
    r = recovery.correlation["hose_volume_r_m3"]["dead_volume_m3"]
    assert abs(r) > 0.9
    assert recovery.correlation["Cf"]["Cf"] == pytest.approx(1.0)


def test_covariance_exact_for_a_linear_model_and_infinite_for_no_information():
    rng = np.random.default_rng(7)
    jac = rng.normal(size=(50, 3))
    ranges = np.array([1.0, 10.0, 0.01])
    cov = covariance(jac, rss=94.0, dof=47, ranges=ranges)
    np.testing.assert_allclose(cov, 2.0 * np.linalg.inv(jac.T @ jac), rtol=1e-10)
    jac[:, 2] = 0.0                               # parameter 3 has no effect at all
    cov = covariance(jac, rss=94.0, dof=47, ranges=ranges)
    assert cov[2, 2] == np.inf and np.isnan(cov[0, 2])
    np.testing.assert_allclose(cov[:2, :2], 2.0 * np.linalg.inv(jac[:, :2].T @ jac[:, :2]),
                               rtol=1e-10)


def test_knobs_expand_and_read_back():
    m = apply_knobs(START, {"dead_volume_m3": 2.5e-5, "exhaust_asymmetry": 0.9,
                            "coulomb_extend_n": 10.0, "coulomb_retract_n": 20.0},
                    static_over_coulomb=1.5)
    assert m.dead_volume_a_m3 == m.dead_volume_b_m3 == 2.5e-5
    assert m.exhaust_Av_b_m2 == START.exhaust_area_m2("b")
    assert m.exhaust_Av_a_m2 == pytest.approx(0.9 * START.exhaust_area_m2("b"))
    assert (m.static_extend_n, m.static_retract_n) == (15.0, 30.0)
    assert knob_value(m, "exhaust_asymmetry") == pytest.approx(0.9)
    assert knob_value(m, "dead_volume_m3") == 2.5e-5
    with pytest.raises(ParamsError, match="coulomb_extend_n = -1.0 must be zero or positive"):
        apply_knobs(START, {"coulomb_extend_n": -1.0})


def test_calibration_parameter_errors():
    with pytest.raises(ParamsError, match=r"parameters.wheel_m: not a model parameter"):
        build(CalibrationParams, {"parameters": {"wheel_m": {"min": 0, "max": 1}}}, "validate.calibration")
    with pytest.raises(ParamsError, match=r"parameters.Cf: bounds \[1.0, 0.5\]"):
        build(CalibrationParams, {"parameters": {"Cf": {"min": 1.0, "max": 0.5}}}, "validate.calibration")
    with pytest.raises(ParamsError, match=r"Cf.initial = 2.0 lies outside"):
        build(CalibrationParams, {"parameters": {"Cf": {"min": 0.1, "max": 1.0, "initial": 2.0}}},
              "validate.calibration")
    with pytest.raises(ParamsError, match="channels"):
        build(CalibrationParams, {"channels": ["v_m_s"]}, "validate.calibration")
    with pytest.raises(AnalysisError, match="no parameters to fit"):
        calibrate(START, [], CalibrationParams())
    with pytest.raises(AnalysisError, match="no experiment runs"):
        calibrate(START, [], build(CalibrationParams, {"parameters": {"Cf": {"min": 0.3, "max": 1}}}, "c"))


def test_block_bootstrap_spread_follows_correlated_residuals_not_their_number():
    """A linear model whose errors share an offset per stroke: the block bootstrap's spread of
    the estimate matches the exact one (within 25 %), where s^2 (J'J)^-1 of independent points
    is several times too narrow; blocks are resampled within their direction."""
    from pipeline.analysis.calibrate import block_bootstrap

    rng = np.random.default_rng(5)
    n_blocks, per = 40, 50
    stroke = np.repeat(np.arange(1, n_blocks + 1), per)            # block ids (one run)
    jac = np.column_stack([1.0 + 0.1 * rng.normal(size=stroke.size),
                           np.repeat(rng.normal(size=n_blocks), per)])
    cov_e = np.kron(np.eye(n_blocks), np.ones((per, per))) + 0.01 * np.eye(stroke.size)
    h = np.linalg.solve(jac.T @ jac, jac.T)
    exact = np.sqrt(np.diag(h @ cov_e @ h.T))
    e = np.repeat(rng.normal(size=n_blocks), per) + 0.1 * rng.normal(size=stroke.size)
    r = e - jac @ (h @ e)                                           # residuals at the LS fit
    draws = block_bootstrap(jac, r, stroke, np.ones(2), 2000, np.random.default_rng(1))
    boot = draws.std(axis=0)
    naive = np.sqrt(np.diag(r @ r / (r.size - 2) * np.linalg.inv(jac.T @ jac)))
    np.testing.assert_allclose(boot, exact, rtol=0.25)
    assert np.all(naive < 0.35 * exact)
    assert abs(draws.mean(axis=0)).max() < 0.2 * exact.max()        # centred on the estimate


def test_not_identifiable_knobs_get_their_bounds_as_interval(recovery):
    for e in recovery.estimates:
        if not e["identifiable"]:
            assert (e["lo"], e["hi"]) == (e["min"], e["max"]) and "the bounds" in e["reason"]
    # a 12 s run has 2 strokes per direction: `auto` takes the sandwich, and its draws (for
    # C_re) are the normal of the reported covariance
    assert recovery.interval_method == "sandwich" and recovery.fewest_strokes_per_stratum == 2
    assert recovery.summary()["interval_method_setting"] == "auto"
    assert recovery.draws.shape == (1000, 6)
    for j, e in enumerate(recovery.estimates):
        if e["identifiable"]:
            d = recovery.draws[:, j]
            assert abs(d.mean() - e["value"]) < 0.15 * e["stderr"], e["name"]
            assert d.std() == pytest.approx(e["stderr"], rel=0.1), e["name"]
            assert e["hi"] - e["lo"] == pytest.approx(2 * 1.96 * e["stderr"], rel=0.01)


def test_interval_method_rule_takes_the_bootstrap_only_with_enough_strokes():
    # block ids as residual_blocks makes them: run x 100000 + stroke; stroke 0 = rest, odd =
    # extending, even = retracting
    one_run = np.array([0, 1, 2, 3, 4, 5, 1, 2])                  # 3 extending, 2 retracting
    assert fewest_strokes_per_stratum(one_run) == 2
    two_runs = np.concatenate([np.arange(0, 25), 100000 + np.arange(0, 22)])
    assert fewest_strokes_per_stratum(two_runs) == 10              # run 2: strokes 1..21
    assert fewest_strokes_per_stratum(np.array([0, 0, 100000])) == 0
    assert choose_interval_method("auto", 2, 10) == "sandwich"
    assert choose_interval_method("auto", 9, 10) == "sandwich"
    assert choose_interval_method("auto", 10, 10) == "block_bootstrap"
    for m in ("covariance", "block_bootstrap", "sandwich"):
        assert choose_interval_method(m, 2, 10) == m
    with pytest.raises(ParamsError, match="interval_method = 'profile'"):
        build(CalibrationParams, {"interval_method": "profile"}, "validate.calibration")


def test_sandwich_covariance_follows_each_channels_noise_where_pooled_s2_does_not():
    """Two channels with their own noise (position 0.2, pressure 0.06 in scaled units, as the
    rig's sensors), parameter 1 seen mostly by the noisy channel, parameter 2 by the quiet one: the
    sandwich matches the exact covariance of the least-squares estimate, s^2 (J'J)^-1 with one
    pooled s^2 is too narrow for parameter 1 and too wide for parameter 2."""
    rng = np.random.default_rng(11)
    n = 3000
    sd = np.r_[np.full(n, 0.2), np.full(n, 0.06)]
    jac = np.column_stack([np.r_[rng.normal(size=n), 0.3 * rng.normal(size=n)],
                           np.r_[np.zeros(n), rng.normal(size=n)]])
    h = np.linalg.solve(jac.T @ jac, jac.T)
    exact = np.sqrt(np.diag((h * sd[None, :] ** 2) @ h.T))
    e = sd * rng.normal(size=2 * n)
    r = e - jac @ (h @ e)
    cov, cov_finite = sandwich_covariance(jac, r, np.array([1.0, 5.0]))
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), exact, rtol=0.05)
    np.testing.assert_allclose(cov, cov_finite)
    pooled = np.sqrt(np.diag(covariance(jac, float(r @ r), r.size - 2, np.ones(2))))
    assert pooled[0] < 0.8 * exact[0] and pooled[1] > 1.2 * exact[1]
    jac[:, 1] = 0.0                                   # no information on parameter 2
    cov, cov_finite = sandwich_covariance(jac, r, np.ones(2))
    assert cov[1, 1] == np.inf and np.isnan(cov[0, 1]) and cov_finite[1, 1] == 0.0


def test_calibration_interval_widens_with_the_sensor_noise():
    """The same run, calibrated on two knobs with the rig's noise and with 4 x that noise:
    every half-width grows about 4-fold (the interval comes from the data's noise)."""
    truth = apply_knobs(START, {"Cf": 0.55, "coulomb_extend_n": 15.0})
    cp = build(CalibrationParams, {
        "parameters": {"Cf": {"min": 0.3, "max": 1.0, "initial": 0.6},
                       "coulomb_extend_n": {"min": 0.0, "max": 100.0, "initial": 12.0}},
        "channels": ["x_m", "p_r_pa"], "max_nfev": 40}, "validate.calibration")
    quiet, loud = SensorParams(), SensorParams(position_noise_m=0.8e-3, pressure_noise_pa=1200.0)
    half = []
    for sensor in (quiet, loud):
        res = calibrate(START, emulated_runs(truth, np.random.default_rng(3), t_end_s=7.0,
                                             sensor=sensor), cp)
        assert res.success and res.interval_method == "sandwich"
        half.append(np.array([e["hi"] - e["lo"] for e in res.estimates]) / 2)
    ratio = half[1] / half[0]
    assert np.all((ratio > 2.5) & (ratio < 6.0)), ratio


def test_a_jacobian_step_the_simulator_refuses_falls_back_to_one_side(monkeypatch):
    """The simulator fails (ModelError, as a chattering piston does) for B more than 1 kg/s
    above the optimum: the covariance's Jacobian (step 2 kg/s) takes the one-sided difference
    there instead of raising, and the interval is the same as with both sides (to 10 %)."""
    import pipeline.analysis.calibrate as cal
    from pipeline.errors import ModelError

    truth = apply_knobs(START, {"Cf": 0.55, "B_kg_s": 20.0})
    runs = emulated_runs(truth, np.random.default_rng(4), t_end_s=7.0)
    cp = build(CalibrationParams, {
        "parameters": {"Cf": {"min": 0.3, "max": 1.0, "initial": 0.6},
                       "B_kg_s": {"min": 0.0, "max": 200.0, "initial": 19.0}},
        "channels": ["x_m", "p_r_pa"], "max_nfev": 40, "jacobian_rel_step": 1.0e-2},
        "validate.calibration")
    both = calibrate(START, runs, cp)
    b_opt = both.estimates[1]["value"]
    real = cal.simulate

    def fragile(model, spec, **kw):
        if model.B_kg_s > b_opt + 1.0:
            raise ModelError("more than 10000 mode changes; the piston chatters")
        return real(model, spec, **kw)

    monkeypatch.setattr(cal, "simulate", fragile)
    # started at the optimum, so that only the Jacobian's step reaches the failing region
    at_opt = dataclasses.replace(cp, parameters={
        e["name"]: dataclasses.replace(cp.parameters[e["name"]], initial=e["value"])
        for e in both.estimates})
    one = calibrate(START, runs, at_opt)
    assert one.success and one.estimates[1]["value"] == pytest.approx(b_opt, abs=0.05)
    for e1, e2 in zip(one.estimates, both.estimates):
        assert e1["identifiable"] and e1["stderr"] == pytest.approx(e2["stderr"], rel=0.1)


# --- issue 23: a calibration whose path is the same on every machine ------------------------

def test_fsum_dot_is_exactly_rounded_whatever_the_order():
    from pipeline.analysis.calibrate import fsum_dot

    a = np.array([1e16, 1.0, -1e16, 3.0])
    ones = np.ones(4)
    assert fsum_dot(a, ones) == 4.0 == fsum_dot(a[::-1], ones)   # a BLAS dot gives 3 (or 0)
    rng = np.random.default_rng(5)
    x, y = rng.normal(size=5000) * 10.0 ** rng.integers(-8, 8, 5000), rng.normal(size=5000)
    perm = rng.permutation(5000)
    assert fsum_dot(x, y) == fsum_dot(x[perm], y[perm])


def test_fixed_order_lm_finds_the_bounded_least_squares_optimum():
    from scipy.optimize import lsq_linear

    from pipeline.analysis.calibrate import fixed_order_lm

    rng = np.random.default_rng(3)
    a = rng.normal(size=(200, 4)) * [1.0, 10.0, 0.1, 3.0]
    u_true = np.array([0.3, 1.4, 0.6, -0.2])             # two outside [0, 1]
    b = a @ u_true + rng.normal(scale=1e-3, size=200)
    res = fixed_order_lm(lambda u: a @ u - b, np.full(4, 0.5), diff_step=1e-6, xtol=1e-10,
                         max_nfev=400)
    want = lsq_linear(a, b, bounds=(0.0, 1.0), tol=1e-12).x
    assert res.success, res.message
    np.testing.assert_allclose(res.u, want, atol=1e-6)
    assert res.u[1] == 1.0 and res.u[3] == 0.0            # held at the bounds, not beyond


def test_a_knob_of_1e_5_is_fitted_on_the_scale_of_its_bounds():
    """dead_volume_m3 (2e-5 m3) alone: its finite-difference step is diff_step x its bound
    range; on raw values (a step of 1e-3 m3, beyond the bounds) the fit cannot find it."""
    truth = apply_knobs(START, {"dead_volume_m3": 2.0e-5})
    runs = emulated_runs(truth, np.random.default_rng(11), t_end_s=6.0, sensor=SensorParams(
        position_noise_m=0.0, pressure_noise_pa=0.0))
    cp = build(CalibrationParams, {
        "parameters": {"dead_volume_m3": {"min": 2.0e-6, "max": 1.5e-4, "initial": 6.0e-5}},
        "channels": ["x_m", "p_r_pa"], "max_nfev": 40}, "validate.calibration")
    res = calibrate(START, runs, cp)
    assert res.success, res.message
    assert res.estimates[0]["value"] == pytest.approx(2.0e-5, rel=0.02)
    assert res.model.rtol == START.rtol        # solver_rtol is the fit's, not the result's


def test_the_interval_linear_algebra_is_lapack_free_and_agrees_with_numpy():
    from pipeline.analysis.calibrate import gram, jacobi_eigh, normal_draws, small_matmul

    rng = np.random.default_rng(8)
    a = rng.normal(size=(300, 5)) * [1.0, 30.0, 1e-3, 2.0, 1.0]
    c = a.T @ a
    np.testing.assert_allclose(gram(a, a), c, rtol=1e-13)
    w, v = jacobi_eigh(c)
    np.testing.assert_allclose(w, np.linalg.eigh(c)[0], rtol=1e-9)
    np.testing.assert_allclose(small_matmul(v * w, v.T), c, rtol=1e-10, atol=1e-10 * w.max())
    assert np.all(v[np.argmax(np.abs(v), axis=0), range(5)] > 0)      # a fixed sign
    d = normal_draws(np.random.default_rng(1), np.ones(5), np.linalg.inv(c), 4000)
    np.testing.assert_allclose(np.cov(d.T), np.linalg.inv(c), atol=0.1 * np.abs(np.linalg.inv(c)).max())
    assert np.array_equal(d, normal_draws(np.random.default_rng(1), np.ones(5),
                                          np.linalg.inv(c), 4000))


def test_fixed_order_lm_with_an_analytic_jacobian_and_no_bounds():
    """lm.fixed_order_lm as the step fits use it: analytic Jacobian (its calls not counted in
    nfev), no bounds (+-inf), convergence on each parameter's scale."""
    from pipeline.analysis.lm import fixed_order_lm

    t = np.linspace(0.0, 2.0, 400)
    y = 3.0 * np.exp(-t / 0.4) - 0.5
    calls = {"f": 0, "j": 0}

    def f(p):
        calls["f"] += 1
        return p[0] * np.exp(-t / p[1]) + p[2] - y

    def jac(p):
        calls["j"] += 1
        e = np.exp(-t / p[1])
        return np.stack([e, p[0] * e * t / p[1] ** 2, np.ones_like(t)], axis=1)

    res = fixed_order_lm(f, np.array([1.0, 1.0, 0.0]), jac=jac, diff_step=0.0, xtol=1e-12,
                         max_nfev=200, lower=-np.inf, upper=np.inf, scale=[1.0, 0.1, 1.0])
    assert res.success, res.message
    np.testing.assert_allclose(res.u, [3.0, 0.4, -0.5], rtol=1e-9)
    assert calls["j"] > 0 and res.nfev == calls["f"]
