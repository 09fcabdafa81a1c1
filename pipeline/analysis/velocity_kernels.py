"""The velocity filter's inner loops, compiled with numba: the same operations, in the same
order, as the numpy / scipy code they replace, so the results are the same to the bit.

Why compiled: one hour at 1 kHz is 3.6 M samples; in numpy and scipy's `lfilter` the filter
passes, the row layout around them, the prefix sum of the break search and the exact sums of
the noise floor each swept the whole run one or more times (21 M samples/s). Here each is one
loop (docs/kinematics.md, "Throughput").

Why the same bits: every function is compiled without fast-math (numba's default: no
reassociation, no fused multiply-add contraction, IEEE division), and spelled in the operation
order of the code it replaces:
- `filter_pieces`: scipy.signal.lfilter's direct form II transposed loop (scipy/signal/
  _lfilter.c: y = z0 + b0 x; z_j = z_{j+1} + x b_{j+1} - y a_{j+1}; z_last = x b_n - y a_n),
  over the same padded rows as before (row widths and pad values as `_filter_rows` laid out);
- `block_jump`: the prefix sum in numpy.cumsum's order (add.accumulate: one running sum,
  left to right), its differences as the numpy code took them;
- `fsum`: the correctly rounded sum (Shewchuk's partials, as CPython's math.fsum): a correctly
  rounded result does not depend on the order, so a sum split over threads and merged exactly
  gives the same bits as one math.fsum.
Each piece, and each part of a sum, is computed alone: the result is the same with any number
of threads (`nogil`: the caller's threads run these in parallel).

The machine code is cached on disk by numba (NUMBA_CACHE_DIR, else __pycache__ beside this file,
else ~/.cache/numba); where no cache can be written it is compiled in memory once per process.
"""
from __future__ import annotations

import math
import warnings

import numba
import numpy as np


def _jit(f):
    try:
        return numba.njit(cache=True, nogil=True, error_model="numpy")(f)
    except RuntimeError as exc:  # pragma: no cover - no writable cache folder anywhere
        warnings.warn(f"numba cannot cache {f.__name__} ({exc}); compiling in memory")
        return numba.njit(cache=False, nogil=True, error_model="numpy")(f)


@_jit
def _layout(x, q, n, w, x0k, slk, x1k, srk, f):
    """Piece k's row into f[:w]: [x0 - sl (lead - j) for j < lead, the piece, x1 + sr]."""
    lead = w - 1 - n
    for i in range(lead):
        f[i] = x0k - slk * (lead - float(i))
    for j in range(n):
        f[lead + j] = x[q + j]
    f[w - 1] = x1k + srk


@_jit
def _pass(b, a, z, f, lo, hi, step):
    """lfilter's loop (direct form II transposed) over f[lo], f[lo + step], ... (not hi), in
    place, from the state z (left in z)."""
    nz = b.size - 1
    i = lo
    while i != hi:
        xi = f[i]
        y = z[0] + b[0] * xi
        for j in range(nz - 1):
            z[j] = z[j + 1] + xi * b[j + 1] - y * a[j + 1]
        z[nz - 1] = xi * b[nz] - y * a[nz]
        f[i] = y
        i += step


@_jit
def _pass2_pair(b, a, za, fa, zb, fb, n, backward, wa, wb):
    """Order 2: `_pass` over the first n steps of two rows side by side (forward: positions
    0..n-1; backward: wa-1, wa-2, ... and wb-1, ...): two independent chains of dependent
    operations, each with the same operations as alone."""
    b0, b1, b2 = b[0], b[1], b[2]
    a1, a2 = a[1], a[2]
    z0a, z1a, z0b, z1b = za[0], za[1], zb[0], zb[1]
    for m in range(n):
        ia = wa - 1 - m if backward else m
        ib = wb - 1 - m if backward else m
        xa = fa[ia]
        xb = fb[ib]
        ya = z0a + b0 * xa
        yb = z0b + b0 * xb
        z0a = z1a + xa * b1 - ya * a1
        z0b = z1b + xb * b1 - yb * a1
        z1a = xa * b2 - ya * a2
        z1b = xb * b2 - yb * a2
        fa[ia] = ya
        fb[ib] = yb
    za[0], za[1], zb[0], zb[1] = z0a, z1a, z0b, z1b


@_jit
def _start(row0, slk, zv, zs, z):
    for j in range(z.size):
        z[j] = row0 * zv[j] + slk * zs[j]


@_jit
def _tail_start(x1k, srk, G, z, zb):
    """The backward pass's start from the forward pass's end state z (in place):
    x1 G[:, nz] + sr G[:, nz + 1], then + z_c G[:, c] in order of c (zb: scratch)."""
    nz = z.size
    for r in range(nz):
        acc = x1k * G[r, nz] + srk * G[r, nz + 1]
        for cc in range(nz):
            acc = acc + z[cc] * G[r, cc]
        zb[r] = acc
    for r in range(nz):
        z[r] = zb[r]


@_jit
def _write_piece(q, n, w, f, c, xs, vs):
    lead = w - 1 - n
    for j in range(n):
        xs[q + j] = f[lead + j]
    for j in range(1, n - 1):
        vs[q + j] = (xs[q + j + 1] - xs[q + j - 1]) * c
    vs[q] = (f[lead + 1] - f[lead - 1]) * c
    vs[q + n - 1] = (f[w - 1] - f[w - 3]) * c


@_jit
def filter_pieces(x, starts, lengths, widths, x0, sl, x1, sr, b, a, zv, zs, G, lo, hi, c,
                  xs, vs):
    """Forward-backward filter of the pieces lo..hi-1 (starts, lengths into x), each alone.

    Piece k is the row [x0 - sl (lead - j) for j < lead, the piece, x1 + sr] of width
    widths[k] (lead = width - 1 - length >= 1); the forward pass starts in the state
    row[0] zv + sl zs, the backward pass in x1 G[:, nz] + sr G[:, nz + 1] + sum_c zf_c G[:, c]
    (zf: the forward pass's end state). `b`, `a` are the coefficients already divided by
    a[0] (as lfilter does). Writes x_hat into xs and the central-difference velocity (times
    c = 0.5 / dt) into vs for the piece's samples; at a piece end the neighbour is the pad.
    With order 2 (the pipeline's) two pieces go through the passes side by side.
    """
    nz = b.size - 1
    wmax = 1
    for k in range(lo, hi):
        if widths[k] > wmax:
            wmax = widths[k]
    fa = np.empty(wmax)
    fb = np.empty(wmax)
    za = np.empty(nz)
    zb = np.empty(nz)
    tmp = np.empty(nz)
    k = lo
    while k < hi:
        pair = nz == 2 and k + 1 < hi
        ka = k
        kb = k + 1
        wa = widths[ka]
        _layout(x, starts[ka], lengths[ka], wa, x0[ka], sl[ka], x1[ka], sr[ka], fa)
        _start(fa[0], sl[ka], zv, zs, za)
        if pair:
            wb = widths[kb]
            _layout(x, starts[kb], lengths[kb], wb, x0[kb], sl[kb], x1[kb], sr[kb], fb)
            _start(fb[0], sl[kb], zv, zs, zb)
            nmin = min(wa, wb)
            _pass2_pair(b, a, za, fa, zb, fb, nmin, False, wa, wb)
            _pass(b, a, za, fa, nmin, wa, 1)
            _pass(b, a, zb, fb, nmin, wb, 1)
            _tail_start(x1[ka], sr[ka], G, za, tmp)
            _tail_start(x1[kb], sr[kb], G, zb, tmp)
            _pass2_pair(b, a, za, fa, zb, fb, nmin, True, wa, wb)
            _pass(b, a, za, fa, wa - 1 - nmin, -1, -1)
            _pass(b, a, zb, fb, wb - 1 - nmin, -1, -1)
            _write_piece(starts[ka], lengths[ka], wa, fa, c, xs, vs)
            _write_piece(starts[kb], lengths[kb], wb, fb, c, xs, vs)
            k += 2
        else:
            _pass(b, a, za, fa, 0, wa, 1)
            _tail_start(x1[ka], sr[ka], G, za, tmp)
            _pass(b, a, za, fa, wa - 1, -1, -1)
            _write_piece(starts[ka], lengths[ka], wa, fa, c, xs, vs)
            k += 1


@_jit
def block_jump(x, h, stride, i0, k):
    """J at i = i0 + stride m (m < k), `velocity._block_jump`: block sums as differences of
    the prefix sum s[0] = 0, s[j + 1] = s[j] + x[j] (numpy.cumsum's order), kept in a ring
    of the last 4h + 2 values instead of a whole copy of the run."""
    out = np.empty(k)
    hh = float(h * h)
    size = 1
    while size < 4 * h + 3:
        size *= 2
    mask = size - 1
    ring = np.empty(size)
    ring[0] = 0.0
    acc = 0.0
    m = 0
    for j in range(x.size):
        acc = acc + x[j]
        ring[(j + 1) & mask] = acc          # s[j + 1]
        i = j - 2 * h                       # s[i + 1 + 2h] is now known
        if m < k and i == i0 + stride * m:
            b1 = ring[(i - h) & mask] - ring[(i - 2 * h) & mask]
            b2 = ring[i & mask] - ring[(i - h) & mask]
            b3 = ring[(i + 1 + h) & mask] - ring[(i + 1) & mask]
            b4 = ring[(i + 1 + 2 * h) & mask] - ring[(i + 1 + h) & mask]
            out[m] = ((b4 - b3) - (b2 - b1)) / hh
            m += 1
    return out


@_jit
def merge_candidates(ci, cj, w, h):
    """`velocity._find_breaks`' merge: of candidates (ci ascending, J cj) of one sign closer
    than 2 w, or of any sign 2 h or less apart, the larger |J| is kept. Returns the kept
    (indices, J) as two arrays."""
    ki = np.empty(ci.size, dtype=np.int64)
    kj = np.empty(ci.size)
    n = 0
    for t in range(ci.size):
        c = ci[t]
        jc = cj[t]
        if n > 0:
            gap = c - ki[n - 1]
            same = (jc > 0) == (kj[n - 1] > 0)
            if (same and gap < 2 * w) or gap <= 2 * h:
                if abs(jc) > abs(kj[n - 1]):
                    ki[n - 1] = c
                    kj[n - 1] = jc
                continue
        ki[n] = c
        kj[n] = jc
        n += 1
    return ki[:n], kj[:n]


@_jit
def _add_partial(p, n, x):
    """Add x to the partials p[:n] exactly (Shewchuk's grow-expansion, as math.fsum); returns
    the new count. Knuth's two-sum gives the same hi and lo as math.fsum's swap and fast
    two-sum (both are the exact rounding error), without its branch."""
    i = 0
    for j in range(n):
        y = p[j]
        hi = x + y
        bb = hi - x
        lo = (x - (hi - bb)) + (y - bb)
        p[i] = lo
        i += lo != 0.0
        x = hi
    if x != 0.0:
        p[i] = x
        i += 1
    return i


@_jit
def round_partials(p, n):
    """The correctly rounded value of the exact sum held in partials p[:n] (math.fsum's end)."""
    hi = 0.0
    if n > 0:
        n -= 1
        hi = p[n]
        lo = 0.0
        while n > 0:
            x = hi
            n -= 1
            y = p[n]
            hi = x + y
            yr = hi - x
            lo = y - yr
            if lo != 0.0:
                break
        if n > 0 and ((lo < 0.0 and p[n - 1] < 0.0) or (lo > 0.0 and p[n - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            yr = x - hi
            if y == yr:
                hi = x
    return hi


@_jit
def still_partials(v, x, xh, a, b, flags, bit, p_vv, p_rr):
    """Exact sums of v^2 and (x - xh)^2 over the ranges [a_i, b_i) into partials p_vv, p_rr
    (empty float arrays of >= 64 entries: a double's exact sum needs at most ~40); sets `bit`
    in flags there. Returns (samples, entries of p_vv, entries of p_rr, all finite).
    Even and odd samples go to two partials lists each (four independent chains), merged
    exactly at the end: the same exact sum."""
    q_vv = np.empty(p_vv.size)
    q_rr = np.empty(p_rr.size)
    nv = 0
    nr = 0
    mv = 0
    mr = 0
    cnt = 0
    finite = True
    for r in range(a.size):
        i = a[r]
        end = b[r]
        while i + 1 < end:
            vv = v[i] * v[i]
            d = x[i] - xh[i]
            rr = d * d
            ww = v[i + 1] * v[i + 1]
            e = x[i + 1] - xh[i + 1]
            ss = e * e
            if not (math.isfinite(vv) and math.isfinite(rr) and math.isfinite(ww)
                    and math.isfinite(ss)):
                finite = False
            nv = _add_partial(p_vv, nv, vv)
            mv = _add_partial(q_vv, mv, ww)
            nr = _add_partial(p_rr, nr, rr)
            mr = _add_partial(q_rr, mr, ss)
            flags[i] |= bit
            flags[i + 1] |= bit
            i += 2
        if i < end:
            vv = v[i] * v[i]
            d = x[i] - xh[i]
            rr = d * d
            if not (math.isfinite(vv) and math.isfinite(rr)):
                finite = False
            nv = _add_partial(p_vv, nv, vv)
            nr = _add_partial(p_rr, nr, rr)
            flags[i] |= bit
        cnt += end - a[r]
    if finite:                    # (non-finite values: the caller sums with math.fsum)
        for j in range(mv):
            nv = _add_partial(p_vv, nv, q_vv[j])
        for j in range(mr):
            nr = _add_partial(p_rr, nr, q_rr[j])
    return cnt, nv, nr, finite


@_jit
def add_partials(p, n, values):
    """Add every entry of `values` to the partials p[:n] exactly; returns the new count."""
    for j in range(values.size):
        n = _add_partial(p, n, values[j])
    return n


@_jit
def runs_of_slow(v, still, flags, exclude_bits):
    """Start/end (exclusive) of the runs of samples with -still < v < still (NaN: not slow)
    and (flags & exclude_bits) == 0, as two int64 arrays (`velocity._runs` of that mask)."""
    n = v.size
    starts = np.empty(n // 2 + 1, dtype=np.int64)
    ends = np.empty(n // 2 + 1, dtype=np.int64)
    m = 0
    inside = False
    for i in range(n):
        s = (v[i] < still) and (v[i] > -still) and (flags[i] & exclude_bits) == 0
        if s and not inside:
            starts[m] = i
            inside = True
        elif inside and not s:
            ends[m] = i
            m += 1
            inside = False
    if inside:
        ends[m] = n
        m += 1
    return starts[:m], ends[:m]


@_jit
def edge_sums(x, edge, wts, left):
    """Value and slope at each piece end from the quadratic's weights wts (m, 2) over its m
    end samples (`velocity._edge_tangent`, full windows): the sums in the order j = 0..m-1,
    from the end sample inward, as the numpy loop took them; the slope's sign flipped at a
    right end (edge: exclusive end there)."""
    m = wts.shape[0]
    va = np.empty(edge.size)
    vb = np.empty(edge.size)
    for k in range(edge.size):
        acc_a = 0.0
        acc_b = 0.0
        for j in range(m):
            xv = x[edge[k] + j] if left else x[edge[k] - 1 - j]
            acc_a = acc_a + xv * wts[j, 0]
            acc_b = acc_b + xv * wts[j, 1]
        va[k] = acc_a
        vb[k] = acc_b if left else -acc_b
    return va, vb


@_jit
def scan_steps(t, x, dt, tolerance):
    """One pass over a run: (smallest step, any step > (1 + tolerance) dt, all x finite);
    the smallest step is NaN if a step is NaN."""
    s_min = np.inf
    long_ = False
    limit = (1 + tolerance) * dt
    for i in range(t.size - 1):
        d = t[i + 1] - t[i]
        if d != d:
            s_min = np.nan
            break
        if d < s_min:
            s_min = d
        if d > limit:
            long_ = True
    finite = True
    for i in range(x.size):
        if not math.isfinite(x[i]):
            finite = False
            break
    return s_min, long_, finite
