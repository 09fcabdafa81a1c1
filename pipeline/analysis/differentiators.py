"""The comparison family of differentiators (bench/compare_differentiators.py, tests).

Production uses none of these: its method is `pipeline.analysis.velocity.segmented_velocity`,
chosen by the comparison (docs/kinematics.md, "Choice of method"). Every function here has the
same signature, after PyNumDiff and scipy.signal::

    f(t_s, x_m, <settings in s or Hz>) -> (x_hat_m, v_hat_m_s)

with `t_s` (s) and `x_m` (m) 1-D arrays of equal length, equally spaced and finite, and both
results the same shape as `x_m`. Settings are given in seconds or hertz, never in samples, so
the same setting means the same thing at 100 Hz and at 1 kHz; a setting that is shorter than
the method allows at the data's sample rate, or longer than the data, raises ParamsError.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from pipeline.analysis.velocity import _signal, _window_samples
from pipeline.errors import AnalysisError, ParamsError


def _uniform(t_s, x_m, what: str) -> tuple[np.ndarray, np.ndarray, float]:
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    if t.ndim != 1 or t.shape != x.shape:
        raise AnalysisError(f"{what}: t_s and x_m must be 1-D of equal length, got "
                            f"{t.shape} and {x.shape}")
    if t.size < 3:
        raise AnalysisError(f"{what}: needs at least 3 samples, got {t.size}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise AnalysisError(f"{what}: t_s and x_m must be finite (split at gaps and NaN first, "
                            f"or use segmented_velocity)")
    d = np.diff(t)
    dt = float(np.median(d))
    if not dt > 0 or np.max(np.abs(d - dt)) > 0.01 * dt:
        raise AnalysisError(f"{what}: t_s is not equally spaced (median step {dt:g} s, "
                            f"range {d.min():g}..{d.max():g} s)")
    return t, x, dt


def gradient_diff(t_s, x_m) -> tuple[np.ndarray, np.ndarray]:
    """numpy.gradient (second-order central differences); x_hat is x_m itself."""
    t, x, _ = _uniform(t_s, x_m, "gradient_diff")
    return x.copy(), np.gradient(x, t)


def savgol_diff(t_s, x_m, window_s: float, polyorder: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Savitzky-Golay smoothing and first derivative over `window_s` (s, odd sample count).

    Raises ParamsError if the window is shorter than polyorder + 2 samples or longer than
    the data.
    """
    t, x, dt = _uniform(t_s, x_m, "savgol_diff")
    n = _window_samples(window_s, dt, t[-1] - t[0] + dt, "savgol window_s",
                        minimum=polyorder + 2)
    n += 1 - n % 2
    if n > x.size:
        raise ParamsError(f"savgol window_s = {window_s:g} s exceeds the {x.size} samples")
    x_hat = _signal().savgol_filter(x, n, polyorder)
    v_hat = _signal().savgol_filter(x, n, polyorder, deriv=1, delta=dt)
    return x_hat, v_hat


def butter_diff(t_s, x_m, cutoff_hz: float, order: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Zero-phase Butterworth low-pass (scipy sosfiltfilt, odd padding) then numpy.gradient.

    Raises ParamsError if `cutoff_hz` is not below a quarter of the sample rate.
    """
    t, x, dt = _uniform(t_s, x_m, "butter_diff")
    if not 0 < cutoff_hz < 0.25 / dt:
        raise ParamsError(f"cutoff_hz = {cutoff_hz:g} Hz must be in (0, {0.25 / dt:g}) Hz")
    sos = _signal().butter(order, cutoff_hz, fs=1.0 / dt, output="sos")
    x_hat = _signal().sosfiltfilt(sos, x)
    return x_hat, np.gradient(x_hat, t)


def rts_diff(t_s, x_m, cutoff_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman filter + Rauch-Tung-Striebel smoother, vectorized.

    Model: constant velocity driven by white acceleration noise of spectral density q, position
    measured with noise variance r. Only q/r matters for the estimate; it is set from
    `cutoff_hz` (Hz) as q/r = (2 pi cutoff)^4 dt, which puts the smoother's -3 dB point near
    `cutoff_hz` at every sample rate. The gains are the steady-state ones (discrete Riccati
    equation), so both passes are linear time-invariant filters run by scipy.signal.lfilter;
    the filter starts and ends at rest at the first/last sample (the runs do).
    """
    t, x, dt = _uniform(t_s, x_m, "rts_diff")
    if not 0 < cutoff_hz < 0.25 / dt:
        raise ParamsError(f"cutoff_hz = {cutoff_hz:g} Hz must be in (0, {0.25 / dt:g}) Hz")
    F = np.array([[1.0, dt], [0.0, 1.0]])
    H = np.array([[1.0, 0.0]])
    q = (2.0 * np.pi * cutoff_hz) ** 4 * dt
    Q = q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
    R = np.array([[1.0]])
    P_pred = solve_discrete_are(F.T, H.T, Q, R)
    K = P_pred @ H.T / (H @ P_pred @ H.T + R)
    A = (np.eye(2) - K @ H) @ F
    P_filt = (np.eye(2) - K @ H) @ P_pred
    C = P_filt @ F.T @ np.linalg.inv(P_pred)
    # forward: s_k = A s_{k-1} + K z_k, output s_k
    num_f, den_f = _signal().ss2tf(A, K, A, K)
    xf = np.empty((2, x.size))
    for i in range(2):
        zi = _signal().lfilter_zi(num_f[i], den_f) * x[0] if i == 0 else np.zeros(len(den_f) - 1)
        xf[i] = _signal().lfilter(num_f[i], den_f, x, zi=zi)[0]
    # backward in reversed time: r_j = C r_{j-1} + (I - C F) u_j, u = reversed xf
    B = np.eye(2) - C @ F
    u = xf[:, ::-1]
    xs = np.zeros((2, x.size))
    for j in range(2):
        num_b, den_b = _signal().ss2tf(C, B, C, B, input=j)
        for i in range(2):
            zi = _signal().lfilter_zi(num_b[i], den_b) * u[j, 0]
            xs[i] += _signal().lfilter(num_b[i], den_b, u[j], zi=zi)[0]
    xs = xs[:, ::-1]
    return xs[0], xs[1]


def tv_diff(t_s, x_m, weight_m_s: float, iterations: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Total-variation-denoised derivative: argmin_v 1/2 |v - dx/dt|^2 + weight_m_s * TV(v).

    dx/dt is the forward difference (m/s); the problem is solved by Chambolle's projected
    iteration on the dual (vectorized, `iterations` fixed, so slow: for the comparison only).
    x_hat is the cumulative integral of v_hat from x_m[0]. Piecewise-constant velocity is its
    prior: it keeps corners sharp and turns ramps into staircases.
    """
    t, x, dt = _uniform(t_s, x_m, "tv_diff")
    if not weight_m_s > 0:
        raise ParamsError(f"weight_m_s = {weight_m_s!r} must be positive")
    g = np.diff(x) / dt
    p = np.zeros(g.size - 1)
    tau = 0.25
    for _ in range(iterations):
        v = g.copy()
        v[:-1] += p
        v[1:] -= p
        p = np.clip(p + tau * np.diff(v), -weight_m_s, weight_m_s)
    v = g.copy()
    v[:-1] += p
    v[1:] -= p
    # velocity at samples: average of the adjacent intervals
    v_hat = np.empty(x.size)
    v_hat[0], v_hat[-1] = v[0], v[-1]
    v_hat[1:-1] = 0.5 * (v[:-1] + v[1:])
    x_hat = x[0] + np.concatenate([[0.0], np.cumsum(v) * dt])
    return x_hat, v_hat
