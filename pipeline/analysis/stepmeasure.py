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

The interval comes from the noise that is there, as a parametric bootstrap: the crossing
polynomial's coefficients are drawn from a Gaussian with the covariance the window's own
residuals give (white, or AR(1) with their lag-1 correlation: the sandwich form), each draw
with its own noise variance from the estimate's scaled chi-square when the window is short;
the rest and end-stop medians are drawn from their order statistics (Beta draws); and the
crossing is found again for every draw (all draws at once: the fit is linear). Residuals are
not resampled. Model misfit of any first-order model plays no part in it.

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


def envelope(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(running max from the start, running min from the end) of x: both non-decreasing, so
    the first sample at or above a level and the last one below it are binary searches."""
    return np.maximum.accumulate(x), np.minimum.accumulate(x[::-1])[::-1]


def _first_estimate(t: np.ndarray, env, level: float) -> float:
    """Midpoint between the sample before the first one at or above `level` and the sample
    after the last one below it: brackets the noisy crossing of a rising response. NaN if the
    level is never reached."""
    run_max, rev_min = env
    i_first = int(np.searchsorted(run_max, level, side="left"))
    if i_first >= t.size:
        return math.nan
    i_last = max(int(np.searchsorted(rev_min, level, side="left")) - 1, i_first - 1)
    a = t[i_first - 1] if i_first > 0 else t[0]
    b = t[min(i_last + 1, t.size - 1)]
    return float(0.5 * (a + b))


MISFIT_RATIO = 6.0          # window residual sd over the sensor noise that marks a misfit
NOISE_FLOOR_FRACTION = 1e-4  # of the travel: the noise floor of noise-free records


def noise_sd_second_diff(x: np.ndarray) -> float:
    """Sensor noise sd from the second differences (MAD, robust to stick-slip jumps; for white
    noise var(d2) = 6 sigma^2; slope and smooth curvature drop out)."""
    d2 = np.diff(np.asarray(x, float), 2)
    if d2.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def local_crossing(t: np.ndarray, x: np.ndarray, level: float, half_width_m: float,
                   degree: int, min_samples: int, env=None) -> Crossing | None:
    """Crossing of `level` by a rising response from a local polynomial fit.

    The window: samples within half_width_m / (local speed) of a first estimate, widened to at
    least `min_samples`. env: `envelope(x)` when several levels of one response are measured.
    A window the polynomial cannot follow (residual sd above MISFIT_RATIO x the sensor noise
    from the second differences, floored at NOISE_FLOOR_FRACTION of the level: a run that
    sticks and slips across it, issue 25) is halved until it fits or holds `min_samples` (or
    is halved to nothing: a noise-free staircase whose window stays above `min_samples`).
    Returns None if the level is never reached or the fit does not rise.
    """
    env = envelope(x) if env is None else env
    noise = max(noise_sd_second_diff(x), NOISE_FLOOR_FRACTION * abs(level))
    hw = half_width_m
    c = _local_crossing(t, x, level, hw, degree, min_samples, env)
    while c is not None and c.resid_sd_m > MISFIT_RATIO * noise and c.n > min_samples:
        hw *= 0.5
        if hw == 0.0:                # halved to nothing: the window cannot shrink any more
            return c                 # (a noise-free staircase over min_samples + 1 samples)
        smaller = _local_crossing(t, x, level, hw, degree, min_samples, env)
        if smaller is None:          # no rising fit in the smaller window: keep the last one
            return c
        c = smaller
    return c


def _local_crossing(t: np.ndarray, x: np.ndarray, level: float, half_width_m: float,
                    degree: int, min_samples: int, env) -> Crossing | None:
    t0 = _first_estimate(t, env, level)
    if not math.isfinite(t0):
        return None
    n = t.size
    # local speed from the data: travel across +-half_width_m around the level
    lo_t = _first_estimate(t, env, level - half_width_m)
    hi_t = _first_estimate(t, env, level + half_width_m)
    lo_t = lo_t if math.isfinite(lo_t) else float(t[0])
    hi_t = hi_t if math.isfinite(hi_t) else float(t[-1])
    lo_t, hi_t = min(lo_t, t0), max(hi_t, t0)
    i_lo = int(np.searchsorted(t, lo_t, side="left"))
    i_hi = int(np.searchsorted(t, hi_t, side="right"))
    i0 = int(np.searchsorted(t, t0))
    if i_hi - i_lo < min_samples:
        grow = (min_samples - (i_hi - i_lo) + 1) // 2
        i_lo, i_hi = max(i_lo - grow, 0), min(i_hi + grow, n)
    i_lo, i_hi = min(i_lo, i0), max(i_hi, i0 + 1)
    if i_hi - i_lo < degree + 2:
        return None
    s = t[i_lo:i_hi] - t0
    xx = x[i_lo:i_hi]
    scale = max(float(np.max(np.abs(s))), 1e-12)
    vander = np.vander(s / scale, degree + 1)
    coef_u, *_ = np.linalg.lstsq(vander, xx, rcond=None)
    coef = coef_u / scale ** np.arange(degree, -1, -1)
    root = _root_near_zero(coef, level, float(s[0]), float(s[-1]))
    if root is None:
        return None
    resid = xx - vander @ coef_u
    dof = max(s.size - degree - 1, 1)
    speed = float(np.polyval(np.polyder(coef), root))
    return Crossing(t_s=t0 + root, speed_m_s=speed,
                    resid_sd_m=float(math.sqrt(resid @ resid / dof)), n=int(s.size),
                    i_lo=i_lo, i_hi=i_hi)


def _root_near_zero(coef: np.ndarray, level: float, s_lo: float, s_hi: float) -> float | None:
    """The rising root of polyval(coef, s) = level in [s_lo, s_hi] nearest 0 (Newton from the
    secant through the window's ends; the window spans one monotone crossing)."""
    c = np.array(coef, dtype=float)
    c[-1] -= level
    d = np.polyder(c)
    f_lo, f_hi = np.polyval(c, s_lo), np.polyval(c, s_hi)
    if not (f_lo < 0 < f_hi):
        return None
    r = s_lo - f_lo * (s_hi - s_lo) / (f_hi - f_lo)
    for _ in range(50):
        g = np.polyval(d, r)
        if not g > 0:
            break
        step = np.polyval(c, r) / g
        r -= step
        if abs(step) < 1e-13 * max(1.0, abs(s_hi - s_lo)):
            break
    if not (s_lo <= r <= s_hi and np.polyval(d, r) > 0 and abs(np.polyval(c, r)) <
            1e-9 * max(1.0, float(np.max(np.abs(c))))):
        # Newton left the window: bisection on the bracket
        a, b = s_lo, s_hi
        for _ in range(200):
            mid = 0.5 * (a + b)
            if np.polyval(c, mid) < 0:
                a = mid
            else:
                b = mid
        r = 0.5 * (a + b)
    return float(r)


def crossing_draws(t: np.ndarray, x: np.ndarray, cross: Crossing, levels: np.ndarray,
                   degree: int, rng: np.random.Generator,
                   noise_segments: tuple = ()) -> np.ndarray:
    """Bootstrap crossing times (s) of `levels` (one per draw, shape (B,)) for the window of
    `cross`: a noise-model bootstrap. The window's fitted polynomial plus white noise of the
    residuals' variance (leverage-corrected) and their AR(1) correlation (`ar1_phi`) is refitted
    for every draw; the fit is linear, so
    the refitted coefficients are the fitted ones plus N(0, s^2 (V'V)^-1) and are drawn
    directly; each draw scales them by sqrt(nu / chi^2_nu), the error of the window's own
    variance estimate (`variance_dof`: matters in short, shrunk windows). noise_segments:
    further noise-only samples (rest, end stop) pooled into the AR(1) estimate. Draws without a
    rising root within the window are NaN."""
    i_lo, i_hi = cross.i_lo, cross.i_hi
    t0 = cross.t_s
    s = t[i_lo:i_hi] - t0
    xx = x[i_lo:i_hi]
    vander = np.vander(s, degree + 1)                     # highest power first, like polyfit
    coef, *_ = np.linalg.lstsq(vander, xx, rcond=None)
    resid = xx - vander @ coef
    rss = float(resid @ resid)
    s2 = rss / max(s.size - degree - 1, 1)
    b = levels.size
    gram_inv = np.linalg.inv(vander.T @ vander)
    # coloured noise: AR(1) with the residuals' lag-1 autocorrelation (white: phi 0); the
    # coefficients' covariance is then the sandwich G V' R V G, R_ij = phi^|i - j|
    phi = ar1_phi((resid, vander), *noise_segments)
    cov = s2 * gram_inv
    if phi > 0:
        idx = np.arange(s.size)
        corr = phi ** np.abs(idx[:, None] - idx[None, :])
        meat = vander.T @ corr @ vander
        # the polynomial absorbs the slow part of correlated noise, so the residuals
        # understate its variance: E[RSS] = sigma^2 tr((I - H) R) = sigma^2 (n - tr(G V'RV)),
        # not sigma^2 (n - p) (issue 25: ~10 % narrow intervals at 200 Hz, phi 0.6)
        s2 = rss / max(ar1_resid_dof(gram_inv, meat, s.size), 1.0)
        cov = s2 * gram_inv @ meat @ gram_inv
    else:
        corr = None
    try:
        chol = np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        chol = np.zeros((degree + 1, degree + 1))
    z = chol @ rng.standard_normal((degree + 1, b))
    # the noise variance is itself estimated from the window's residuals: with few of them
    # (a window shrunk across stick-slip: 8-11 samples, 4-7 degrees of freedom, fewer still
    # for correlated noise) its error matters, so each draw takes its own variance from the
    # estimate's scaled chi-square (Satterthwaite's degrees of freedom of e'Me, M = I - H:
    # nu = tr(MR)^2 / tr((MR)^2); white: n - p): the draws are Student-t like, not normal
    nu = variance_dof(vander, gram_inv, corr)
    if nu < VARIANCE_DOF_EXACT:
        z = z * np.sqrt(nu / rng.chisquare(nu, b))[None, :]
    cstar = coef[:, None] + z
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


VARIANCE_DOF_EXACT = 1e4     # above this the residual variance counts as known


def variance_dof(vander: np.ndarray, gram_inv: np.ndarray, corr: np.ndarray | None) -> float:
    """Satterthwaite's degrees of freedom of the residual sum of squares e'Me of a
    least-squares fit on `vander` (M = I - V G V') under noise of correlation `corr` (None:
    white): tr(MR)^2 / tr((MR)^2); n - p for white noise."""
    n = vander.shape[0]
    m = np.eye(n) - vander @ gram_inv @ vander.T
    mr = m if corr is None else m @ corr
    den = float(np.sum(mr * mr.T))
    return float(np.trace(mr) ** 2 / den) if den > 0 else math.inf


def ar1_resid_dof(gram_inv: np.ndarray, meat: np.ndarray, n: int) -> float:
    """Expected residual sum of squares over sigma^2 of a least-squares fit (design V, G =
    (V'V)^-1, meat = V' R V) under noise of correlation R: tr((I - H) R) = n - tr(G V' R V)
    (diag R = 1). White noise: n - p."""
    return float(n - np.trace(gram_inv @ meat))


MAX_PHI_SEGMENT = 400      # samples of one segment used for the AR(1) estimate (the last ones)
SATURATED_SHARE = 0.2      # a segment with this share of samples at its min or max is clipped
MIN_PHI_SAMPLES = 30       # unclipped samples below which the clipped segments count too


def _saturated(r: np.ndarray) -> bool:
    """A sensor at its range end (e.g. a potentiometer at 0 at rest) repeats its extreme value:
    clipped noise has a lag-1 correlation of its own, not the noise's."""
    return bool(max(np.mean(r == r.min()), np.mean(r == r.max())) >= SATURATED_SHARE)


_GH_X, _GH_W = np.polynomial.hermite_e.hermegauss(64)    # nodes / weights for N(0, 1)
_GH_W = _GH_W / _GH_W.sum()


def _clipped_lag1_corr(rho: float, c: float) -> float:
    """Lag-1 correlation of U = max(X, c) for standard normal X_t, X_t+1 of correlation rho
    (a sensor clipped at its range end c, in units of the noise about the true value)."""
    from scipy.special import ndtr      # here: a stage that only reads fits needs no scipy

    def emax(mu, sd):          # E[max(Y, c)], Y ~ N(mu, sd^2)
        z = (c - mu) / sd
        return c * ndtr(z) + mu * (1.0 - ndtr(z)) + sd * np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)

    x = _GH_X
    u = np.maximum(x, c)
    m1 = float(_GH_W @ u)
    v = float(_GH_W @ (u * u)) - m1 * m1
    sd = math.sqrt(max(1.0 - rho * rho, 1e-12))
    cross = float(_GH_W @ (u * emax(rho * x, sd)))
    return (cross - m1 * m1) / v if v > 0 else math.nan


def censored_phi(r: np.ndarray, phi_max: float = 0.95) -> float:
    """phi of AR(1) noise seen through a sensor clipped at its range end (a segment with
    SATURATED_SHARE of its samples at its min or max: a potentiometer at 0 at rest, at full
    scale at the stop): clipping lowers the lag-1 correlation (0.53 for phi 0.6 when half the
    samples are clipped), so phi is where the correlation of the clipped Gaussian pair,
    clipped at the share of the segment at its end (`_clipped_lag1_corr`), equals the
    segment's raw lag-1 correlation. NaN for a segment clipped at both ends or constant."""
    r = np.asarray(r, float)
    lo, hi = float(np.mean(r == r.min())), float(np.mean(r == r.max()))
    if r.size < 8 or min(lo, hi) >= SATURATED_SHARE or max(lo, hi) >= 0.98:
        return math.nan
    y = r if lo >= hi else -r                 # clipped below
    share = max(lo, hi)
    from scipy.special import ndtri     # here: see _clipped_lag1_corr

    c = float(ndtri(share))
    d = y - y.mean()
    den = float(d @ d)
    if not den > 0:
        return math.nan
    target = float(d[1:] @ d[:-1]) / den
    if _clipped_lag1_corr(0.0, c) >= target:
        return 0.0
    if _clipped_lag1_corr(phi_max, c) <= target:
        return phi_max
    a, b = 0.0, phi_max
    for _ in range(30):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if _clipped_lag1_corr(mid, c) < target else (a, mid)
    return 0.5 * (a + b)


def _lag_sums(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """L_k = sum over |i - j| = k of (A B')_ij, k = 0 .. n-1 (A, B: n x p)."""
    n = a.shape[0]
    out = np.zeros(n)
    for col in range(a.shape[1]):
        corr = np.correlate(a[:, col], b[:, col], "full")   # [n-1+k] = sum_i a_{i+k} b_i
        out += corr[n - 1:]
        out[1:] += corr[n - 2::-1]
    return out


def _lag_moments(r: np.ndarray, design: np.ndarray | None) -> tuple[float, float, np.ndarray,
                                                                    np.ndarray]:
    """(num, den, d_k, c_k) of one segment: num = r_t r_{t-1} summed, den = r'r for the residuals
    r = M y of a projection M (centring, or the least-squares fit on `design`), and the
    coefficients of their expectations under AR(1) noise of unit variance:
    E[num] = sum_k d_k phi^k, E[den] = sum_k c_k phi^k (R_ij = phi^|i-j|)."""
    n = r.size
    v = np.ones((n, 1)) if design is None else np.asarray(design, float)
    q, _ = np.linalg.qr(v)
    # M = I - Q Q'; with S the symmetric lag-1 half-shift, E[num] = sum_ij (M S M)_ij R_ij and
    # E[den] = sum_ij M_ij R_ij; R_ij = phi^|i-j|, so only the sums along each lag are needed:
    # M S M = S - Q (SQ)' - (SQ) Q' + Q (Q'SQ) Q', each a sum of outer products (O(p n^2))
    sq = np.zeros_like(q)
    sq[:-1] += 0.5 * q[1:]
    sq[1:] += 0.5 * q[:-1]
    c = -_lag_sums(q, q)
    c[0] += n
    d = -2.0 * _lag_sums(q, sq) + _lag_sums(q, q @ (q.T @ sq))
    if n > 1:
        d[1] += n - 1
    return float(r[1:] @ r[:-1]), float(r @ r), d, c


def ar1_phi(*segments) -> float:
    """Lag-1 autocorrelation phi of AR(1) noise, pooled over residual segments (e.g. the rest
    samples, the settled samples and the crossing window's residuals), clipped to [0, 0.95]:
    about 0 for white noise (its sampling error then widens intervals slightly), phi for AR(1).

    A segment is an array (noise about its own mean: centred here) or (residuals, design) for
    the residuals of a least-squares fit on that design. The estimate is the moment one that
    accounts for the projection: phi solves num / den = E[num](phi) / E[den](phi), where num is
    the pooled lag-1 sum of the residuals and den their sum of squares; centring and a local
    polynomial both absorb the slow part of correlated noise, so the raw lag-1 ratio is biased
    low (issue 25: 0.50 for phi 0.6 in a 62-sample cubic window at 200 Hz). Segments at a
    sensor's range end (SATURATED_SHARE of their samples at the min or max) are left out
    unless fewer than MIN_PHI_SAMPLES unclipped samples remain (a short shrunk window alone
    says nothing): then phi is the size-weighted mean of the clipped segments' estimates, each
    corrected for its clipping (`censored_phi`; the raw lag-1 of clipped noise is low);
    a segment longer than MAX_PHI_SEGMENT uses its last samples (and its mean)."""
    parts = []
    for seg in segments:
        r, design = (seg if isinstance(seg, tuple) else (seg, None))
        r = np.asarray(r, float)
        keep = np.isfinite(r)
        r = r[keep]
        if design is not None:
            design = np.asarray(design, float)[keep]
        if r.size >= 3:
            parts.append((r, design))
    clean = [pr for pr in parts if not _saturated(pr[0])]
    if sum(pr[0].size for pr in clean) < MIN_PHI_SAMPLES:
        # too few unclipped samples (a shrunk window): the clipped segments, each corrected
        # for its clipping (`censored_phi`); else (none clipped) all of them as they are
        sat = [(pr[0].size, censored_phi(pr[0])) for pr in parts if _saturated(pr[0])]
        sat = [(n, v) for n, v in sat if math.isfinite(v)]
        if sat:
            return float(sum(n * v for n, v in sat) / sum(n for n, _ in sat))
        clean = []
    num = den = 0.0
    d_tot = c_tot = None
    n = 0
    for r, design in clean or parts:
        if r.size > MAX_PHI_SEGMENT:
            r = r[-MAX_PHI_SEGMENT:]
            design = None if design is None else design[-MAX_PHI_SEGMENT:]
        if design is None:
            r = r - r.mean()
        a, b, d, c = _lag_moments(r, design)
        num, den, n = num + a, den + b, n + r.size
        k = max(d.size, 0 if d_tot is None else d_tot.size)
        d_tot = np.pad(d, (0, k - d.size)) + (0 if d_tot is None else np.pad(d_tot, (0, k - d_tot.size)))
        c_tot = np.pad(c, (0, k - c.size)) + (0 if c_tot is None else np.pad(c_tot, (0, k - c_tot.size)))
    if n < 8 or den <= 0:
        return 0.0
    target = num / den

    def ratio(phi: float) -> float:
        w = phi ** np.arange(d_tot.size)
        return float(d_tot @ w / (c_tot @ w))

    lo, hi = 0.0, 0.95
    if ratio(lo) >= target:
        return 0.0
    if ratio(hi) <= target:
        return hi
    for _ in range(40):        # E[num] / E[den] rises with phi
        mid = 0.5 * (lo + hi)
        if ratio(mid) < target:
            lo = mid
        else:
            hi = mid
    return float(0.5 * (lo + hi))


def median_draws(values: np.ndarray, n_draws: int, rng: np.random.Generator,
                 phi: float = 0.0) -> np.ndarray:
    """Bootstrap medians of `values`, shape (n_draws,): the median of a resample of n values is
    the empirical quantile at the median of n uniforms, which is Beta(m, m) with m = (n + 1) / 2
    distributed; so one sort and n_draws Beta draws replace n_draws resamples of n values.
    phi: lag-1 autocorrelation of the noise; the values then count as the
    n (1 - phi) / (1 + phi) independent ones they are worth (m from that n)."""
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        return np.full(n_draws, np.nan)
    n_eff = max(v.size * (1.0 - phi) / (1.0 + phi), 1.0)
    m = (n_eff + 1) / 2.0
    u = rng.beta(m, m, size=n_draws)
    return v[np.minimum((u * v.size).astype(int), v.size - 1)]
