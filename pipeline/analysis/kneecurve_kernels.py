"""The curve knee's arithmetic (pipeline/analysis/kneecurve.py), compiled with numba: the
weighted isotonic fit, the monotone cubic's slopes, the crossing of the threshold and the
Monte Carlo draws of curve_knee's interval.

Why compiled: curve_knee draws `interval_draws` (400) sets of level values and abscissae and
finds each one's crossing; in numpy each draw was some twenty small-array calls, a Python
pool-adjacent-violators loop and numpy.roots (an eigenvalue problem for a cubic): ~80 us a
draw, ~33 ms a curve, 1.0 s of the fit stage's 2.3 s and most of validate's what-if tables in
a `dvc exp run` of a knee parameter (issue 29). Here a draw costs a few microseconds.

The same numbers: compiled without fast-math (numba's default: no reassociation, no fused
multiply-add, IEEE division), each formula in the operation order of the numpy code it
replaced (kneecurve.py's docstrings say what each computes), and
- the flat level's mean summed as numpy's add.reduce sums a contiguous float64 array
  (`_np_sum`: pairwise, 8 accumulators from 8 elements on), divided by the count as np.mean
  does, so the same bits (tests/test_kneecurve_kernels.py checks it against numpy);
- the draw's order by a stable sort (mergesort), the one permutation numpy's stable argsort
  gives for distinct or tied values alike;
- the segment's crossing by bisection of the monotone cubic (the root where numpy.roots had
  found it, to the last bits instead of an eigenvalue solver's ~1e-15; no LAPACK call, so
  no BLAS kernel can change it).

The machine code is cached on disk by numba (as velocity_kernels.py's: NUMBA_CACHE_DIR, else
__pycache__ beside this file); kneecurve.py imports this module only when it computes a knee,
so a stage that takes its knees from the cache does not import numba (~0.25 s).
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.analysis.velocity_kernels import _jit     # the project's one numba decorator


# numpy's pairwise sum is compiled here and in strokes_kernels.py (_block_sum, _pairwise_sum),
# not imported from there: numba's on-disk cache of a function is checked against its own
# file only, so a kernel calling a compiled function of another file would keep the old
# machine code after that file changed. Both copies are held to numpy's bits by their tests.
@_jit
def _block_sum(a, lo, n):
    """numpy's pairwise_sum of a[lo:lo + n] for n <= 128: a running sum below 8 values, else
    8 accumulators, then the rest one by one."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    stop = n - (n % 8)
    while i < stop:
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
def _np_sum(a):
    """numpy's add.reduce of a contiguous float64 array: pairwise_sum, whose halves above 128
    values (the first rounded down to a multiple of 8) are summed here with an explicit stack
    instead of recursion (numba cannot load a cached recursive function reliably)."""
    n = a.size
    if n <= 128:
        return _block_sum(a, 0, n)
    depth = 64
    f_lo = np.empty(depth, np.int64)
    f_n = np.empty(depth, np.int64)
    f_state = np.empty(depth, np.int64)
    vals = np.empty(depth)
    top, nv = 0, 0
    f_lo[0], f_n[0], f_state[0] = 0, n, 0
    while top >= 0:
        lo, m = f_lo[top], f_n[top]
        if m <= 128:
            vals[nv] = _block_sum(a, lo, m)
            nv += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        if f_state[top] == 0:
            f_state[top] = 1
            top += 1
            f_lo[top], f_n[top], f_state[top] = lo, n2, 0
        elif f_state[top] == 1:
            f_state[top] = 2
            top += 1
            f_lo[top], f_n[top], f_state[top] = lo + n2, m - n2, 0
        else:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            top -= 1
    return vals[0]


@_jit
def masked_mean(v, mask):
    """np.mean(v[mask]) to the bit (NaN for an empty selection, as numpy's)."""
    sel = np.empty(v.size)
    k = 0
    for i in range(v.size):
        if mask[i]:
            sel[k] = v[i]
            k += 1
    return _np_sum(sel[:k]) / k if k else math.nan


@_jit
def isotonic(y, w):
    """Weighted isotonic (non-decreasing) least-squares fit of y: pool adjacent violators."""
    n = y.size
    vals = np.empty(n)
    wts = np.empty(n)
    cnt = np.empty(n, np.int64)
    top = -1
    for i in range(n):
        top += 1
        vals[top] = y[i]
        wts[top] = w[i]
        cnt[top] = 1
        while top > 0 and vals[top - 1] > vals[top]:
            wsum = wts[top - 1] + wts[top]
            vals[top - 1] = (vals[top - 1] * wts[top - 1] + vals[top] * wts[top]) / wsum
            wts[top - 1] = wsum
            cnt[top - 1] += cnt[top]
            top -= 1
    out = np.empty(n)
    k = 0
    for b in range(top + 1):
        for _ in range(cnt[b]):
            out[k] = vals[b]
            k += 1
    return out


@_jit
def _sign(x):
    if x > 0:
        return 1.0
    if x < 0:
        return -1.0
    if x == 0:
        return 0.0
    return math.nan


@_jit
def _edge(h0, h1, m0, m1):
    e = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
    if _sign(e) != _sign(m0):
        return 0.0
    if _sign(m0) != _sign(m1) and abs(e) > abs(3 * m0):
        return 3 * m0
    return e


@_jit
def pchip_slopes(x, y):
    """Derivatives of the monotone piecewise cubic Hermite interpolant (Fritsch-Carlson /
    Fritsch-Butland, as scipy.interpolate.PchipInterpolator) at the knots."""
    n = x.size
    if n < 2:
        raise ValueError("pchip_slopes needs at least two knots")
    h = np.empty(n - 1)
    m = np.empty(n - 1)
    for i in range(n - 1):
        h[i] = x[i + 1] - x[i]
        m[i] = (y[i + 1] - y[i]) / h[i]
    d = np.zeros(n)
    if n == 2:
        d[0] = m[0]
        d[1] = m[0]
        return d
    for i in range(n - 2):
        w1 = 2 * h[i + 1] + h[i]
        w2 = h[i + 1] + 2 * h[i]
        if _sign(m[i]) * _sign(m[i + 1]) > 0:
            d[i + 1] = (w1 + w2) / (w1 / m[i] + w2 / m[i + 1])
    d[0] = _edge(h[0], h[1], m[0], m[1])
    d[n - 1] = _edge(h[n - 2], h[n - 3], m[n - 2], m[n - 3])
    return d


@_jit
def monotone_curve(p, value, se):
    """(y, slopes): the weighted isotonic fit through the levels (weights 1 / se^2, se floored
    at max(se) x 1e-3 and at 1e-9; all se 0: equal weights) and the monotone cubic's slopes."""
    n = se.size
    w = np.ones(n)
    big = -math.inf
    anypos = False
    for i in range(n):
        if se[i] > 0:
            anypos = True
        if se[i] > big or math.isnan(se[i]):
            big = se[i]
    if anypos:
        floor = math.nan if math.isnan(big) else max(big * 1e-3, 1e-9)
        for i in range(n):
            s = se[i] if se[i] >= floor or math.isnan(se[i]) else floor
            w[i] = 1.0 / (s * s)
    y = isotonic(value, w)
    return y, pchip_slopes(p, y)


@_jit
def hermite_root(a, b, ya, yb, da, db, thr):
    """The p in [a, b] where the cubic Hermite segment (values ya, yb, slopes da, db; monotone
    non-decreasing) first reaches thr (ya < thr <= yb): bisection of H(t) - thr on [0, 1] to
    adjacent floats; the chord's t where the cubic does not reach thr inside [0, 1]."""
    h = b - a
    # H(t) = ya h00 + h da h10 + yb h01 + h db h11, t in [0, 1]
    c3 = 2 * ya + h * da - 2 * yb + h * db
    c2 = -3 * ya - 2 * h * da + 3 * yb - h * db
    c1 = h * da
    c0 = ya - thr
    if c0 >= 0:
        t = 0.0
    elif ((c3 + c2) + c1) + c0 < 0:
        t = (thr - ya) / (yb - ya)
    else:
        lo, hi = 0.0, 1.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if mid <= lo or mid >= hi:
                break
            if ((c3 * mid + c2) * mid + c1) * mid + c0 >= 0:
                hi = mid
            else:
                lo = mid
        t = hi
    return a + min(max(t, 0.0), 1.0) * h


@_jit
def crossings(p, v, se, flat, s):
    """(curve knee, chord knee, j, thr, flat level) for one set of level values and abscissae
    (p sorted). j: first level above the threshold on the monotone fit (-1: none)."""
    flat_lvl = masked_mean(v, flat)
    thr = flat_lvl * (1.0 + s)
    y, d = monotone_curve(p, v, se)
    j = -1
    for i in range(y.size):
        if y[i] > thr:
            j = i
            break
    if j < 0:
        return math.nan, math.nan, -1, thr, flat_lvl
    if j == 0:
        return p[0], p[0], 0, thr, flat_lvl
    k_curve = hermite_root(p[j - 1], p[j], y[j - 1], y[j], d[j - 1], d[j], thr)
    # the chord through the raw level values around the first raw crossing (design knee)
    jr = j
    for i in range(v.size):
        if v[i] > thr:
            jr = i
            break
    if jr == 0:
        k_chord = p[0]
    else:
        frac = (thr - v[jr - 1]) / (v[jr] - v[jr - 1])
        k_chord = p[jr - 1] + frac * (p[jr] - p[jr - 1])
    return k_curve, k_chord, j, thr, flat_lvl


@_jit
def draw_knees(p, pd_, vd, se, flat, s, u, top):
    """The knee of each Monte Carlo draw (curve_knee's interval): draw i's abscissae pd_[i]
    sorted (stable) with its values vd[i]; where two drawn abscissae tie or cross back, the
    levels' own p with vd[i] (and se, flat in the draw's order, as before); the curve knee
    plus u[i] times the curve-chord distance (the interpolation part), `top` where the draw
    never crosses, its first abscissa where it crosses at the first level."""
    draws, n = pd_.shape
    ks = np.empty(draws)
    for i in range(draws):
        order = np.argsort(pd_[i], kind="mergesort")
        pi = np.empty(n)
        vi = np.empty(n)
        sei = np.empty(n)
        fi = np.empty(n, np.bool_)
        for k in range(n):
            pi[k] = pd_[i, order[k]]
            vi[k] = vd[i, order[k]]
            sei[k] = se[order[k]]
            fi[k] = flat[order[k]]
        tie = False
        for k in range(n - 1):
            if pi[k + 1] - pi[k] <= 0:      # np.any(np.diff(pi) <= 0)
                tie = True
                break
        if tie:
            for k in range(n):
                pi[k] = p[k]
                vi[k] = vd[i, k]
        ki, kci, ji, _, _ = crossings(pi, vi, sei, fi, s)
        if ji > 0:
            ks[i] = ki + u[i] * abs(ki - kci)
        elif ji < 0:
            ks[i] = top
        else:
            ks[i] = pi[0]
    return ks


@_jit
def deterministic_knees(p, values, se, cen, flat, zse_flat, zse, s):
    """knee.deterministic_knee of one curve for each row of `values` (level values; the
    abscissae p, se, the censored and flat masks shared by every row): NaN where the
    threshold knee has no knee (no level above flat (1 + s), the first one at the first
    level or inside the flat region, or none above the threshold by more than the intervals:
    zse_flat = z x the flat level's se, zse = z x se) or where the monotone curve's crossing
    has none; else the curve's crossing (`crossings`). Here, not in a file of its own:
    numba's on-disk cache of a function is checked against its own file only, and this one
    calls `crossings` and `masked_mean`."""
    draws, n = values.shape
    out = np.empty(draws)
    for i in range(draws):
        out[i] = math.nan
        v = values[i]
        # threshold_knee (deterministic): its _threshold_crossing and status tests
        flat_lvl = masked_mean(v, flat)
        thr = flat_lvl * (1.0 + s)
        j = -1
        for k in range(n):
            if v[k] > thr:
                j = k
                break
        if j <= 0 or flat[j]:
            continue
        thr_hi = (flat_lvl + zse_flat) * (1 + s)
        beyond = False
        for k in range(j, n):
            lower = v[k] if cen[k] else v[k] - zse[k]
            if lower > thr_hi:
                beyond = True
                break
        if not beyond:
            continue
        # curve_knee (deterministic): the monotone curve's crossing
        kc, _, jc, _, _ = crossings(p, v, se, flat, s)
        if jc <= 0 or flat[jc]:
            continue
        out[i] = kc
    return out
