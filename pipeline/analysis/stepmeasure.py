"""Model-free step-response times: tau_c as the paper defines it, measured from the data.

tau_c is the time after the step at which the position reaches 1 - 1/e = 63.2 % of the way
from its rest value x0 to the asymptote, and the asymptote of a cylinder's step response is
its end stop (paper, section 5: the time constant of the step response). So

    level = x0 + 0.632 (x_stop - x0)

with x0 the median of the samples before the step and x_stop the median of the settled samples
at the end stop (or the stroke end from the metadata when the run never got there). The
crossing time is read off a least-squares polynomial (degree `crossing_degree`) fitted to the
samples in a time window around a first estimate of the crossing (the window spans
`crossing_window_fraction` of the travel on either side), so the estimate is interpolated
between samples and averages the sensor noise instead of following it.

The interval comes from the noise that is there: a residual bootstrap. The window's residuals
(white sensor noise plus quantization for a rig's potentiometer) are resampled onto the fitted
polynomial, the rest and end-stop samples are resampled for their medians, and the crossing
is found again for every draw (all draws at once: the fit is linear). Model misfit of any
first-order model plays no part in it.

Pure computation: arrays in, frozen results out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

ONE_MINUS_INV_E = 1.0 - math.exp(-1.0)


@dataclass(frozen=True)
class Crossing:
    """A level crossing measured by a local polynomial fit. Times in s from the step."""

    t_s: float
    speed_m_s: float          # slope of the local fit at the crossing
    resid_sd_m: float         # residual sd of the local fit (sensor noise + local misfit)
    n: int                    # samples in the window
    i_lo: int                 # window [i_lo, i_hi) into the arrays given
    i_hi: int


def _first_estimate(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """Midpoint between the first sample at or above `level` and the last one below it before
    that region ends: brackets the noisy crossing of a rising response. NaN if never reached."""
    above = x >= level
    if not above.any():
        return math.nan
    i_first = int(np.argmax(above))
    below = np.flatnonzero(~above)
    # the last sample below the level among those before the response stays above it for good
    later = below[below > i_first]
    i_last = int(later[-1]) if later.size else i_first - 1
    i_last = max(i_last, i_first - 1)
    a = t[i_first - 1] if i_first > 0 else t[0]
    b = t[min(i_last + 1, t.size - 1)]
    return float(0.5 * (a + b))


def local_crossing(t: np.ndarray, x: np.ndarray, level: float, half_width_m: float,
                   degree: int, min_samples: int) -> Crossing | None:
    """Crossing of `level` by a rising response from a local polynomial fit.

    The window: samples within half_width_m / (local speed) of a first estimate, widened to at
    least `min_samples`. Returns None if the level is never reached or the fit does not rise.
    """
    t0 = _first_estimate(t, x, level)
    if not math.isfinite(t0):
        return None
    n = t.size
    # local speed from the data: travel across +-half_width_m around the level
    lo_t = _first_estimate(t, x, level - half_width_m)
    hi_t = _first_estimate(t, x, level + half_width_m)
    lo_t = lo_t if math.isfinite(lo_t) else float(t[0])
    hi_t = hi_t if math.isfinite(hi_t) else float(t[-1])
    lo_t, hi_t = min(lo_t, t0), max(hi_t, t0)
    i_lo = int(np.searchsorted(t, lo_t, side="left"))
    i_hi = int(np.searchsorted(t, hi_t, side="right"))
    i0 = int(np.searchsorted(t, t0))
    while i_hi - i_lo < min_samples and (i_lo > 0 or i_hi < n):
        i_lo, i_hi = max(i_lo - 1, 0), min(i_hi + 1, n)
    i_lo, i_hi = min(i_lo, i0), max(i_hi, i0 + 1)
    if i_hi - i_lo < degree + 2:
        return None
    s = t[i_lo:i_hi] - t0
    xx = x[i_lo:i_hi]
    coef = np.polyfit(s, xx, degree)
    root = _root_near_zero(coef, level, float(s[0]), float(s[-1]))
    if root is None:
        return None
    resid = xx - np.polyval(coef, s)
    dof = max(s.size - degree - 1, 1)
    speed = float(np.polyval(np.polyder(coef), root))
    return Crossing(t_s=t0 + root, speed_m_s=speed,
                    resid_sd_m=float(math.sqrt(resid @ resid / dof)), n=int(s.size),
                    i_lo=i_lo, i_hi=i_hi)


def _root_near_zero(coef: np.ndarray, level: float, s_lo: float, s_hi: float) -> float | None:
    c = np.array(coef, dtype=float)
    c[-1] -= level
    roots = np.roots(c)
    real = roots[np.abs(roots.imag) < 1e-12 * max(1.0, abs(s_hi - s_lo))].real
    deriv = np.polyder(c)
    ok = [r for r in real if s_lo <= r <= s_hi and np.polyval(deriv, r) > 0]
    if not ok:
        return None
    return float(min(ok, key=abs))


def crossing_draws(t: np.ndarray, x: np.ndarray, cross: Crossing, levels: np.ndarray,
                   degree: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap crossing times (s) of `levels` (one per draw, shape (B,)) for the window of
    `cross`: the window's residuals resampled with replacement onto its fitted polynomial,
    refitted for every draw at once. Draws without a rising root within the window are NaN."""
    i_lo, i_hi = cross.i_lo, cross.i_hi
    t0 = cross.t_s
    s = t[i_lo:i_hi] - t0
    xx = x[i_lo:i_hi]
    vander = np.vander(s, degree + 1)                     # highest power first, like polyfit
    pinv = np.linalg.pinv(vander)
    coef = pinv @ xx
    fitted = vander @ coef
    resid = xx - fitted
    # residuals of a p-parameter fit are smaller than the noise: rescale (leverage correction)
    resid = resid * math.sqrt(s.size / max(s.size - degree - 1, 1))
    b = levels.size
    idx = rng.integers(0, s.size, size=(s.size, b))
    ystar = fitted[:, None] + resid[idx]
    cstar = pinv @ ystar                                   # (degree + 1, B)
    # the rising root nearest the first estimate: Newton from the fitted curve's own root,
    # vectorized over the draws (the polynomial is monotone across a crossing window)
    c = cstar.copy()
    c[-1] -= levels
    d = (np.arange(degree, 0, -1)[:, None] * c[:-1])          # derivative coefficients
    root0 = cross.t_s - t0
    r = np.full(b, root0)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for _ in range(20):
            f = np.zeros(b)
            for k in range(degree + 1):
                f = f * r + c[k]
            g = np.zeros(b)
            for k in range(degree):
                g = g * r + d[k]
            step = f / g
            r = r - step
            if np.nanmax(np.abs(step)) < 1e-12:
                break
        g = np.zeros(b)
        for k in range(degree):
            g = g * r + d[k]
    good = np.isfinite(r) & (r >= s[0]) & (r <= s[-1]) & (g > 0)
    out = np.where(good, r, np.nan)
    return t0 + out


def median_draws(values: np.ndarray, n_draws: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap medians of `values` (resampled with replacement), shape (n_draws,)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return np.full(n_draws, np.nan)
    idx = rng.integers(0, v.size, size=(n_draws, v.size))
    return np.median(v[idx], axis=1)
