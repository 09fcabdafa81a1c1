"""FOPDT step fits: exact on noiseless data, bounded and covering on seeded noisy data."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from pipeline.analysis import stepfit as sf
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build

PARAMS = sf.StepFitParams()
TRUTH = dict(x0_m=0.002, k_m=0.30, theta_s=0.03, tau_s=0.20)
TAU_C = TRUTH["theta_s"] + TRUTH["tau_s"]
SIGMA_X_M = 2e-4   # the rig's position noise, m rms (params.yaml emulate sensor block)
X_STEP_M = 0.35 / 6000   # ... and its quantization: 0.35 m full scale over 6000 ADC counts


def synthetic_step(rng, fs_hz, phi=0.0, sigma_m=SIGMA_X_M, t_end_s=2.0, pre_s=0.1, **truth):
    """(t_s, noisy x_m, true x_m): FOPDT truth plus stationary AR(1) noise (phi=0: white),
    quantized like the rig's position channel."""
    tr = {**TRUTH, **truth}
    t = np.arange(-pre_s, t_end_s, 1.0 / fs_hz)
    x = sf.fopdt(t, tr["x0_m"], tr["k_m"], tr["theta_s"], tr["tau_s"])
    if phi:
        e = rng.normal(0.0, sigma_m * math.sqrt(1 - phi ** 2), t.size)
        zi = np.array([phi * rng.normal(0.0, sigma_m)])
        noise = signal.lfilter([1.0], [1.0, -phi], e, zi=zi)[0]
    else:
        noise = rng.normal(0.0, sigma_m, t.size)
    return t, np.round((x + noise) / X_STEP_M) * X_STEP_M, x


def test_fopdt_exact_values():
    t = np.array([-1.0, 0.0, 0.03, 0.23, 10.0])
    x = sf.fopdt(t, 0.002, 0.30, 0.03, 0.20)
    assert x[0] == x[1] == x[2] == 0.002
    assert x[3] == pytest.approx(0.002 + 0.30 * (1 - math.exp(-1)), rel=1e-12)
    assert x[4] == pytest.approx(0.302, rel=1e-12)
    assert sf.t63_from_fopdt(0.03, 0.20) == pytest.approx(0.23)


def test_jacobian_matches_finite_differences():
    t = np.linspace(0.05, 1.5, 50)   # away from the kink at theta
    p = np.array([0.002, 0.30, 0.03, 0.20])
    jac = sf.fopdt_jacobian(t, *p)
    for i in range(4):
        h = 1e-7 * max(abs(p[i]), 1e-3)
        dp = np.zeros(4)
        dp[i] = h
        num = (sf.fopdt(t, *(p + dp)) - sf.fopdt(t, *(p - dp))) / (2 * h)
        np.testing.assert_allclose(jac[:, i], num, rtol=1e-5, atol=1e-9)


def test_find_step_time_and_missing_edge():
    t = np.arange(10) * 0.01
    valve = np.array([0, 0, 0, 1, 1, 1, 0, 1, 1, 1], dtype=np.int8)
    assert sf.find_step_time(t, valve) == pytest.approx(0.03)
    with pytest.raises(AnalysisError, match="no 0 -> 1 edge"):
        sf.find_step_time(t, np.ones(10, dtype=np.int8))


def test_model_free_t63_exact_on_ramp():
    t = np.linspace(0.0, 2.0, 201)
    x = np.clip(t, 0.0, 1.0)          # reaches 0.632 at t = 0.632, linear between samples
    assert sf.model_free_t63(t, x, 0.0, 0.0, 1.0) == pytest.approx(1 - math.exp(-1), abs=1e-12)
    assert math.isnan(sf.model_free_t63(t, x * 0.5, 0.0, 0.0, 1.0))


def test_guess_close_on_noiseless_data():
    t, _, x = synthetic_step(np.random.default_rng(0), 1000.0)
    g = sf.guess(t, x, 0.0)
    assert g["x0"] == pytest.approx(TRUTH["x0_m"], abs=1e-9)
    assert g["k"] == pytest.approx(TRUTH["k_m"], rel=1e-3)
    assert g["theta"] + g["tau"] == pytest.approx(TAU_C, rel=0.01)
    assert g["tau"] == pytest.approx(TRUTH["tau_s"], rel=0.05)


def test_lmfit_model_guess():
    t, _, x = synthetic_step(np.random.default_rng(0), 1000.0)
    model = sf.FopdtModel()
    pars = model.guess(x, t_s=t, t_step_s=0.0)
    res = model.fit(x, pars, t_s=t, t_step_s=0.0)
    assert res.params["tau"].value == pytest.approx(TRUTH["tau_s"], rel=1e-6)


def test_noiseless_fit_is_exact():
    t, _, x = synthetic_step(np.random.default_rng(0), 1000.0)
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=0.30)
    assert f.status == sf.STATUS_OK, f.reason
    assert f.tau_s == pytest.approx(TRUTH["tau_s"], rel=1e-7)
    assert f.theta_s == pytest.approx(TRUTH["theta_s"], rel=1e-6)
    assert f.k_m == pytest.approx(TRUTH["k_m"], rel=1e-9)
    assert f.tau_c_s == pytest.approx(TAU_C, rel=1e-7)
    assert f.r2 == pytest.approx(1.0, abs=1e-12)
    assert f.t63_s == pytest.approx(TAU_C, abs=1e-4)   # interpolation between 1 ms samples


@pytest.mark.parametrize("fs_hz", [100.0, 1000.0])
@pytest.mark.parametrize("phi", [0.0, 0.98])
def test_tau_c_accuracy_and_coverage_200_trials(fs_hz, phi):
    """tau_c within 2 % in every trial; the 95 % interval covers the truth >= 90 % of 200."""
    rng = np.random.default_rng(1000 + int(fs_hz) + int(phi * 100))
    n, covered, covered_nominal, worst = 200, 0, 0, 0.0
    q = 1.959964
    for _ in range(n):
        t, x, _ = synthetic_step(rng, fs_hz, phi)
        f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=0.30)
        assert f.status == sf.STATUS_OK, f.reason
        worst = max(worst, abs(f.tau_c_s - TAU_C) / TAU_C)
        covered += f.tau_c_lo_s <= TAU_C <= f.tau_c_hi_s
        covered_nominal += abs(f.tau_c_s - TAU_C) <= q * f.se_tau_c_nominal_s
    assert worst < 0.02
    assert covered / n >= 0.90
    if phi:
        # the white-noise (lmfit) standard error would have failed: that is the point
        assert covered_nominal / n < 0.5
        assert f.phi > 0.85 and f.inflation > 2
    else:
        assert abs(f.phi) < 0.2 and f.inflation == pytest.approx(1.0, abs=0.05)


def test_stalled_run_is_flagged():
    t = np.arange(-0.1, 2.0, 1e-3)
    x = sf.fopdt(t, 0.0, 0.15, 0.03, 0.2)     # stops at half of a 0.30 m stroke
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=0.30)
    assert f.status == sf.STATUS_STALLED
    assert "below 0.9 of stroke" in f.reason


def test_record_ending_while_moving_is_incomplete():
    t = np.arange(-0.1, 0.3, 1e-3)             # cut at 1.35 tau: still moving at 0.3 m/s
    x = sf.fopdt(t, 0.0, 0.30, 0.03, 0.2)
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=0.30)
    assert f.status == sf.STATUS_INCOMPLETE
    assert "still moving" in f.reason


def test_fit_at_bound_is_a_failure_with_reason():
    t, x, _ = synthetic_step(np.random.default_rng(3), 1000.0)
    p = build(sf.StepFitParams, {"tau_max_s": 0.05}, "fit.step")
    f = sf.fit_step(t, x, 0.0, p, stroke_m=0.30)
    assert f.status == sf.STATUS_FIT_FAILED
    assert "bound of tau" in f.reason


def test_t63_disagreement_is_flagged():
    t = np.arange(-0.1, 2.0, 1e-3)
    x = np.clip((t - 0.02) / 0.6, 0, 1) * 0.30   # constant-speed stroke: not first order
    p = build(sf.StepFitParams, {"t63_tolerance_s": 0.0, "t63_tolerance_rel": 0.001,
                                 "r2_min": 0.0}, "fit.step")
    f = sf.fit_step(t, x, 0.0, p, stroke_m=0.30)
    assert f.status == sf.STATUS_T63_DISAGREES
    assert f.t63_s == pytest.approx(0.02 + 0.6 * (1 - math.exp(-1)), abs=1e-6)
    assert "differ by" in f.reason


def test_too_few_samples():
    t = np.arange(-0.05, 0.01, 1e-3)
    f = sf.fit_step(t, np.zeros_like(t), 0.0, PARAMS)
    assert f.status == sf.STATUS_NO_DATA and "samples after the step" in f.reason


def test_shape_mismatch_raises():
    with pytest.raises(AnalysisError, match="one length"):
        sf.fit_step(np.zeros(5), np.zeros(4), 0.0, PARAMS)


@pytest.mark.parametrize("key,value,match", [
    ("confidence", 1.5, "confidence"),
    ("tau_min_s", 0.0, "tau_min_s"),
    ("reach_fraction", 0.0, "reach_fraction"),
    ("window_s", -1.0, "window_s"),
])
def test_params_are_validated(key, value, match):
    with pytest.raises(ParamsError, match=match):
        build(sf.StepFitParams, {key: value}, "fit.step")


def test_ar1_meat_matches_dense_matrix():
    rng = np.random.default_rng(5)
    jac = rng.normal(size=(60, 4))
    for phi in (0.0, 0.5, 0.98):
        idx = np.arange(60)
        r = phi ** np.abs(idx[:, None] - idx[None, :])
        np.testing.assert_allclose(sf.ar1_meat(jac, phi), jac.T @ r @ jac, rtol=1e-12, atol=1e-12)


def test_ar1_plus_white_recovers_phi_through_white_noise():
    """AR(1) phi = 0.95 plus white noise of equal innovation size: the lag-1 estimate is pulled
    down, rho(2)/rho(1) is not."""
    rng = np.random.default_rng(6)
    n = 20000
    ar = signal.lfilter([1.0], [1.0, -0.95], rng.normal(size=n))
    white = rng.normal(scale=np.std(ar) * 0.3, size=n)
    r = ar + white
    phi, c = sf.ar1_plus_white(r, 0, 0.999)
    assert sf.ar1_phi(r) < 0.90
    assert phi == pytest.approx(0.95, abs=0.01)
    assert c == pytest.approx(1 / 1.09, abs=0.02)            # AR share of the variance
    assert sf.ar1_plus_white(rng.normal(size=n), 4, 0.999) == (0.0, 0.0)
