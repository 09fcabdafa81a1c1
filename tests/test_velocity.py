"""Velocity from position: exact on polynomials, bounded against synthetic and simulated truth."""
from __future__ import annotations

import math

import numpy as np
from scipy import signal
import pytest

from pipeline.analysis import differentiators as D
from pipeline.analysis import velocity as V
from pipeline.analysis.kinematics_synth import measure_position, synthetic_run
from pipeline.errors import AnalysisError, ParamsError
from pipeline.params import build

P = V.VelocityParams()


def _mid(x_m, stroke_m=0.35):
    f = np.asarray(x_m) / stroke_m
    return (f > 0.05) & (f < 0.95)


def _rmse(e):
    return float(np.sqrt(np.nanmean(np.asarray(e) ** 2)))


def _impacts(v_true):
    return np.flatnonzero((v_true[:-1] != 0) & (v_true[1:] == 0))


# ---------------------------------------------------------------- exact checks

@pytest.mark.parametrize("fs", [100.0, 1000.0])
def test_linear_motion_is_exact(fs):
    t = np.arange(0, 3.0, 1 / fs)
    x = 0.01 + 0.123 * t
    r = V.segmented_velocity(t, x, P)
    assert r.breaks.size == 0
    np.testing.assert_allclose(r.v_m_s, 0.123, atol=1e-6)
    np.testing.assert_allclose(r.x_hat_m, x, atol=1e-7)


def test_quadratic_interior_velocity_is_exact():
    fs = 1000.0
    t = np.arange(0, 4.0, 1 / fs)
    x = 0.02 + 0.05 * t + 0.01 * t ** 2          # a = 0.02 m/s^2, far below any break
    r = V.segmented_velocity(t, x, P)
    inner = (t > 1.0) & (t < 3.0)
    np.testing.assert_allclose(r.v_m_s[inner], (0.05 + 0.02 * t)[inner], atol=1e-6)


def test_comparison_family_exact_on_polynomials():
    t = np.arange(0, 2.0, 1e-3)
    x = 0.1 + 0.2 * t
    for f, kw in ((D.gradient_diff, {}), (D.savgol_diff, {"window_s": 0.05}),
                  (D.butter_diff, {"cutoff_hz": 10.0}), (D.rts_diff, {"cutoff_hz": 10.0})):
        x_hat, v_hat = f(t, x, **kw)
        assert x_hat.shape == v_hat.shape == x.shape
        inner = slice(500, 1500)
        np.testing.assert_allclose(v_hat[inner], 0.2, atol=1e-6, err_msg=f.__name__)
    xq = 0.1 + 0.2 * t + 0.3 * t ** 2
    _, v_sg = D.savgol_diff(t, xq, 0.05, polyorder=2)
    np.testing.assert_allclose(v_sg, 0.2 + 0.6 * t, atol=1e-9)
    _, v_tv = D.tv_diff(t[:200], x[:200], weight_m_s=1e-3, iterations=50)
    np.testing.assert_allclose(v_tv, 0.2, atol=1e-9)


def test_single_corner_is_found_and_kept_sharp():
    fs = 1000.0
    t = np.arange(0, 2.0, 1 / fs)
    t_c = 1.0004                                   # corner between two samples
    x = np.where(t < t_c, 0.3 * t, 0.3 * t_c)
    r = V.segmented_velocity(t, x, P)
    assert r.breaks.tolist() == [int(np.searchsorted(t, t_c)) - 1]
    v_true = np.where(t < t_c, 0.3, 0.0)
    # the pads of the two pieces meet 8 filter time constants away: their junction leaves
    # less than 5e-4 m/s at the corner
    np.testing.assert_allclose(r.v_m_s, v_true, atol=5e-4)


# ---------------------------------------------------------------- bounds against truth

@pytest.mark.parametrize("fs, full_max, mid_max", [(1000.0, 0.010, 0.003), (100.0, 0.020, 0.006)])
def test_synthetic_cyclic_run_error_bounds(fs, full_max, mid_max):
    run = synthetic_run(fs, n_strokes=8)
    x = measure_position(run.x_m, np.random.default_rng(11))
    r = V.segmented_velocity(run.t_s, x, P)
    e = r.v_m_s - run.v_m_s
    assert _rmse(e) <= full_max
    assert _rmse(e[_mid(run.x_m)]) <= mid_max
    # peak velocity of each (full) stroke within 3 % (estimate over the 5-95 % band, as the
    # stroke table takes it; truth over the whole stroke)
    edges = np.flatnonzero(np.diff(run.valve)) + 1
    mid = _mid(r.x_hat_m)
    for a, b in zip(edges, list(edges[1:]) + [run.t_s.size]):
        true_peak = np.max(np.abs(run.v_m_s[a:b]))
        est_peak = np.max(np.abs(r.v_m_s[a:b][mid[a:b]]))
        assert abs(est_peak / true_peak - 1) <= 0.03
    # end-stop impacts, reported separately: every impact is a break (within 1 sample)
    imp = _impacts(run.v_m_s)
    assert imp.size == 8
    for i in imp:
        assert np.min(np.abs(r.breaks - i)) <= 1


def _sim(name, fs):
    yaml = pytest.importorskip("yaml")
    from pipeline.model.emulate import SensorParams, measure
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    from pathlib import Path
    params = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    spec = scenario_specs(params, name)[0]
    sim = simulate(model_params(params, "emulated"), spec, sample_rate_hz=fs)
    return sim, measure(sim, SensorParams(), np.random.default_rng(5))


@pytest.mark.parametrize("scenario", ["cyclic-atmosphere", "cyclic-reservoir"])
@pytest.mark.parametrize("fs, full_max, mid_max", [(1000.0, 0.010, 0.003), (100.0, 0.020, 0.006)])
def test_emulated_runs_error_bounds(scenario, fs, full_max, mid_max):
    sim, meas = _sim(scenario, fs)
    r = V.segmented_velocity(sim.t_s, meas["x_m"], P)
    e = r.v_m_s - sim.v_m_s
    moving_mid = _mid(sim.x_m) & (sim.v_m_s != 0)
    assert _rmse(e) <= full_max
    # 1 kHz cyclic-reservoir: 0.00307 m/s measured since mid-travel corners (the stall) are no
    # longer cut (issue 27: velocity continuous there); 0.0029 before. Bound 0.0031 there.
    assert _rmse(e[moving_mid]) <= (0.0031 if (fs, scenario) == (1000.0, "cyclic-reservoir")
                                    else mid_max)
    edges = np.flatnonzero(np.diff(sim.valve)) + 1
    mid = _mid(r.x_hat_m)
    n_full = 0
    for a, b in zip(edges, list(edges[1:]) + [sim.t_s.size]):
        if abs(sim.x_m[b - 1] - sim.x_m[a]) >= 0.9 * 0.35:          # full strokes
            n_full += 1
            true_peak = np.max(np.abs(sim.v_m_s[a:b]))
            est_peak = np.nanmax(np.abs(r.v_m_s[a:b][mid[a:b]]))
            assert abs(est_peak / true_peak - 1) <= 0.03
    assert n_full >= 5
    # end-stop impacts, reported separately (docs/kinematics.md): within +-3 samples of each
    # impact the error is larger, but bounded
    imp = _impacts(sim.v_m_s)
    near = np.zeros(sim.t_s.size, dtype=bool)
    for i in imp:
        near[max(0, i - 3):i + 4] = True
    assert _rmse(e[near]) <= 0.1


# ---------------------------------------------------------------- gaps, dropouts, noise floor

def test_no_velocity_across_a_gap_and_dropouts_marked():
    fs = 1000.0
    run = synthetic_run(fs, n_strokes=4)
    x = measure_position(run.x_m, np.random.default_rng(3))
    keep = np.ones(x.size, dtype=bool)
    keep[2500:2800] = False                         # 0.3 s of missing samples (time jump)
    t, x = run.t_s[keep], x[keep].copy()
    x[4000:4005] = np.nan                           # sensor dropout
    r = V.segmented_velocity(t, x, P)
    assert r.gaps == 1 and r.dropout_runs == 1
    assert np.all(np.isnan(r.v_m_s[4000:4005]))
    assert np.all(r.flags[4000:4005] & V.FLAG_DROPOUT)
    assert np.isfinite(r.v_m_s[np.isfinite(x)]).all()
    near = (r.flags & V.FLAG_NEAR_GAP) != 0
    assert near[2500 - 50:2500 + 50].all() and near[3995:4010].all()
    assert not near[1000:2400].any()
    # the samples before the gap do not depend on the samples after it
    x2 = x.copy()
    x2[2500:] += 0.05
    r2 = V.segmented_velocity(t, x2, P)
    np.testing.assert_array_equal(r2.v_m_s[:2500], r.v_m_s[:2500])


def test_noise_floor_from_still_periods():
    run = synthetic_run(1000.0, n_strokes=6)
    x = measure_position(run.x_m, np.random.default_rng(8))
    r = V.segmented_velocity(run.t_s, x, P)
    still = (r.flags & V.FLAG_STILL) != 0
    assert r.still_s > 1.0
    assert np.all(run.v_m_s[still] == 0.0)          # still periods are truly at rest
    assert 0.0 < r.noise_floor_m_s < 0.005
    assert r.noise_floor_m_s == pytest.approx(_rmse(r.v_m_s[still]), rel=1e-9)
    assert 1e-4 < r.x_noise_m < 3e-4                # the 0.2 mm rms sensor noise
    # a run that never rests has no noise floor
    t = np.arange(0, 5.0, 1e-3)
    r2 = V.segmented_velocity(t, 0.1 + 0.05 * np.sin(2 * np.pi * 0.5 * t) + 0.2 * t, P)
    assert math.isnan(r2.noise_floor_m_s) and r2.still_s == 0.0


# ---------------------------------------------------------------- settings

def test_settings_are_validated_against_the_run():
    t100 = np.arange(0, 2.0, 0.01)
    x = 0.1 * t100
    with pytest.raises(ParamsError, match=r"kinematics.velocity.break_window_s = 0.02 s is 2 "
                                          r"sample\(s\) at 100 Hz"):
        V.segmented_velocity(t100, x, V.VelocityParams(break_window_s=0.02))
    with pytest.raises(ParamsError, match=r"edge_fit_s = 5 s is longer than the run"):
        V.segmented_velocity(t100, x, V.VelocityParams(edge_fit_s=5.0))
    with pytest.raises(ParamsError, match=r"still_min_s = 3 s is longer than the run"):
        V.segmented_velocity(t100, x, V.VelocityParams(still_min_s=3.0))
    with pytest.raises(ParamsError, match=r"cutoff_hz = 30 Hz is not below a quarter"):
        V.segmented_velocity(t100, x, V.VelocityParams(cutoff_hz=30.0))
    with pytest.raises(ParamsError, match=r"savgol window_s = 0.02 s is 2 sample"):
        D.savgol_diff(t100, x, 0.02)
    with pytest.raises(ParamsError, match=r"kinematics.velocity.cutoff_hz = -1"):
        build(V.VelocityParams, {"cutoff_hz": -1}, "kinematics.velocity")
    with pytest.raises(ParamsError, match=r"filter_order = 7 must be 1..4"):
        build(V.VelocityParams, {"filter_order": 7}, "kinematics.velocity")
    with pytest.raises(AnalysisError, match="strictly increasing"):
        V.segmented_velocity(t100[::-1], x, P)
    with pytest.raises(AnalysisError, match="not equally spaced"):
        D.gradient_diff(np.r_[t100[:50], t100[60:]], np.r_[x[:50], x[60:]])


# ---------------------------------------------------------------- pieces, rows and threads

def _long_run(n, seed):
    run = synthetic_run(1000.0, n_strokes=20)
    i0 = 200
    cycle = run.x_m[i0:i0 + 30_000]                     # 10 whole cycles
    x = np.tile(cycle, -(-n // cycle.size))[:n]
    return np.arange(n) / 1000.0, measure_position(x, np.random.default_rng(seed))


def test_threads_do_not_change_the_result():
    # long enough (> SPLIT_MIN samples) for the row groups to be shared out to threads; a gap
    # and a dropout add pieces. Each row is computed alone, so the result is bit-identical.
    t, x = _long_run(V.SPLIT_MIN + 30_000, 21)
    keep = np.ones(t.size, dtype=bool)
    keep[100_000:100_400] = False
    t, x = t[keep], x[keep].copy()
    x[150_000:150_004] = np.nan
    one = V.segmented_velocity(t, x, P, workers=1)
    assert one.gaps == 1 and one.dropout_runs == 1 and one.breaks.size > 100
    for w in (2, 3):
        many = V.segmented_velocity(t, x, P, workers=w)
        np.testing.assert_array_equal(many.breaks, one.breaks)
        np.testing.assert_array_equal(many.flags, one.flags)
        np.testing.assert_array_equal(many.x_hat_m, one.x_hat_m)
        np.testing.assert_array_equal(many.v_m_s, one.v_m_s)
        assert many.noise_floor_m_s == one.noise_floor_m_s
    with pytest.raises(ParamsError, match=r"workers = 0 must be >= 1"):
        V.segmented_velocity(t[:5000], x[:5000], P, workers=0)


def test_pieces_are_filtered_as_if_between_endless_pads():
    # reference: each piece laid out alone between 60 filter time constants of its end
    # tangents, filtered forward and backward from the ramp steady states (the layout of
    # the method before the pads became implicit): equal to 1e-12 m
    run = synthetic_run(1000.0, n_strokes=6)
    x = measure_position(run.x_m, np.random.default_rng(4))
    r = V.segmented_velocity(run.t_s, x, P, workers=1)
    starts = np.unique(np.concatenate([[0], r.breaks + 1]))
    ends = np.concatenate([starts[1:], [x.size]])
    lengths = ends - starts
    assert starts.size > 10 and np.unique(np.floor(np.log(lengths) / np.log(1.1))).size > 3
    dt = float(np.median(np.diff(run.t_s)))
    b, a = signal.butter(P.filter_order, P.cutoff_hz, fs=1.0 / dt)
    tau = 1.0 / (2 * np.pi * P.cutoff_hz * math.sin(math.pi / 4) * dt)     # samples
    pad = int(60 * tau)
    k = np.arange(1, pad + 1, dtype=float)
    m = int(round(P.edge_fit_s / dt))
    x0, sl = V._edge_tangent(x, starts, lengths, m, left=True)
    x1, sr = V._edge_tangent(x, ends, lengths, m, left=False)
    for i, (s0, s1) in enumerate(zip(starts, ends)):
        y = np.concatenate([x0[i] - sl[i] * k[::-1], x[s0:s1], x1[i] + sr[i] * k])
        f = signal.lfilter(b, a, y, zi=V._ramp_zi(b, a, y[0], sl[i]))[0]
        yy = signal.lfilter(b, a, f[::-1], zi=V._ramp_zi(b, a, f[-1], -sr[i]))[0][::-1]
        np.testing.assert_allclose(r.x_hat_m[s0:s1], yy[pad:pad + s1 - s0], atol=1e-12,
                                   rtol=0)
        v_ref = np.gradient(yy, dt)[pad:pad + s1 - s0]
        np.testing.assert_allclose(r.v_m_s[s0:s1], v_ref, atol=1e-9, rtol=0)


# ---------------------------------------------------------------- continuity (issue 27)

def test_velocity_continuous_mid_travel_on_the_stick_slip_run():
    """Issue 27: the split filter made the velocity jump at sticks and breakaways (0.012 ->
    0.210 m/s within 1 ms on emu-02). A piston's velocity jumps only at an end-stop impact;
    breaks are cut only within break_end_zone_fraction of the travel's ends."""
    yaml = pytest.importorskip("yaml")
    from pathlib import Path
    from pipeline.model.emulate import SensorParams, measure
    from pipeline.model.params import model_params
    from pipeline.model.scenarios import scenario_specs
    from pipeline.model.simulate import simulate
    params = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
    sim = simulate(model_params(params, "emulated-stickslip"),
                   scenario_specs(params, "cyclic-reservoir")[0], sample_rate_hz=1000.0)
    x = measure(sim, SensorParams(), np.random.default_rng(31))["x_m"]
    r = V.segmented_velocity(sim.t_s, x, P)
    mid = (sim.x_m[:-1] > 0.05 * 0.35) & (sim.x_m[:-1] < 0.95 * 0.35)
    jump = np.abs(np.diff(r.v_m_s))[mid]
    truth = np.abs(np.diff(sim.v_m_s))[mid]
    # measured: 0.0027 m/s per sample at most (truth 0.014: the 8 Hz low-pass is smoother);
    # with cuts at every break: 0.20 m/s
    assert truth.max() < 0.02
    assert jump.max() < 0.02
    # impacts still are breaks: every break lies at an end of the travel
    xb = sim.x_m[r.breaks]
    assert r.breaks.size >= 5
    assert np.all((xb < 0.05 * 0.35) | (xb > 0.95 * 0.35))


# --- issue 23: the same bits whatever the BLAS kernel ------------------------------------------

def test_noise_floor_is_summed_exactly_not_in_a_blas_kernels_order():
    """One large still velocity among many tiny ones: summed left to right (or in a BLAS dot's
    lanes) the tiny squares are lost beside the large one; fsum_dot keeps them, so the floor
    is the correctly rounded RMS whatever the kernel."""
    n = 4001
    t = np.arange(n) * 1e-3
    v = np.full(n, 2.0 ** -7 * 2.0 ** -27)
    v[n // 2] = 2.0 ** -7                              # in the kept middle of the still period
    x = np.zeros(n)
    floor, still_s, _ = V.noise_floor(t, x, x, v, 0.02, 0.2, dt_s=1e-3)
    q = n // 4
    kept = v[q:n - q]                                    # the period minus its quarters
    assert kept.size > 1000 and still_s == pytest.approx(kept.size * 1e-3)
    exact = math.sqrt(math.fsum(float(a) * float(a) for a in kept) / kept.size)
    assert floor == exact
    assert float(kept @ kept) != math.fsum(float(a) * float(a) for a in kept)   # what BLAS gives


def test_edge_tangent_is_a_plain_float_sum_in_a_fixed_order():
    """The padded ends' tangents: value and slope of the LS quadratic over the end samples,
    exact on a quadratic, and bit for bit the sequential plain-float sum of the fixed weights
    (a BLAS matrix product sums in its kernel's order, with or without FMA)."""
    rng = np.random.default_rng(4)
    m = 50
    x = rng.normal(size=2000).cumsum() * 1e-4
    starts = np.array([0, 300, 900, 1500])
    lengths = np.array([200, 400, 300, 480])
    a, b = V._edge_tangent(x, starts, lengths, m, left=True)
    w = V._quadratic_weights(m)
    for i, s0 in enumerate(starts.tolist()):
        ref_a = ref_b = 0.0
        for j in range(m):
            ref_a += float(x[s0 + j]) * float(w[j, 0])
            ref_b += float(x[s0 + j]) * float(w[j, 1])
        assert a[i] == ref_a and b[i] == ref_b
    u = np.arange(m, dtype=float)
    val, slope = w.T @ (0.3 - 0.02 * u + 1e-4 * u * u)
    assert val == pytest.approx(0.3, abs=1e-13) and slope == pytest.approx(-0.02, abs=1e-14)


def test_batched_spd_solve_agrees_with_lapack_and_each_system_alone():
    rng = np.random.default_rng(8)
    g = rng.normal(size=(40, 3, 3))
    M = g @ np.swapaxes(g, 1, 2) + 0.1 * np.eye(3)
    rhs = rng.normal(size=(40, 3))
    got = V._batched_spd_solve(M, rhs)
    np.testing.assert_allclose(got, np.linalg.solve(M, rhs[..., None])[..., 0], rtol=1e-9,
                               atol=1e-12)
    for i in (0, 17, 39):                            # a system's bits do not depend on the batch
        assert np.array_equal(V._batched_spd_solve(M[i:i + 1], rhs[i:i + 1])[0], got[i])
        assert got[i].tolist() == _plain_cholesky_solve(M[i].tolist(), rhs[i].tolist())


def _plain_cholesky_solve(a, b):
    """Reference: a Cholesky in plain Python floats, every sum left to right."""
    k = len(b)
    low = [[0.0] * k for _ in range(k)]
    for i in range(k):
        for j in range(i + 1):
            d = a[i][j]
            for q in range(j):
                d -= low[i][q] * low[j][q]
            low[i][j] = math.sqrt(d) if i == j else d / low[j][j]
    y = [0.0] * k
    for i in range(k):
        d = b[i]
        for q in range(i):
            d -= low[i][q] * y[q]
        y[i] = d / low[i][i]
    x = [0.0] * k
    for i in reversed(range(k)):
        d = y[i]
        for q in range(i + 1, k):
            d -= low[q][i] * x[q]
        x[i] = d / low[i][i]
    return x
