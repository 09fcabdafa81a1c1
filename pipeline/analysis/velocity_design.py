"""The velocity filter's coefficients and start states without scipy.signal: the Butterworth
low-pass design (`butter_lowpass`, scipy.signal.butter(order, cutoff_hz, fs=fs_hz)), `lfiltic`
and a one-dimensional `lfilter` with a state, for the few short arrays velocity.py builds them
from (the coefficients, the pads' start states, the tail map).

Why not scipy.signal: importing it costs ~0.9 s of CPU in each process (its package imports
scipy.stats and parses thousands of docstrings), as much as the whole velocity of a one-hour
log; a night's kinematics stage that analyses one new log paid it for these few arrays.

Why the same bits: each function is scipy 1.17's code for the arguments velocity.py passes
(`_filter_design.iirfilter` -> `buttap`, `lp2lp_zpk`, `bilinear_zpk`, `zpk2tf` and
`_polyutils.poly`; `_signaltools.lfiltic`), the same numpy operations in the same order;
`lfilter` is velocity_kernels' `_pass`, scipy's `_linear_filter` loop compiled without
fast-math (the loop the velocity's own passes run, velocity_kernels.py). The results are
compared bit for bit with scipy.signal over orders, cut-offs and sample rates by
tests/test_velocity_design.py; a scipy that designs otherwise fails that test, not a night.
"""
from __future__ import annotations

import numpy as np

from pipeline.errors import ParamsError


def _poly(zeros: np.ndarray) -> np.ndarray:
    """scipy.signal._polyutils.poly (numpy's np.poly, 1-D): the monic polynomial of the roots;
    real when the complex roots come in conjugate pairs."""
    if zeros.shape[0] == 0:
        return np.asarray(1.0, dtype=np.real(zeros).dtype)
    a = np.ones((1,), dtype=zeros.dtype)
    one = np.ones_like(zeros[0])
    for zero in zeros:
        a = np.convolve(a, np.stack((one, -zero)), mode="full")
    if np.iscomplexobj(a):
        roots = np.asarray(zeros, dtype=np.complex128)
        if np.all(np.sort(np.imag(roots)) == np.sort(np.imag(np.conj(roots)))):
            a = np.asarray(np.real(a), copy=True)
    return a


def butter_lowpass(order: int, cutoff_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the digital Butterworth low-pass of `order` with its -3 dB point at
    `cutoff_hz`, for samples at `fs_hz`: scipy.signal.butter(order, cutoff_hz, fs=fs_hz)."""
    if abs(int(order)) != order or order < 1:
        raise ParamsError(f"Butterworth order {order!r} must be a positive integer")
    wn = np.asarray(cutoff_hz, dtype=np.float64)
    wn = wn / (float(fs_hz) / 2)
    if not (0 < wn < 1):
        raise ParamsError(f"low-pass cut-off {cutoff_hz!r} Hz must be in (0, {fs_hz / 2:g}) Hz "
                          f"(half the sample rate {fs_hz:g} Hz)")
    # buttap: the analog prototype (no zeros; poles on the unit circle, the middle one real)
    z = np.asarray([], dtype=np.float64)
    m = np.arange(-order + 1, order, 2, dtype=np.float64)
    p = -np.exp(1j * np.pi * m / (2 * order))
    k = 1.0
    fs = 2.0
    warped = 2 * fs * np.tan(np.pi * wn / fs)
    # lp2lp_zpk
    wo = float(warped)
    degree = p.shape[0] - z.shape[0]
    z, p, k = wo * z, wo * p, k * wo ** degree
    # bilinear_zpk
    fs2 = 2.0 * fs
    z_z = (fs2 + z) / (fs2 - z)
    p_z = (fs2 + p) / (fs2 - p)
    z_z = np.concatenate((z_z, -np.ones(degree)))
    k_z = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    # zpk2tf
    k_z = np.asarray(k_z, dtype=np.result_type(np.real(z_z), np.real(p_z), k_z))
    b = np.multiply(np.atleast_1d(k_z), _poly(z_z))
    a = np.atleast_1d(np.asarray(_poly(p_z)))
    return b, a


def lfiltic(b: np.ndarray, a: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """scipy.signal.lfiltic(b, a, y, x) for float 1-D arrays: the lfilter state after the
    past outputs y and inputs x (most recent first)."""
    n, m = a.shape[0] - 1, b.shape[0] - 1
    k = max(m, n)
    x = np.asarray(x, dtype=np.float64)
    if x.size < m:
        x = np.concatenate((x, np.zeros(m - x.size)))
    y = np.asarray(y, dtype=np.float64)
    zi = np.zeros(k, dtype=np.float64)
    if y.size < n:
        y = np.concatenate((y, np.zeros(n - y.size)))
    for j in range(m):
        zi[j] = np.sum(b[j + 1:] * x[:m - j], axis=0)
    for j in range(n):
        zi[j] -= np.sum(a[j + 1:] * y[:n - j], axis=0)
    if a[0] != 1.0:
        zi /= a[0]
    return zi


def lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray,
            zi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.lfilter(b, a, x, zi=zi) for a float 1-D x with len(b) == len(a) > 1:
    (y, final state). The direct form II transposed loop (velocity_kernels._pass, compiled:
    a tail map's pad is ~1700 samples, ~20 ms a call in Python), the coefficients divided by
    a[0] once, as scipy's _linear_filter does:
    y = z0 + b0 x; z_j = z_{j+1} + x b_{j+1} - y a_{j+1}; z_last = x b_n - y a_n."""
    from pipeline.analysis.velocity_kernels import _pass

    b, a = np.asarray(b, dtype=np.float64), np.asarray(a, dtype=np.float64)
    if not (b.ndim == a.ndim == 1 and b.shape[0] == a.shape[0] > 1):
        raise ValueError(f"lfilter: b and a must be 1-D of one length > 1 (b {b.shape}, "
                         f"a {a.shape})")
    z = np.array(zi, dtype=np.float64)          # a copy: _pass leaves the final state in it
    if z.shape != (b.shape[0] - 1,):
        raise ValueError(f"lfilter: state of shape {z.shape} for a filter of order "
                         f"{b.shape[0] - 1}")
    f = np.array(x, dtype=np.float64)           # filtered in place
    _pass(b / a[0], a / a[0], z, f, 0, f.shape[0], 1)
    return f, z
