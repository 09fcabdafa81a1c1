"""stroke_table's per-stroke values of every stroke of a run in one compiled pass (numba).

`stroke_rows` is the per-stroke numpy loop stroke_table had (docs/kinematics.md): the same
floating-point operations (no fast-math: IEEE division, no contraction), numpy's pairwise
summation for the means and sums and np.median's middle values, so the table is the same to
the bit (tests/test_strokes_compiled.py keeps the loop as the reference). Its own module, as
stickslip_kernels: importing numba takes ~0.4 s, and modules that only need strokes' rules
(the report, through stickslip) do not pay it.
"""
from __future__ import annotations

import numpy as np

from pipeline.analysis.velocity_kernels import _jit


@_jit
def _block_sum(a, lo, n):
    """numpy's pairwise_sum of a[lo:lo + n] for n <= 128: one by one below 8, else 8
    accumulators and the rest one by one."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    m = n - n % 8
    i = 8
    while i < m:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_jit
def _pairwise_sum(a, lo, n):
    """numpy's pairwise summation of a[lo:lo + n] (add.reduce of a contiguous float64 array:
    blocks of at most 128 summed by _block_sum; above, the halves (the first a multiple of 8)
    summed apart and added), so a mean is numpy's to the bit. Without recursion: numba's
    cache of a recursive function crashed the process that loaded it."""
    if n <= 128:
        return _block_sum(a, lo, n)
    f_lo = np.empty(64, dtype=np.int64)       # the pending halves, depth-first
    f_n = np.empty(64, dtype=np.int64)
    f_state = np.empty(64, dtype=np.int64)    # 0: left half next, 1: right half, 2: add
    sums = np.empty(64)
    sp, vp = 1, 0
    f_lo[0], f_n[0], f_state[0] = lo, n, 0
    while sp:
        top = sp - 1
        flo, fn = f_lo[top], f_n[top]
        if fn <= 128:
            sums[vp] = _block_sum(a, flo, fn)
            vp += 1
            sp -= 1
            continue
        n2 = fn // 2
        n2 -= n2 % 8
        if f_state[top] == 0:
            f_state[top] = 1
            f_lo[sp], f_n[sp], f_state[sp] = flo, n2, 0
            sp += 1
        elif f_state[top] == 1:
            f_state[top] = 2
            f_lo[sp], f_n[sp], f_state[sp] = flo + n2, fn - n2, 0
            sp += 1
        else:
            sums[vp - 2] = sums[vp - 2] + sums[vp - 1]
            vp -= 1
            sp -= 1
    return sums[0]


@_jit
def _sum(a, n):
    """np.add.reduce(a[:n]) (its initial 0.0, then the pairwise sum)."""
    return 0.0 + _pairwise_sum(a, 0, n)


@_jit
def _bisect_right(t, value):
    """np.searchsorted(t, value, side="right") of an increasing t."""
    lo, hi = 0, t.size
    while lo < hi:
        mid = (lo + hi) // 2
        if value < t[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@_jit
def _window_median(p, t, t_end, window_s, buf):
    """Median of the finite p with t in (t_end - window_s, t_end] (at least the sample at
    the window's start index); NaN if there is none. np.median's values: the middle one, or
    the mean of the two middle ones."""
    lo = _bisect_right(t, t_end - window_s)
    hi = max(_bisect_right(t, t_end), lo + 1)
    n = 0
    for i in range(lo, min(hi, p.size)):
        if np.isfinite(p[i]):
            buf[n] = p[i]
            n += 1
    if n == 0:
        return np.nan
    s = np.sort(buf[:n])
    m = n // 2
    if n % 2:                       # np.median: the mean of the middle one or two
        return _sum(s[m:], 1) / 1.0
    return _sum(s[m - 1:], 2) / 2.0


@_jit
def stroke_rows(t, x, v, p, steps, gs, starts, ends, dirs, stroke_m, tol, band_lo, band_hi,
                 window_s, x_start, x_end, reached, peak, mean_v, t90, p0, p1, n_gap, gap_s):
    """stroke_table's per-stroke values of the strokes [starts[k], ends[k]) in direction
    dirs[k] (+1 extend, -1 retract), into the output arrays: the same floating-point
    operations as numpy's (IEEE, no fast-math; means by numpy's pairwise sum)."""
    longest = 1
    for k in range(starts.size):
        longest = max(longest, ends[k] - starts[k])
    buf = np.empty(p.size)          # np.empty: pages are touched only as far as used
    big = np.empty(longest)
    for k in range(starts.size):
        a, b, d = starts[k], ends[k], dirs[k]
        target = stroke_m if d > 0 else 0.0
        xs0 = np.nan
        for i in range(a, b):
            if np.isfinite(x[i]):
                xs0 = x[i]
                break
        xs1 = np.nan
        for i in range(b - 1, a - 1, -1):
            if np.isfinite(x[i]):
                xs1 = x[i]
                break
        x_start[k], x_end[k] = xs0, xs1
        i_reach = b - a
        for i in range(a, b):
            if d * (x[i] - target) >= -tol:
                i_reach = i - a
                break
        reached[k] = i_reach < b - a
        pk_band, pk_all = -np.inf, -np.inf
        n_band, n_all, n_mean = 0, 0, 0
        for i in range(a, b):
            dv = d * v[i]
            if not np.isfinite(dv):
                continue
            n_all += 1
            if dv > pk_all:
                pk_all = dv
            f = x[i] / stroke_m if d > 0 else 1.0 - x[i] / stroke_m
            if f >= band_lo and f <= band_hi:
                n_band += 1
                if dv > pk_band:
                    pk_band = dv
                if i - a < i_reach:
                    big[n_mean] = dv
                    n_mean += 1
        peak[k] = pk_band if n_band else (pk_all if n_all else np.nan)
        mean_v[k] = _sum(big, n_mean) / n_mean if n_mean else np.nan
        way = d * (target - xs0)
        t90[k] = np.nan
        if way > tol:
            for i in range(a, b):
                if d * (x[i] - xs0) >= 0.9 * way:
                    t90[k] = t[i] - t[a]
                    break
        p0[k] = _window_median(p, t, t[a], window_s, buf)
        p1[k] = _window_median(p, t, t[b - 1], window_s, buf)
        ng = 0
        for i in range(a, min(b, gs.size)):
            if gs[i]:
                big[ng] = steps[i]
                ng += 1
        n_gap[k] = ng
        gap_s[k] = _sum(big, ng)             # 0.0 when there is none
