"""Velocity from sampled position: the pipeline's method, gap handling and the noise floor.

The method the pipeline uses (`segmented_velocity`, chosen by measurement against the
differentiators of pipeline/analysis/differentiators.py, see docs/kinematics.md and
bench/compare_differentiators.py) is a zero-phase low-pass (Butterworth,
forward and backward) applied piecewise:

1. the run is cut into segments at gaps (a time step longer than `gap_factor` x the median
   step: the one gap rule, pipeline/analysis/sampling.py, that ingest counts with) and at
   dropouts (NaN in x_m); velocity is never computed across a cut. Unevenly spaced segments
   are interpolated onto an even grid of the median step, filtered there and read back at the
   sample times (FLAG_IRREGULAR beside a step off the median by > `jitter_fraction`);
2. each segment is cut again at *velocity breaks* near the ends of its travel (within
   `break_end_zone_fraction` of its lowest / highest position): samples where the slope of a
   straight line fitted over `break_window_s` after the sample differs from the one fitted
   before it by more than `break_jump_m_s` (end-stop impacts, where velocity drops to zero
   within a few ms, and the sharpest stroke starts); a smoother that runs across such a corner
   smears it over its whole window. Mid-travel corners (sticks, breakaways) are not cut: a
   piston's velocity is continuous there, and a cut made it jump (issue 27);
3. each piece is padded at both ends with the tangent, at its end sample, of the quadratic
   fitted over its first/last `edge_fit_s` (a straight line where that is fewer than 6
   samples), filtered forward and backward, and differentiated by central differences. The
   pads are endless: each pass starts in the steady state that an endless ramp leaves, so no
   pad is laid out and the pieces are filtered independently, as the rows of a few 2-D
   lfilter calls (pieces of similar length together), shared out to threads on long runs
   if asked (`workers`).

Samples within `gap_margin_s` of a gap or dropout are flagged FLAG_NEAR_GAP. The noise floor is
the RMS of the estimated velocity over still periods (|v| below `still_v_m_s` for at least
`still_min_s`, in which the true velocity is zero).
"""
from __future__ import annotations

import functools
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from pipeline.analysis import velocity_design
from pipeline.analysis.lm import cholesky_solve, fsum_dot
from pipeline.analysis.sampling import (GAP_FACTOR, JITTER_FRACTION, MEDIAN_SUBSAMPLE, gap_steps,
                                        median_step)
from pipeline.errors import AnalysisError, ParamsError


def _signal():
    """scipy.signal, for the other differentiators (differentiators.py); the velocity path
    itself does not import it (velocity_design.py: its design and short filters in numpy,
    the same bits): it costs ~0.9 s of CPU per process."""
    from scipy import signal

    return signal


def _kernels():
    """velocity_kernels (numba), imported where first used, like scipy.signal: importing numba
    costs ~0.5 s of CPU that code needing only this module's parameter classes need not pay."""
    from pipeline.analysis import velocity_kernels

    return velocity_kernels


# Bits of the `flags` column of a velocity table (uint8).
FLAG_DROPOUT = 1    # x_m is NaN at this sample (sensor dropout): no estimate
FLAG_NEAR_GAP = 2   # within gap_margin_s of a gap or dropout: estimate from one side only
FLAG_BREAK = 4      # a detected velocity break (end-stop impact, sharp start) is at this sample
FLAG_STILL = 8      # part of a still period used for the noise floor
FLAG_SHORT = 16     # segment between gaps too short to differentiate: no estimate
FLAG_IRREGULAR = 32  # next to a sample interval off the median by > jitter_fraction (not a gap)

UNIFORM_TOLERANCE = 0.01   # steps within 1 % of the median: evenly spaced (filtered as they are)

METHOD_NAME = "segmented zero-phase Butterworth low-pass + central difference"


# --------------------------------------------------------------------------------------------
# settings

@dataclass(frozen=True)
class VelocityParams:
    """Settings of `segmented_velocity` (params.yaml `kinematics.velocity`). Units in names."""

    cutoff_hz: float = 8.0          # -3 dB of one pass, -6 dB of the forward-backward low-pass
    filter_order: int = 2           # Butterworth order of one pass (1..4)
    break_window_s: float = 0.04    # one-sided line fits for break detection
    break_jump_m_s: float = 0.12    # slope difference that makes a break
    break_end_zone_fraction: float = 0.03   # breaks within this x the travel of its ends only
    edge_fit_s: float = 0.05        # line fitted at each piece end for padding
    gap_factor: float = GAP_FACTOR  # a time step > gap_factor x median step is a gap
                                    # (params.yaml ingest.gap_factor: one rule, sampling.py)
    jitter_fraction: float = JITTER_FRACTION   # |step - median| above this x median: irregular
    gap_margin_s: float = 0.05      # samples this close to a gap are flagged
    still_v_m_s: float = 0.02       # |v| below this ...
    still_min_s: float = 0.2        # ... for at least this long is a still period

    def check(self, where: str = "kinematics.velocity") -> None:
        """Check values that do not depend on the data. Raises ParamsError naming the key."""
        positive = ("cutoff_hz", "break_window_s", "break_jump_m_s", "edge_fit_s",
                    "still_v_m_s", "still_min_s")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be a positive number")
        if not (math.isfinite(self.break_end_zone_fraction)
                and 0 <= self.break_end_zone_fraction <= 0.5):
            raise ParamsError(f"{where}.break_end_zone_fraction = "
                              f"{self.break_end_zone_fraction!r} must be in [0, 0.5]")
        if not 1 <= self.filter_order <= 4:
            raise ParamsError(f"{where}.filter_order = {self.filter_order!r} must be 1..4")
        if not (math.isfinite(self.gap_factor) and self.gap_factor > 1.0):
            raise ParamsError(f"{where}.gap_factor = {self.gap_factor!r} must be > 1")
        if not (math.isfinite(self.jitter_fraction) and 0 < self.jitter_fraction < 1):
            raise ParamsError(f"{where}.jitter_fraction = {self.jitter_fraction!r} must be in "
                              f"(0, 1)")
        if not (math.isfinite(self.gap_margin_s) and self.gap_margin_s >= 0):
            raise ParamsError(f"{where}.gap_margin_s = {self.gap_margin_s!r} must be >= 0")

    def check_for(self, dt_s: float, duration_s: float,
                  where: str = "kinematics.velocity") -> None:
        """Check the settings against a run's sample step and duration (s).

        Raises ParamsError if a window (break_window_s, edge_fit_s, still_min_s) is shorter
        than the method needs (3 samples for a line fit, 2 for a still period; a cutoff at or
        above a quarter of the sample rate, or below one period per run) or longer than the run.
        """
        fs = 1.0 / dt_s
        if self.cutoff_hz >= fs / 4.0:
            raise ParamsError(f"{where}.cutoff_hz = {self.cutoff_hz:g} Hz is not below a "
                              f"quarter of the sample rate {fs:g} Hz")
        if self.cutoff_hz * duration_s < 1.0:
            raise ParamsError(f"{where}.cutoff_hz = {self.cutoff_hz:g} Hz: one period "
                              f"(1/cutoff) is longer than the run ({duration_s:g} s)")
        for name in ("break_window_s", "edge_fit_s"):
            _window_samples(getattr(self, name), dt_s, duration_s, f"{where}.{name}", minimum=3)
        _window_samples(self.still_min_s, dt_s, duration_s, f"{where}.still_min_s", minimum=2)


def _window_samples(window_s: float, dt_s: float, duration_s: float, where: str,
                    minimum: int) -> int:
    """Window in samples (rounded); ParamsError if below `minimum` or above the run."""
    if window_s > duration_s:
        raise ParamsError(f"{where} = {window_s:g} s is longer than the run ({duration_s:g} s)")
    n = int(round(window_s / dt_s))
    if n < minimum:
        raise ParamsError(f"{where} = {window_s:g} s is {n} sample(s) at {1.0 / dt_s:g} Hz; "
                          f"the method needs at least {minimum} ({minimum * dt_s:g} s)")
    return n


# --------------------------------------------------------------------------------------------
# the result and the method

@dataclass(frozen=True)
class VelocityResult:
    """Output of `segmented_velocity`; arrays have the input's length.

    x_hat_m (m), v_m_s (m/s; NaN at dropouts and in too-short segments), flags (uint8, FLAG_*),
    breaks (indices of detected velocity breaks), gaps (number of gaps: intervals longer than
    gap_factor x the median, the rule ingest counts with), gap_steps, irregular_steps,
    dropout_runs,
    dt_s (median sample step, s), noise_floor_m_s (RMS of v over still periods; NaN if none),
    still_s (total still time used, s), x_noise_m (RMS of x_m - x_hat_m over still periods).
    """

    x_hat_m: np.ndarray
    v_m_s: np.ndarray
    flags: np.ndarray
    breaks: np.ndarray
    gaps: int
    dt_s: float
    noise_floor_m_s: float
    still_s: float
    x_noise_m: float
    gap_steps: np.ndarray | None = None    # bool per interval (n - 1): the interval is a gap
    irregular_steps: int = 0               # intervals flagged FLAG_IRREGULAR
    dropout_runs: int = 0                  # runs of NaN positions (cuts that are not gaps)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the runs of True in a boolean array."""
    change = np.flatnonzero(mask[1:] != mask[:-1]) + 1
    bounds = np.concatenate([[0], change, [mask.size]])
    first_true = bool(mask[0]) if mask.size else False
    starts = bounds[0 if first_true else 1:-1:2]
    ends = bounds[1 if first_true else 2::2]
    return starts, ends


def _block_jump(x: np.ndarray, h: int, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Slope change (per sample) at samples i = 2h, 2h + stride, ..., from four block means.

    J_i = ((B4 - B3) - (B2 - B1)) / h^2 with B1 = mean x[i-2h:i-h], B2 = mean x[i-h:i],
    B3 = mean x[i+1:i+1+h], B4 = mean x[i+1+h:i+1+2h]: for a corner at i between lines of
    slopes s1 and s2 (per sample) it is exactly s2 - s1, and it stays so for corners within
    +-h of i, which is why a stride up to h still finds every corner. Returns (i, J_i).
    The block sums are differences of one prefix sum (numpy.cumsum's order), compiled
    (velocity_kernels.py: the same bits as the numpy version before it).
    """
    n = x.size
    if n < 4 * h + 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    i = np.arange(2 * h, n - 2 * h - 1, stride)
    return i, _kernels().block_jump(np.ascontiguousarray(x, dtype=float), h, stride, 2 * h, i.size)


def _masked_lines(x: np.ndarray, a: np.ndarray, length: np.ndarray, m: int):
    """LS lines through x[a_i : a_i + min(m, length_i)] for many windows at once.

    Returns (mean, slope per sample, centre index) per window; slope 0 for 1-sample windows.
    """
    mm = np.minimum(m, length)
    j = np.arange(m)[None, :]
    valid = j < mm[:, None]
    idx = np.minimum(a[:, None] + j, x.size - 1)
    vals = np.where(valid, x[idx], 0.0)
    cnt = mm.astype(float)
    mean = vals.sum(axis=1) / cnt
    jbar = (cnt - 1) / 2.0
    dj = np.where(valid, j - jbar[:, None], 0.0)
    sxx = (dj * dj).sum(axis=1)
    sxy = (dj * (vals - mean[:, None])).sum(axis=1)
    slope = np.divide(sxy, sxx, out=np.zeros_like(sxy), where=sxx > 0)
    return mean, slope, a + jbar


def _find_breaks(x: np.ndarray, w: int, jump: float, cuts: np.ndarray) -> np.ndarray:
    """Velocity breaks of x: the index of the last sample before each corner.

    |J| (`_block_jump`, blocks of h = w/2 samples, evaluated every h/2 samples) above `jump`
    (per sample) marks a candidate; candidates whose blocks would cross one of `cuts` (a cut
    after that index) are dropped; of candidates of one sign closer than 2 w (or of any sign
    closer than 2 h) the larger is kept. The
    corner is placed where the line fitted over w samples before the candidate (at least 8
    where the speed drops) meets the line fitted over as many after it (both clear of the +-h
    samples where J cannot tell the corner apart, and of neighbouring corners), so that a
    corner between two samples is assigned to the correct side.
    """
    h = max(2, w // 2)
    stride = max(1, h // 2)
    i, jv = _block_jump(x, h, stride)
    d = np.abs(jv)
    over = d > jump
    if not over.any():
        return np.zeros(0, dtype=np.int64)
    ci, cj = i[over], jv[over]
    if cuts.size:
        # drop candidates whose blocks span a cut: cut c lies in [i - 2h, i + 2h]
        k = np.searchsorted(cuts, ci - 2 * h)
        hit = (k < cuts.size) & (cuts[np.minimum(k, cuts.size - 1)] <= ci + 2 * h)
        ci, cj = ci[~hit], cj[~hit]
    # one candidate per run of neighbouring same-sign exceedances: its largest |J|
    if ci.size > 1:
        pos = cj > 0
        newc = np.ones(ci.size, dtype=bool)
        newc[1:] = (np.diff(ci) > stride) | (pos[1:] != pos[:-1])
        cid = np.cumsum(newc) - 1
        order = np.lexsort((-np.abs(cj), cid))
        firsts = order[np.concatenate([[0], np.flatnonzero(np.diff(cid[order])) + 1])]
        ci, cj = ci[firsts], cj[firsts]
    # merge candidates of the same sign closer than 2 w (one corner seen from several
    # samples); corners of opposite sign (a stop and a restart) stay apart if more than 2 h
    c, jc = _kernels().merge_candidates(np.ascontiguousarray(ci, dtype=np.int64),
                               np.ascontiguousarray(cj, dtype=float), w, h)
    # J is flat within +-h of a corner: fit lines clear of that zone and intersect them; the
    # lines stop short of the neighbouring corners (a short stick has two corners close by)
    prev = np.concatenate([[-h - 1], c[:-1]])
    nxt = np.concatenate([c[1:], [x.size + h]])
    # where the speed drops (an impact, a stick) both sides are straight: fit over at least
    # 8 samples (w is only 4 at 100 Hz); where it rises (a start) the far side curves: w only
    l0 = np.maximum(c - h - w, 0)
    _, s_before, _ = _masked_lines(x, l0, np.maximum(c - h - l0, 1), w)
    wl = np.where(np.abs(s_before + jc) < np.abs(s_before), max(w, 8), w)
    l_start = np.maximum(c - h - wl, prev + h + 1)
    l_len = c - h - l_start
    r_start = c + h + 1
    r_len = np.minimum(c + h + 1 + wl, nxt - h) - r_start
    ok = (l_start >= 0) & (l_len >= 3) & (r_len >= 3) & (r_start + r_len <= x.size)
    cc = c[ok]
    if cc.size:
        ml, sl, kl = _masked_lines(x, l_start[ok], l_len[ok], max(w, 8))
        mr, sr, kr = _masked_lines(x, r_start[ok], r_len[ok], max(w, 8))
        # intersection: ml + sl (k - kl) = mr + sr (k - kr)
        den = sl - sr
        kc = np.divide(mr - ml + sl * kl - sr * kr, den, out=cc.astype(float), where=den != 0)
        c[ok] = np.clip(np.floor(kc), cc - h - 1, cc + h).astype(np.int64)
    return c


@functools.lru_cache(maxsize=16)
def _quadratic_weights(m: int) -> np.ndarray:
    """(m, 2) weights w with value a = sum_j x_j w[j, 0] and slope b = sum_j x_j w[j, 1] of
    the least-squares quadratic a + b u + c u^2 over u = 0 .. m-1: rows 0 and 1 of
    (V'V)^-1 V'. V'V holds integer power sums (exact); its inverse's columns by a Cholesky in
    plain floats (pipeline/analysis/lm.py): no LAPACK, the same bits on every machine."""
    sums = [float(sum(u ** p for u in range(m))) for p in range(5)]
    vtv = [[sums[i + k] for k in range(3)] for i in range(3)]
    inv = [cholesky_solve(vtv, [1.0 if i == c else 0.0 for i in range(3)]) for c in range(3)]
    if any(col is None for col in inv):
        raise AnalysisError(f"edge fit over {m} samples: the quadratic's normal matrix is "
                            f"singular")
    w = np.empty((m, 2))
    for u in range(m):
        powers = (1.0, float(u), float(u * u))
        for r in range(2):          # inv is symmetric: inv[c][r] = (V'V)^-1[r][c]
            w[u, r] = math.fsum(inv[c][r] * powers[c] for c in range(3))
    w.flags.writeable = False          # cached: one array per m, shared by every call
    return w


def _batched_spd_solve(M: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x with M[i] x[i] = rhs[i] for a stack of small symmetric positive definite matrices
    (n, k, k): a Cholesky written out in element-wise numpy operations in a fixed order (each
    entry of the stack computed alone, like plain floats), not LAPACK's batched solve whose
    last bits follow the BLAS kernel."""
    n, k = rhs.shape
    low = np.zeros((n, k, k))
    for i in range(k):
        for j in range(i + 1):
            d = M[:, i, j].copy()
            for q in range(j):
                d -= low[:, i, q] * low[:, j, q]
            if i == j:
                low[:, i, i] = np.sqrt(d)
            else:
                low[:, i, j] = d / low[:, j, j]
    y = np.empty((n, k))
    for i in range(k):
        d = rhs[:, i].copy()
        for q in range(i):
            d -= low[:, i, q] * y[:, q]
        y[:, i] = d / low[:, i, i]
    xs = np.empty((n, k))
    for i in reversed(range(k)):
        d = y[:, i].copy()
        for q in range(i + 1, k):
            d -= low[:, q, i] * xs[:, q]
        xs[:, i] = d / low[:, i, i]
    return xs


def _edge_tangent(x: np.ndarray, edge: np.ndarray, length: np.ndarray, m: int, left: bool):
    """Value and slope (per sample) at a piece end from a LS quadratic over its min(m, len)
    end samples (a line where fewer than 6). `edge` is the piece start (left) or end (right,
    exclusive)."""
    mm = np.minimum(m, length)
    j = np.arange(m)[None, :]
    full = mm == m
    if m >= 6 and full.any() and not full.all():
        a = np.empty(edge.size)
        b = np.empty(edge.size)
        a[full], b[full] = _edge_tangent(x, edge[full], length[full], m, left)
        a[~full], b[~full] = _edge_tangent(x, edge[~full], length[~full], m, left)
        return a, b
    if m >= 6 and full.all():
        # full windows share one normal matrix: one matrix product
        # fixed order (a BLAS matmul sums as its kernel likes), compiled
        return _kernels().edge_sums(np.ascontiguousarray(x, dtype=float),
                           np.ascontiguousarray(edge, dtype=np.int64),
                           _quadratic_weights(m), left)
    valid = j < mm[:, None]
    if left:
        idx = edge[:, None] + j                     # j = 0 is the end sample
    else:
        idx = edge[:, None] - 1 - j
    vals = np.where(valid, x[np.clip(idx, 0, x.size - 1)], 0.0)
    u = np.where(valid, j.astype(float), 0.0)      # distance from the end, samples
    w = valid.astype(float)
    quad = mm >= 6
    # weighted normal equations for a + b u + c u^2 (c = 0 where not quad)
    s0 = w.sum(1); s1 = (w * u).sum(1); s2 = (w * u * u).sum(1)
    s3 = (w * u ** 3).sum(1); s4 = (w * u ** 4).sum(1)
    t0 = (w * vals).sum(1); t1 = (w * u * vals).sum(1); t2 = (w * u * u * vals).sum(1)
    a = np.empty(edge.size); b = np.empty(edge.size)
    for q in (True, False):
        sel = quad == q
        if not sel.any():
            continue
        if q:
            M = np.stack([np.stack([s0, s1, s2], -1), np.stack([s1, s2, s3], -1),
                          np.stack([s2, s3, s4], -1)], -2)[sel]
            rhs = np.stack([t0, t1, t2], -1)[sel]
        else:
            M = np.stack([np.stack([s0, s1], -1), np.stack([s1, s2], -1)], -2)[sel]
            rhs = np.stack([t0, t1], -1)[sel]
            one = s0[sel] == 1
            M[one] = np.array([[1.0, 0.0], [0.0, 1.0]])
        coef = _batched_spd_solve(M, rhs)
        a[sel], b[sel] = coef[:, 0], coef[:, 1]
    # slope along increasing index: u runs inward at the left end, outward... at the right
    # end u counts backwards, so d/dk = -d/du
    return a, (b if left else -b)


def _ramp_zi(b: np.ndarray, a: np.ndarray, u0: float, slope: float) -> np.ndarray:
    """lfilter state for a filter (DC gain 1) that has seen the ramp u_k = u0 + slope k forever.

    Its output then is the ramp delayed by the group delay at DC, D = sum(k b_k)/sum(b_k) -
    sum(k a_k)/sum(a_k) samples.
    """
    k = np.arange(max(len(a), len(b)))
    d = float((k[:len(b)] * b).sum() / b.sum() - (k[:len(a)] * a).sum() / a.sum())
    j = np.arange(1, max(len(a), len(b)))
    u_past = u0 - slope * j
    return velocity_design.lfiltic(b, a, u_past - slope * d, u_past)


GROUP_RATIO = 1.1       # rows filtered by one lfilter call differ in length by at most 10 %
SPLIT_MIN = 200_000     # samples below which the rows are not shared out to threads


@functools.lru_cache(maxsize=4)
def _pool(workers: int) -> ThreadPoolExecutor:
    """One pool of `workers` threads for the whole process (the compiled kernels release the
    GIL): a pool started per call costs more than a part of a short run gains."""
    return ThreadPoolExecutor(max_workers=workers, thread_name_prefix="aircap-velocity")


os.register_at_fork(after_in_child=_pool.cache_clear)  # a forked child has none of its threads


def _in_parts(fn, bounds: list[int], workers: int) -> list:
    """[fn(lo, hi) for the consecutive parts of `bounds`], the parts run by `workers` threads
    (fn(lo, hi) in this thread when there is one part)."""
    parts = [(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]
    if len(parts) <= 1 or workers <= 1:
        return [fn(lo, hi) for lo, hi in parts]
    return [job.result() for job in [_pool(workers).submit(fn, lo, hi) for lo, hi in parts]]


def _even_bounds(n: int, workers: int) -> list[int]:
    """0 = b_0 < ... < b_k = n: k = workers parts of about equal length (one below SPLIT_MIN)."""
    k = max(1, min(int(workers), n // (SPLIT_MIN // 2))) if n >= SPLIT_MIN else 1
    return [n * i // k for i in range(k + 1)]


def _scan_steps(t: np.ndarray, x: np.ndarray, dt: float, workers: int):
    """velocity_kernels.scan_steps over parts of the run (one sample of overlap for the steps
    between parts): the smallest step is the smallest of the parts' (NaN if any is NaN), a
    long step or a non-finite position in any part is one in the run: the same values."""
    bounds = _even_bounds(t.size, workers)
    res = _in_parts(lambda lo, hi: _kernels().scan_steps(t[lo:min(hi + 1, t.size)], x[lo:hi],
                                                         dt, UNIFORM_TOLERANCE),
                    bounds, workers)
    mins = [r[0] for r in res]
    s_min = math.nan if any(m != m for m in mins) else min(mins)
    return s_min, any(r[1] for r in res), all(r[2] for r in res)


def _runs_of_slow(v: np.ndarray, still: float, flags: np.ndarray, exclude: int, workers: int):
    """velocity_kernels.runs_of_slow over parts of the run; a run that reaches the end of one
    part and the start of the next is joined (also over several parts): the same runs as one
    pass."""
    bounds = _even_bounds(v.size, workers)
    res = _in_parts(lambda lo, hi: _kernels().runs_of_slow(v[lo:hi], still, flags[lo:hi],
                                                           exclude), bounds, workers)
    if len(res) == 1:
        return res[0]
    a = np.concatenate([r[0] + lo for lo, r in zip(bounds, res)])
    b = np.concatenate([r[1] + lo for lo, r in zip(bounds, res)])
    # within a part a non-slow sample lies between two runs: a run ending where the next
    # starts was cut by a part bound
    join = b[:-1] == a[1:]
    return a[np.r_[True, ~join]], b[np.r_[~join, True]]
TAIL_TAU = 60.0         # length of the explicit ramp behind the tail map, time constants


def _ramp_basis(b: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(Z_value, Z_slope): the lfilter state of the ramp steady state (`_ramp_zi`) at a
    sample of value u0 and slope s (per sample) is u0 Z_value + s Z_slope (it is linear)."""
    return _ramp_zi(b, a, 1.0, 0.0), _ramp_zi(b, a, 0.0, 1.0)


def _tail_map(b: np.ndarray, a: np.ndarray, tau: float) -> np.ndarray:
    """Matrix G (order x (order + 2)) of the backward pass's start over an endless right pad.

    A row ends with its first right pad sample (value x1 + s at position len, x1 the tangent's
    value at the last data sample, s its slope per sample); the pad goes on as x1 + s (1 + i)
    for ever. The backward pass's state before that last sample, having run from far out in
    the steady state of the (delayed) ramp the forward pass makes of the pad, is linear in
    [forward state after the last sample, x1, s]: G times that vector. G is found by running
    the four unit cases over TAIL_TAU time constants of explicit pad (its error decays as
    exp(-TAIL_TAU)).
    """
    nz = max(len(a), len(b)) - 1
    length = int(math.ceil(TAIL_TAU * tau)) + 2
    i = np.arange(1, length + 1, dtype=float)
    G = np.empty((nz, nz + 2))
    for col in range(nz + 2):
        zf = np.zeros(nz)
        x1 = s = 0.0
        if col < nz:
            zf[col] = 1.0
        elif col == nz:
            x1 = 1.0
        else:
            s = 1.0
        f = velocity_design.lfilter(b, a, x1 + s * (1.0 + i), zf)[0]
        G[:, col] = velocity_design.lfilter(b, a, f[::-1], _ramp_zi(b, a, f[-1], -s))[1]
    return G


def _segmented_filtfilt(x: np.ndarray, starts: np.ndarray, ends: np.ndarray, ba,
                        m: int, dt: float, workers: int = 1,
                        split_min: int = SPLIT_MIN) -> tuple[np.ndarray, np.ndarray]:
    """Forward-backward filter each piece [starts[i], ends[i]) of x separately.

    Each piece is filtered as if it lay between endless pads of the tangent at its first/last
    sample (of the quadratic fitted over its first/last `m` samples; a line where fewer than
    6): the passes start in the steady state such a pad leaves (`_ramp_basis`, `_tail_map`),
    so no pad is laid out beyond the row width and nothing of one piece reaches another. The
    passes are compiled (velocity_kernels.filter_pieces, `ba`: the (b, a) coefficients of one
    pass); with `workers` > 1 and at least `split_min` samples, the pieces are shared out to
    threads (the result does not depend on it: each piece is computed alone).
    Returns (x_hat, v_hat) for the samples of x; v_hat by central differences with step dt
    (at a piece end the neighbour is the pad sample, i.e. the fitted tangent).
    """
    lengths = ends - starts
    x0, sl = _edge_tangent(x, starts, lengths, m, left=True)
    x1, sr = _edge_tangent(x, ends, lengths, m, left=False)
    b, a = ba
    tau = 1.0 / (-math.log(float(np.max(np.abs(np.roots(a))))))    # samples
    zv, zs = _ramp_basis(b, a)
    G = _tail_map(b, a, tau)
    # pieces whose lengths differ by less than GROUP_RATIO share a row width (the longest + 2);
    # the pads before a piece fill its row (the rows of one 2-D lfilter call until this
    # version: the same widths keep the same bits)
    key = np.floor(np.log(lengths) / math.log(GROUP_RATIO)).astype(np.int64)
    k0 = int(key.min())
    gmax = np.zeros(int(key.max()) - k0 + 1, dtype=np.int64)
    np.maximum.at(gmax, key - k0, lengths)
    widths = gmax[key - k0] + 2
    starts = np.ascontiguousarray(starts, dtype=np.int64)
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    # lfilter divides the coefficients by a[0] once; so does this
    bn = np.ascontiguousarray(b / a[0], dtype=float)
    an = np.ascontiguousarray(a / a[0], dtype=float)
    xc = np.ascontiguousarray(x, dtype=float)
    xs = np.empty(x.size)
    vs = np.empty(x.size)
    c = 0.5 / dt
    order = np.argsort(widths, kind="stable")       # pieces of one width side by side
    args = (xc, starts, lengths, widths, x0, sl, x1, sr, bn, an, zv, zs, G, order)
    nw = max(1, min(int(workers), starts.size)) if x.size >= split_min else 1
    if nw == 1:
        _kernels().filter_pieces(*args, 0, starts.size, c, xs, vs)
    else:
        # ranges of the order of about equal row samples, one per thread; each piece is
        # computed alone, so the split does not change a bit
        cum = np.cumsum(widths[order])
        cuts = np.searchsorted(cum, cum[-1] * np.arange(1, nw) / nw) + 1
        bounds = [0] + np.minimum(cuts, starts.size).tolist() + [starts.size]
        _in_parts(lambda lo, hi: _kernels().filter_pieces(*args, lo, hi, c, xs, vs), bounds, nw)
    return xs, vs


def segmented_velocity(t_s, x_m, params: VelocityParams,
                       workers: int = 1) -> VelocityResult:
    """Velocity of a run: split at gaps, dropouts and velocity breaks, filter each piece.

    Parameters
    ----------
    t_s : 1-D array, s, strictly increasing (gaps allowed: a step > gap_factor x median step)
    x_m : 1-D array, m, NaN where the sensor dropped out
    params : VelocityParams (settings in s, Hz, m/s)
    workers : threads for the filter passes of runs of SPLIT_MIN samples or more (default 1:
        on the shared 2-core machine 2 threads gained 2-6 % with a core free and mostly lost
        7-17 % with both busy, docs/kinematics.md); the result is the same to the bit (each piece is
        filtered alone, whichever thread takes it)

    The filter assumes equal steps inside a segment (the median step dt; jitter below
    gap_factor is ignored). Returns a VelocityResult (see there). Raises AnalysisError if t_s
    is not strictly increasing or has fewer than 3 finite positions, and ParamsError if a
    setting does not fit the run's sample rate or duration (VelocityParams.check_for).
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    if t.ndim != 1 or t.shape != x.shape:
        raise AnalysisError(f"segmented_velocity: t_s and x_m must be 1-D of equal length, "
                            f"got {t.shape} and {x.shape}")
    n = t.size
    if n < 3:
        raise AnalysisError(f"segmented_velocity: needs at least 3 samples, got {n}")
    # one compiled pass: the smallest step, whether any step is longer than (1 +
    # UNIFORM_TOLERANCE) x the median (none means no gap either, gap_factor > 1, and with
    # s_min even spacing: the filter's assumption), whether every position is finite
    k = max(1, (n - 1) // MEDIAN_SUBSAMPLE)
    dt = median_step(t[1::k] - t[:-1:k])       # = median_step(np.diff(t)): the same subsample
    workers = int(workers)
    if workers < 1:
        raise ParamsError(f"segmented_velocity: workers = {workers} must be >= 1")
    s_min, any_long, all_valid = _scan_steps(t, x, dt, workers)
    if not (np.isfinite(t[0]) and np.isfinite(t[-1]) and s_min > 0 and math.isfinite(dt)):
        raise AnalysisError("segmented_velocity: t_s must be finite and strictly increasing")
    duration = float(t[-1] - t[0] + dt)
    params.check_for(dt, duration)
    flags = np.zeros(n, dtype=np.uint8)
    valid = None if all_valid else np.isfinite(x)
    uneven = s_min < (1 - UNIFORM_TOLERANCE) * dt
    steps = np.diff(t) if (any_long or uneven) else None
    if any_long:
        long_ = steps > (1 + UNIFORM_TOLERANCE) * dt
        gap = gap_steps(steps, dt, params.gap_factor)    # the one gap rule (sampling.py)
        n_gaps = int(np.count_nonzero(gap))
        uneven = uneven or bool((long_ & ~gap).any())
    else:
        gap, n_gaps = np.zeros(n - 1, dtype=bool), 0
    n_irregular = 0
    if uneven:
        jit = ~gap & (np.abs(steps - dt) > params.jitter_fraction * dt)
        n_irregular = int(np.count_nonzero(jit))
        if n_irregular:
            flags[:-1][jit] |= FLAG_IRREGULAR
            flags[1:][jit] |= FLAG_IRREGULAR
    if all_valid:
        idx = None
        xv = x
        tv = t
        cut = gap
    else:
        if valid.sum() < 3:
            raise AnalysisError(f"segmented_velocity: only {int(valid.sum())} finite positions")
        flags[~valid] |= FLAG_DROPOUT
        idx = np.flatnonzero(valid)                   # compressed -> original index
        xv = x[idx]
        tv = t[idx]
        # a cut between consecutive valid samples if a gap or a dropout lies between them
        cut = (np.diff(idx) > 1) | gap[idx[:-1]]
    cuts = np.flatnonzero(cut)                        # cut after compressed index c
    seg_starts = np.concatenate([[0], cuts + 1])
    seg_ends = np.concatenate([cuts + 1, [xv.size]])
    if cuts.size:
        orig = (lambda j: j) if idx is None else (lambda j: idx[j])
        lo = np.searchsorted(t, t[orig(cuts)] - params.gap_margin_s, side="left")
        hi = np.searchsorted(t, t[orig(cuts + 1)] + params.gap_margin_s, side="right")
        for a, b in zip(lo.tolist(), hi.tolist()):
            flags[a:b] |= FLAG_NEAR_GAP

    if uneven:
        # the filter needs even steps: each segment goes onto its own even grid of step dt
        # (linear interpolation; it keeps the slope between samples, so an uneven step makes
        # no velocity spike), is filtered there and read back at the sample times
        xh, vh, breaks_c = _resampled(tv, xv, seg_starts, seg_ends, dt, params, workers)
    else:
        xh, vh, breaks_c = _filter_even(xv, cuts, seg_starts, dt, params, workers)
    seg_len = seg_ends - seg_starts
    if (seg_len < 3).any():
        short = np.repeat(seg_len < 3, seg_len)
        vh[short] = np.nan
    if idx is None:
        x_hat, v_full = xh, vh
        breaks = breaks_c
    else:
        x_hat = np.full(n, np.nan)
        v_full = np.full(n, np.nan)
        x_hat[idx] = xh
        v_full[idx] = vh
        breaks = idx[breaks_c]
    if (seg_len < 3).any():
        flags[np.isfinite(x) & np.isnan(v_full)] |= FLAG_SHORT
    flags[breaks] |= FLAG_BREAK

    floor, still_s, x_noise = noise_floor(t, x, x_hat, v_full, params.still_v_m_s,
                                          params.still_min_s, flags, dt_s=dt,
                                          exclude_flagged=not (all_valid and n_gaps == 0),
                                          workers=workers)
    return VelocityResult(x_hat_m=x_hat, v_m_s=v_full, flags=flags, breaks=breaks, gaps=n_gaps,
                          dt_s=dt, noise_floor_m_s=floor, still_s=still_s, x_noise_m=x_noise,
                          gap_steps=gap, irregular_steps=n_irregular,
                          dropout_runs=0 if all_valid else int(_runs(~valid)[0].size))


def _filter_even(xv: np.ndarray, cuts: np.ndarray, seg_starts: np.ndarray, dt: float,
                 params: VelocityParams, workers: int):
    """Breaks, pieces and the filter on evenly spaced samples xv with cuts after `cuts`.
    Returns (x_hat, v_hat, break indices)."""
    w = int(round(params.break_window_s / dt))
    breaks_c = _find_breaks(xv, w, params.break_jump_m_s * dt, cuts)
    if breaks_c.size:
        # only a corner at an end of the travel (an end-stop impact, a start from the stop)
        # is a true velocity jump; mid-travel (a stick, a slip) the velocity is continuous, and
        # a cut there would make it jump (issue 27: 0.012 -> 0.210 m/s within 1 ms)
        # the ends of the travel of each segment between gaps (so nothing after a gap changes
        # the velocity before it)
        if seg_starts.size == 1:
            lo, hi = np.array([xv.min()]), np.array([xv.max()])
        else:
            lo = np.minimum.reduceat(xv, seg_starts)
            hi = np.maximum.reduceat(xv, seg_starts)
        seg = np.searchsorted(seg_starts, breaks_c, side="right") - 1
        zone = params.break_end_zone_fraction * (hi - lo)[seg]
        xb = xv[breaks_c]
        breaks_c = breaks_c[(xb <= lo[seg] + zone) | (xb >= hi[seg] - zone)]
    # a break at index i ends a piece after i (the corner belongs to the left piece)
    piece_starts = np.unique(np.concatenate([seg_starts, breaks_c + 1]))
    piece_starts = piece_starts[piece_starts < xv.size]
    piece_ends = np.concatenate([piece_starts[1:], [xv.size]])
    ba = velocity_design.butter_lowpass(params.filter_order, params.cutoff_hz, 1.0 / dt)
    m = int(round(params.edge_fit_s / dt))
    # every piece is filtered on its own (pieces end at gaps and dropouts too), so nothing
    # crosses a gap, a dropout or a break
    xh, vh = _segmented_filtfilt(xv, piece_starts, piece_ends, ba, m, dt, workers)
    return xh, vh, breaks_c


def _resampled(tv: np.ndarray, xv: np.ndarray, seg_starts: np.ndarray, seg_ends: np.ndarray,
               dt: float, params: VelocityParams, workers: int):
    """`_filter_even` for unevenly spaced samples: every segment [seg_starts[i], seg_ends[i])
    is interpolated linearly onto the grid t0 + k dt (k = 0 .. its span / dt), the grids are
    filtered (cut between segments), and x_hat, v are interpolated back at the sample times.
    A break on the grid is reported at the last sample at or before it."""
    grids, offs = [], [0]
    for a, b in zip(seg_starts.tolist(), seg_ends.tolist()):
        k = int(math.floor((tv[b - 1] - tv[a]) / dt + 1e-9)) + 1
        g = tv[a] + dt * np.arange(k)
        grids.append(g)
        offs.append(offs[-1] + k)
    tg = np.concatenate(grids)
    xg = np.concatenate([np.interp(g, tv[a:b], xv[a:b])
                         for g, a, b in zip(grids, seg_starts.tolist(), seg_ends.tolist())])
    offs = np.asarray(offs)
    gcuts = offs[1:-1] - 1
    xhg, vhg, bg = _filter_even(xg, gcuts, offs[:-1], dt, params, workers)
    xh = np.empty(xv.size)
    vh = np.empty(xv.size)
    for i, (a, b) in enumerate(zip(seg_starts.tolist(), seg_ends.tolist())):
        ga, gb = int(offs[i]), int(offs[i + 1])
        xh[a:b] = np.interp(tv[a:b], tg[ga:gb], xhg[ga:gb])
        vh[a:b] = np.interp(tv[a:b], tg[ga:gb], vhg[ga:gb])
    breaks = np.unique(np.clip(np.searchsorted(tv, tg[bg], side="right") - 1, 0, xv.size - 1))
    return xh, vh, breaks.astype(np.int64)


def noise_floor(t_s, x_m, x_hat_m, v_m_s, still_v_m_s: float, still_min_s: float,
                flags: np.ndarray | None = None, dt_s: float | None = None,
                exclude_flagged: bool = True, workers: int = 1) -> tuple[float, float, float]:
    """Velocity noise floor from still periods.

    A still period is a run of samples with |v| < still_v_m_s (m/s) lasting at least
    still_min_s (s), not flagged near a gap; its first and last quarter are dropped so that the
    approach to rest is not counted. Returns (RMS of v over still periods in m/s, total still
    time in s, RMS of x_m - x_hat_m there in m); (NaN, 0.0, NaN) when the run has no still
    period. Sets FLAG_STILL in `flags` (modified in place, if given); with exclude_flagged,
    samples flagged near a gap or dropout are not still. The sums of squares are correctly
    rounded (the bits of math.fsum, compiled: velocity_kernels.py), so no BLAS kernel's order
    and no split over `workers` threads can change them.
    """
    t = np.asarray(t_s, dtype=float)
    v = np.ascontiguousarray(v_m_s, dtype=float)
    x = np.ascontiguousarray(x_m, dtype=float)
    xh = np.ascontiguousarray(x_hat_m, dtype=float)
    own = flags if flags is not None else np.zeros(v.size, dtype=np.uint8)
    exclude = (FLAG_NEAR_GAP | FLAG_DROPOUT) if (flags is not None and exclude_flagged) else 0
    a, b = _runs_of_slow(v, float(still_v_m_s), own, exclude, workers)
    keep = t[np.maximum(b - 1, 0)] - t[a] >= still_min_s
    a, b = a[keep], b[keep]
    if a.size == 0:
        return math.nan, 0.0, math.nan
    q = (b - a) // 4
    a, b = a + q, b - q
    dt = float(np.median(np.diff(t))) if dt_s is None else dt_s
    keep = b > a
    a, b = a[keep], b[keep]
    if a.size == 0:
        return math.nan, 0.0, math.nan
    ss_v, ss_r, cnt = _still_sums(v, x, xh, a, b, own, workers)
    return math.sqrt(ss_v / cnt), cnt * dt, math.sqrt(ss_r / cnt)


def exact_value(bins: np.ndarray) -> float:
    """The correctly rounded float of the exact sum held in an accumulator of
    velocity_kernels (bins[e] x 2^(e - 1075)): Python's integer true division rounds
    correctly (half to even), as math.fsum does."""
    nz = np.flatnonzero(bins)
    big = sum(int(bins[e]) << int(e) for e in nz.tolist())
    return big / (1 << 1075)


def _still_sums(v, x, xh, a, b, flags, workers: int) -> tuple[float, float, int]:
    """(sum of v^2, sum of (x - xh)^2, count) over the ranges [a_i, b_i), correctly rounded
    (math.fsum's bits); FLAG_STILL set there. With workers > 1 the ranges are split in parts
    whose exact integer accumulators are added exactly (the same bits as one sum)."""
    nw = max(1, min(int(workers), a.size)) if int((b - a).sum()) >= SPLIT_MIN else 1
    cum = np.cumsum(b - a)
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, nw) / nw) + 1
    bounds = [0] + np.minimum(cuts, a.size).tolist() + [a.size]
    parts = [(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:]) if hi > lo]

    def part(lo_hi):
        lo, hi = lo_hi
        bins_vv = np.zeros(_kernels().BINS, dtype=np.int64)
        bins_rr = np.zeros(_kernels().BINS, dtype=np.int64)
        cnt, finite = _kernels().still_bins(v, x, xh, a[lo:hi], b[lo:hi], flags, FLAG_STILL,
                                   bins_vv, bins_rr)
        return cnt, bins_vv, bins_rr, finite

    results = _in_parts(lambda lo, hi: part((lo, hi)), bounds, len(parts))
    cnt = sum(r[0] for r in results)
    if not all(r[3] for r in results):       # inf or NaN: math.fsum's own rules
        mask = np.zeros(v.size, dtype=bool)
        for lo, hi in zip(a.tolist(), b.tolist()):
            mask[lo:hi] = True
        r = x[mask] - xh[mask]
        return fsum_dot(v[mask], v[mask]), fsum_dot(r, r), cnt
    # the parts' accumulators added as Python integers: exact
    ss_v = exact_value(np.sum([r[1] for r in results], axis=0)) if len(results) > 1 \
        else exact_value(results[0][1])
    ss_r = exact_value(np.sum([r[2] for r in results], axis=0)) if len(results) > 1 \
        else exact_value(results[0][2])
    return ss_v, ss_r, cnt
