"""One step run: the measured 63.2 % time, its bootstrap interval, the censored cases, the
first-order model beside it, and the checks of the valve command."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis import stepfit as sf
from pipeline.analysis import stepmeasure as sm
from pipeline.analysis import steptrials as st
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build, load_params
from pipeline.stages.fit import fit_params

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PARAMS = fit_params(load_params(ROOT / "params.yaml")).step
STROKE_M = 0.35


def ramp_run(t_end_s=1.5, fs_hz=1000.0, v_m_s=0.4, dead_s=0.05, stroke_m=STROKE_M):
    """Constant-speed stroke after a dead time, stopping at the end stop."""
    t = np.arange(-0.2, t_end_s, 1.0 / fs_hz)
    x = np.clip((t - dead_s) * v_m_s, 0.0, stroke_m)
    return t, x


def test_params_block_matches_the_dataclass():
    # every field of the dataclass is set in params.yaml (no second default in code)
    block = load_params(ROOT / "params.yaml")["fit"]["step"]
    assert set(block) == set(sf.StepFitParams.__dataclass_fields__)


def test_measured_t63_exact_on_a_ramp_to_the_end_stop():
    t, x = ramp_run()
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M, deterministic=True)
    assert f.status == sf.STATUS_OK and f.knee_role == sf.ROLE_MEASURED
    truth = 0.05 + (1 - math.exp(-1)) * STROKE_M / 0.4
    assert f.tau_c_s == pytest.approx(truth, abs=1e-9)
    assert f.t63_s == f.tau_c_s and f.tau_c_method == sf.TAU_C_METHOD
    assert f.t10_s == pytest.approx(0.05 + 0.1 * STROKE_M / 0.4, abs=1e-9)
    assert f.rise_10_90_s == pytest.approx(0.8 * STROKE_M / 0.4, abs=1e-9)
    assert f.cruise_speed_m_s == pytest.approx(0.4, rel=1e-9)
    assert f.x_stop_m == pytest.approx(STROKE_M) and f.stop_source == "measured"
    # deterministic: no sampling interval, and the table says why
    assert math.isnan(f.tau_c_lo_s) and math.isnan(f.tau_c_hi_s)
    assert "deterministic" in f.interval_method


def test_tau_c_does_not_depend_on_the_record_length_after_settling():
    out = []
    for t_end in (1.2, 1.6, 2.0, 2.8):
        t, x = ramp_run(t_end_s=t_end)
        x = x + np.random.default_rng(7).normal(0, 2e-4, x.size)
        f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M)
        out.append((f.tau_c_s, f.model_tau_c_s))
    tau = np.array(out)
    # same noise on the shared samples; the crossing window never reaches the settled part
    assert np.ptp(tau[:, 0]) < 2e-4
    assert np.ptp(tau[:, 1]) / tau[0, 1] < 0.005


@pytest.mark.parametrize("fs_hz", [100.0, 1000.0])
def test_interval_coverage_and_half_width_on_emulated_runs(fs_hz):
    """>= 200 seeded emulated trials per rate over slow and fast levels of the 5 bar sweep:
    the interval covers the true t63 (noise-free response, same definition) in >= 90 %, is
    strictly positive, and is at most 5 ms wide either side at 1 kHz."""
    levels = (0.0, 2.5e5, 3.5e5, 4.0e5)
    hits = n = 0
    half = []
    for j, p_r0 in enumerate(levels):
        truth = st.truth_run("emulated", 5e5, p_r0)
        for seed in range(50):
            t, x = st.noisy_trial(truth, fs_hz, np.random.default_rng([seed, j, int(fs_hz)]))
            f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M,
                            rng=np.random.default_rng([seed, j, 99]))
            assert f.status == sf.STATUS_OK, f.reason
            assert 0 < f.tau_c_lo_s <= f.tau_c_s <= f.tau_c_hi_s
            hits += f.tau_c_lo_s <= truth.t63_s <= f.tau_c_hi_s
            half.append(0.5 * (f.tau_c_hi_s - f.tau_c_lo_s))
            n += 1
    assert n >= 200
    assert hits / n >= 0.90, hits / n
    if fs_hz == 1000.0:
        assert max(half) <= 5e-3


def test_model_fits_to_the_noise_and_agrees_with_t63():
    """The first-order model (dead time + velocity lag + deceleration + end stop) fits emulated
    runs to within 2x the sensor noise; its tau_c agrees with the measured t63 within 5 %,
    slowed runs included."""
    for j, p_r0 in enumerate((0.0, 3.0e5, 4.0e5)):
        truth = st.truth_run("emulated", 5e5, p_r0)
        t, x = st.noisy_trial(truth, 500.0, np.random.default_rng(j))
        f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M)
        assert f.model_rms_m <= 2 * 2e-4, (p_r0, f.model_rms_m)
        assert abs(f.model_tau_c_s / f.tau_c_s - 1) <= 0.05
        assert sf.FLAG_MODEL_MISFIT not in f.flags and sf.FLAG_MODEL_T63 not in f.flags


def test_model_time_to_level_and_model_shape():
    tt = np.linspace(0, 2, 20001)
    x = sf.lag_stop(tt, 0.0, 0.35, 0.05, 0.03, 0.34, 0.02)
    assert x.max() == pytest.approx(0.35) and np.all(np.diff(x) >= 0)   # held at the stop
    t63 = sf.model_time_to(0.632 * 0.35, 0.05, 0.03, 0.34, 0.02)
    assert np.interp(t63, tt, x) == pytest.approx(0.632 * 0.35, abs=1e-6)
    # a model that peaks below the level never reaches it
    assert math.isnan(sf.model_time_to(0.35, 0.05, 0.03, 0.34, 2.0))


def test_stall_after_the_crossing_is_measured_before_it_censored():
    t = np.arange(-0.2, 2.0, 1e-3)
    x = np.clip(t * 0.4, 0, 0.28)      # stops at 80 % of the stroke: past 63.2 % of the stop
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M, deterministic=True)
    assert f.status == sf.STATUS_STALLED and f.knee_role == sf.ROLE_MEASURED
    assert f.stop_source == "stroke"
    assert f.tau_c_s == pytest.approx((1 - math.exp(-1)) * STROKE_M / 0.4, abs=1e-9)
    x = np.clip(t * 0.4, 0, 0.15)      # stops below 63.2 %: tau_c above the record
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M, deterministic=True)
    assert f.status == sf.STATUS_STALLED and f.knee_role == sf.ROLE_CENSORED
    assert f.tau_c_censored and math.isnan(f.tau_c_s)
    assert f.tau_c_lower_bound_s == pytest.approx(t[-1], abs=1e-9)
    assert "tau_c above" in f.reason and "below 0.9 of stroke" in f.reason


def test_record_ending_while_moving_is_incomplete_and_censored():
    t = np.arange(-0.2, 0.4, 1e-3)
    x = np.clip(t * 0.4, 0, None)      # 0.16 m when the record ends, still moving
    f = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M)
    assert f.status == sf.STATUS_INCOMPLETE and "still moving" in f.reason
    assert f.tau_c_censored and f.tau_c_lower_bound_s == pytest.approx(t[-1])


def test_no_stroke_and_not_settled_names_the_missing_end_stop():
    t = np.arange(-0.2, 0.4, 1e-3)
    f = sf.fit_step(t, np.clip(t * 0.4, 0, None), 0.0, PARAMS)
    assert f.status == sf.STATUS_INCOMPLETE and "end stop" in f.reason
    assert f.knee_role == sf.ROLE_EXCLUDED


def test_noise_does_not_make_a_settled_run_look_moving():
    t, x = ramp_run(fs_hz=1000.0)
    x = x + np.random.default_rng(3).normal(0, 2e-4, x.size)
    assert sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M).status == sf.STATUS_OK


def test_too_few_samples_and_shape_mismatch():
    t = np.arange(-0.05, 0.01, 1e-3)
    f = sf.fit_step(t, np.zeros_like(t), 0.0, PARAMS)
    assert f.status == sf.STATUS_NO_DATA and "samples after the step" in f.reason
    with pytest.raises(AnalysisError, match="one length"):
        sf.fit_step(np.zeros(5), np.zeros(4), 0.0, PARAMS)


def test_find_step_time_and_missing_edge():
    t = np.arange(10) * 0.01
    assert sf.find_step_time(t, np.array([0, 0, 0, 1, 1, 1, 1, 1, 1, 1])) == pytest.approx(0.03)
    with pytest.raises(AnalysisError, match="no 0 -> 1 edge"):
        sf.find_step_time(t, np.zeros(10, dtype=np.int8))


def _run(valve):
    t = np.arange(-0.2, 1.5, 1e-3) + 0.2
    x = np.clip((t - 0.25) * 0.4, 0, STROKE_M)
    meta = {"run_id": "r1", "source": "emulated", "rig_id": "emu", "exhaust": "reservoir",
            "supply_gauge_pa": "5e5", "reservoir_initial_gauge_pa": "0", "stroke_m": "0.35"}
    samples = pd.DataFrame({"t_s": t, "x_m": x, "valve": valve(t)})
    return sf.fit_step_run(meta, samples, PARAMS)


def test_a_valve_toggling_every_sample_is_rejected_with_a_reason():
    # issue 13: "a valve toggling every sample still gives an ok step fit"
    row = _run(lambda t: (np.arange(t.size) % 2).astype(np.int8))
    assert row["status"] == sf.STATUS_BAD_COMMAND
    assert "not one clean step" in row["reason"] and row["knee_role"] == sf.ROLE_EXCLUDED
    # a command that drops back once is rejected too; a clean step is ok
    row = _run(lambda t: ((t >= 0.2) & (t < 0.9)).astype(np.int8))
    assert row["status"] == sf.STATUS_BAD_COMMAND and "back to 0" in row["reason"]
    row = _run(lambda t: (t >= 0.2).astype(np.int8))
    assert row["status"] == sf.STATUS_OK and row["knee_role"] == sf.ROLE_MEASURED


def test_simulated_runs_carry_no_interval_and_say_why():
    truth = st.truth_run("emulated", 5e5, 0.0)
    meta = dict(truth.meta)
    t = truth.t_s[::10] + truth.t_step_s
    samples = pd.DataFrame({"t_s": t, "x_m": truth.x_m[::10],
                            "valve": (t >= truth.t_step_s).astype(np.int8)})
    row = sf.fit_step_run(meta, samples, PARAMS)
    assert meta["source"] == "sim" and row["status"] == sf.STATUS_OK
    assert math.isnan(row["tau_c_lo_s"]) and "deterministic" in row["interval_method"]
    assert row["tau_c_s"] == pytest.approx(truth.t63_s, abs=2e-5)


def test_bootstrap_crossing_draws_match_a_direct_refit():
    rng = np.random.default_rng(5)
    t = np.arange(0, 1, 1e-3)
    x = 0.3 * t + 0.1 * t ** 2 + rng.normal(0, 1e-4, t.size)
    c = sm.local_crossing(t, x, 0.2, 0.03, 3, 8)
    assert c is not None
    draws = sm.crossing_draws(t, x, c, np.full(200, 0.2), 3, np.random.default_rng(1))
    assert np.all(np.isfinite(draws))
    # centred on the estimate, spread of the order of noise / speed / sqrt(n)
    assert abs(np.median(draws) - c.t_s) < 1e-4
    assert 0.2 * 1e-4 / 0.35 / math.sqrt(c.n) < np.std(draws) < 5 * 1e-4 / 0.35 / math.sqrt(c.n)


@pytest.mark.parametrize("key,value,match", [
    ("confidence", 1.5, "confidence"),
    ("reach_fraction", 0.0, "reach_fraction"),
    ("crossing_degree", 5, "crossing_degree"),
    ("bootstrap_draws", 10, "bootstrap_draws"),
    ("rest_s", -1.0, "rest_s"),
])
def test_params_are_validated(key, value, match):
    with pytest.raises(ParamsError, match=match):
        build(sf.StepFitParams, {key: value}, "fit.step")


# --- issue 25: real sampling (step phase, coloured noise) --------------------------------------

def _real_coverage(fs_hz, random_phase, ar_phi, step_phase, n_trials=40, p_r0=2e5):
    truth = st.truth_run("emulated", 5e5, p_r0)
    hits, err = 0, []
    for seed in range(n_trials):
        rng = np.random.default_rng([seed, int(fs_hz), 17])
        t, x, t_step = st.real_sampling_trial(truth, fs_hz, rng, random_phase=random_phase,
                                              ar_phi=ar_phi)
        f = sf.fit_step(t, x, t_step, PARAMS, stroke_m=STROKE_M,
                        rng=np.random.default_rng([seed, 5]), step_phase=step_phase)
        hits += f.tau_c_lo_s <= truth.t63_s <= f.tau_c_hi_s
        err.append(f.tau_c_s - truth.t63_s)
    return hits / n_trials, float(np.mean(err))


def test_step_phase_unknown_covers_a_step_between_samples():
    """200 Hz, the step at a random sub-sample phase: with step_phase unknown (midpoint of the
    sample interval, +-dt/2 in the interval) the interval covers the true t63; taking the step
    at the first sample (on_sample) is biased by -dt/2 and covers rarely."""
    cov, bias = _real_coverage(200.0, True, 0.0, "unknown")
    assert cov >= 0.85 and abs(bias) < 1e-3
    cov_old, bias_old = _real_coverage(200.0, True, 0.0, "on_sample")
    assert cov_old < 0.5 and bias_old < -1.5e-3


def test_ar1_noise_widens_the_interval_to_cover():
    """500 Hz, AR(1) position noise phi = 0.6: the crossing's coefficients get the AR(1)
    sandwich covariance and the medians fewer effective samples; coverage >= 0.9 of 60
    (white-noise interval: 0.83)."""
    cov, _ = _real_coverage(500.0, False, 0.6, "on_sample", n_trials=60)
    assert cov >= 0.9
    assert sm.ar1_phi(np.random.default_rng(1).normal(size=400)) < 0.15
    e = np.zeros(2000)
    w = np.random.default_rng(2).normal(size=2000)
    for i in range(1, 2000):
        e[i] = 0.6 * e[i - 1] + w[i]
    assert sm.ar1_phi(e) == pytest.approx(0.6, abs=0.06)


def test_step_phase_from_metadata_and_params_checked():
    with pytest.raises(ParamsError):
        build(sf.StepFitParams, {"step_phase": "sometimes"}, "fit.step")
    t = np.arange(0, 2.0, 0.002)
    x = np.clip((t - 0.5) * 0.4, 0, 0.35)
    a = sf.fit_step(t, x, 0.5, PARAMS, stroke_m=0.35, deterministic=True)
    b = sf.fit_step(t, x, 0.5, PARAMS, stroke_m=0.35, deterministic=True, step_phase="unknown")
    assert b.tau_c_s - a.tau_c_s == pytest.approx(0.001, abs=1e-9)


# --- issue 23: the model fit's bits do not follow the BLAS kernel ---------------------------

def test_model_fit_needs_no_minpack_and_recovers_the_truth(monkeypatch):
    """fit_lag_stop runs on pipeline.analysis.lm.fixed_order_lm (fixed-order sums, no MINPACK
    / BLAS / LAPACK): with scipy's leastsq made to fail it still fits, to the truth on a
    noise-free response, and stops converged."""
    def no_minpack(*a, **k):
        raise RuntimeError("MINPACK called")
    from scipy import optimize

    monkeypatch.setattr(optimize, "leastsq", no_minpack)
    tr = np.arange(-0.05, 1.2, 1e-3)
    truth = dict(theta_s=0.05, tau_s=0.03, v_m_s=0.34, decel_m_s2=0.02)
    y = sf.lag_stop(tr, 0.0, STROKE_M, *truth.values())
    fit = sf.fit_lag_stop(tr, y, 0.0, STROKE_M, t63_guess=0.5)
    assert fit is not None
    for k, want in truth.items():
        assert fit[k] == pytest.approx(want, rel=1e-6), k
    assert float(np.max(np.abs(fit["resid"]))) < 1e-9


def test_model_fit_does_not_start_from_the_lapack_crossing(monkeypatch):
    """tau_c's local fit goes through LAPACK, whose last bits follow the BLAS kernel; the model
    fit starts from the raw crossing instead, so moving tau_c by a few ulp moves no bit of the
    model's parameters (a start that moved them would, in an ill-determined tau)."""
    truth = st.truth_run("emulated", 5e5, 2.0e5)
    t, x = st.noisy_trial(truth, 500.0, np.random.default_rng(2))
    ref = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M)
    real = sm.local_crossing

    def nudged(*a, **k):
        c = real(*a, **k)
        return None if c is None else dataclasses.replace(c, t_s=c.t_s * (1 + 8e-16))
    monkeypatch.setattr(sm, "local_crossing", nudged)
    got = sf.fit_step(t, x, 0.0, PARAMS, stroke_m=STROKE_M)
    assert got.tau_c_s != ref.tau_c_s
    for k in ("model_theta_s", "model_tau_s", "model_v_m_s", "model_decel_m_s2", "model_rms_m"):
        assert getattr(got, k) == getattr(ref, k), k


def _ar1(rng, n, phi):
    w = rng.normal(size=n + 100)
    e = np.empty_like(w)
    e[0] = w[0]
    for i in range(1, w.size):
        e[i] = phi * e[i - 1] + math.sqrt(1.0 - phi ** 2) * w[i]
    return e[100:]


def test_ar1_interval_of_a_cubic_window_is_calibrated():
    """A 60-sample cubic crossing window (200 Hz) with AR(1) noise phi = 0.6: the cubic absorbs
    the slow part of the noise, so the residuals' raw lag-1 correlation (~0.45) and variance
    understate it. phi from the projection-aware moment estimate (~0.58) and the variance from
    E[RSS] = sigma^2 tr((I - H) R) give draws whose sd matches the crossing's real scatter
    (checked: the raw phi or the n - p variance make the ratio fail)."""
    rng = np.random.default_rng(5)
    n = 60
    t = np.arange(n) * 0.005
    u = t - t.mean()
    x_true = 0.1 + 0.4 * u + 2.0 * u ** 2
    vander = np.vander(u, 4)
    phis, err, sds = [], [], []
    for k in range(150):
        y = x_true + 2e-4 * _ar1(rng, n, 0.6)
        coef, *_ = np.linalg.lstsq(vander, y, rcond=None)
        phis.append(sm.ar1_phi((y - vander @ coef, vander)))
        cr = sm.local_crossing(t, y, 0.1, 0.05, 3, 8)
        err.append(cr.t_s - t.mean())
        d = sm.crossing_draws(t, y, cr, np.full(800, 0.1), 3, np.random.default_rng(k))
        sds.append(np.nanstd(d))
    assert np.mean(phis) == pytest.approx(0.6, abs=0.04)
    assert 0.93 <= np.std(err) / np.median(sds) <= 1.12


def test_ar1_phi_leaves_out_a_clipped_segment():
    """The rest samples of a potentiometer at 0 are clipped (half of them read 0): their lag-1
    correlation is the clipping's; the estimate uses the other segments, and all segments only
    when every one is clipped."""
    rng = np.random.default_rng(3)
    clipped = np.maximum(rng.normal(size=60), 0.0)
    noise = _ar1(rng, 300, 0.6)
    assert sm.ar1_phi(clipped, noise) == pytest.approx(sm.ar1_phi(noise), abs=1e-9)
    # every segment clipped: they are used after all (phi biased low, but not 0)
    assert sm.ar1_phi(np.maximum(_ar1(rng, 200, 0.6), 0.0)) > 0.2


def _stick_slip(t):
    """Slips at 0.5 m/s for 40 ms, sticks for 60 ms, again and again (0.02 m per cycle)."""
    cyc, ph = np.divmod(t, 0.1)
    return 0.02 * cyc + 0.5 * np.minimum(ph, 0.04)


def test_crossing_window_shrinks_across_stick_slip():
    """A run that sticks and slips across the level: the cubic over the speed-sized window
    smooths the staircase (error tens of ms; issue 25 saw +11.6 %); the window is halved until
    the fit follows the data, and the crossing is then the staircase's own (checked: without
    the shrink the error is 15 ms). A smooth ramp keeps its whole window."""
    t = np.arange(0.0, 1.5, 0.002)
    level = 0.105                       # reached 10 ms into the 6th slip: t = 0.51 s
    rng = np.random.default_rng(4)
    errs = []
    for _ in range(20):
        x = _stick_slip(t) + rng.normal(0.0, 2e-4, t.size)
        c = sm.local_crossing(t, x, level, 0.05, 3, 8)
        errs.append(c.t_s - 0.51)
    assert np.max(np.abs(errs)) < 3e-3          # ~1 sample: the stick corner 10 ms before
    ramp = 0.2 * t + rng.normal(0.0, 2e-4, t.size)
    c = sm.local_crossing(t, ramp, level, 0.05, 3, 8)
    assert c.n >= 250 and c.t_s == pytest.approx(level / 0.2, abs=2e-3)


def _short_window_coverage(n_trials: int, seed: int) -> float:
    """Coverage of the 95 % draws of a 10-sample cubic window (500 Hz) over a ramp, with AR(1)
    noise phi 0.6 whose phi is known from a long noise-only segment beside it (as the rest)."""
    rng = np.random.default_rng(seed)
    t = np.arange(10) * 0.002
    x_true = 0.5 * t
    level = float(x_true[4] + 0.3 * (x_true[5] - x_true[4]))
    t_true = level / 0.5
    hits = 0
    for k in range(n_trials):
        y = x_true + 2e-4 * _ar1(rng, t.size, 0.6)
        rest = 2e-4 * _ar1(rng, 400, 0.6)
        cr = sm.local_crossing(t, y, level, 1.0, 3, 8)
        d = sm.crossing_draws(t, y, cr, np.full(400, level), 3, np.random.default_rng([seed, k]),
                              noise_segments=(rest,))
        lo, hi = np.nanquantile(d, [0.025, 0.975])
        hits += lo <= t_true <= hi
    return hits / n_trials


def test_a_short_window_s_draws_carry_the_error_of_its_noise_variance():
    """issue 25 (stick-slip windows of 8-11 samples at 500 Hz): the noise variance of a short
    window is estimated from a few residual degrees of freedom (6 for white noise, fewer for
    AR(1) 0.6), so normal draws with it plugged in cover 0.875 here; each draw taking its
    variance from the estimate's scaled chi-square (Satterthwaite dof) covers 0.933 (checked:
    without it this test fails)."""
    assert _short_window_coverage(600, 11) >= 0.91
    # a long window: the dof is large and the draws are the normal ones
    t = np.arange(300) * 1e-3
    v = np.vander(t - t.mean(), 4)
    g = np.linalg.inv(v.T @ v)
    assert sm.variance_dof(v, g, None) == pytest.approx(296.0)
    idx = np.arange(300)
    r = 0.6 ** np.abs(idx[:, None] - idx[None, :])
    assert 50 < sm.variance_dof(v, g, r) < 296


def test_phi_of_clipped_segments_is_corrected_for_the_clipping():
    """issue 25: the trials' potentiometer reads 0 at rest and full scale at the stop, half the
    samples clipped; their raw lag-1 correlation of AR(1) 0.6 noise is ~0.53. With only a
    short (shrunk) window beside them, phi comes from the clipped segments corrected for their
    clipping (checked: without the correction 0.50 -> this test fails)."""
    rng = np.random.default_rng(8)
    rest = np.maximum(_ar1(rng, 2000, 0.6), 0.0)
    stop = np.minimum(_ar1(rng, 2000, 0.6) + 0.2, 0.0)
    assert sm.censored_phi(rest) == pytest.approx(0.6, abs=0.04)
    assert sm.censored_phi(stop) == pytest.approx(0.6, abs=0.04)
    window = rng.normal(size=10)
    assert sm.ar1_phi(rest, stop, window) == pytest.approx(0.6, abs=0.04)
    assert sm._clipped_lag1_corr(0.6, 0.0) == pytest.approx(0.5265, abs=2e-3)   # closed form
    assert sm._clipped_lag1_corr(0.6, -8.0) == pytest.approx(0.6, abs=1e-6)     # no clipping
