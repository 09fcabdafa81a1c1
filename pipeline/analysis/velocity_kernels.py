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
- `still_bins`, `sum_bins`: exact sums in an integer accumulator (one bin per binary exponent,
  velocity.exact_value rounds it once, correctly): the bits of math.fsum, which is correctly
  rounded too, whatever the order; so a sum split over threads and merged gives the same bits.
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
def _pass2_quad(b, a, z, f, w, n, backward):
    """Order 2: `_pass` over the first n steps of four rows f[r, :w[r]] side by side (states
    z[r]); forward: positions 0..n-1; backward: w[r]-1, w[r]-2, ...: four independent chains,
    each with the same operations as alone."""
    b0, b1, b2 = b[0], b[1], b[2]
    a1, a2 = a[1], a[2]
    z00, z01, z10, z11 = z[0, 0], z[0, 1], z[1, 0], z[1, 1]
    z20, z21, z30, z31 = z[2, 0], z[2, 1], z[3, 0], z[3, 1]
    for m in range(n):
        i0 = w[0] - 1 - m if backward else m
        i1 = w[1] - 1 - m if backward else m
        i2 = w[2] - 1 - m if backward else m
        i3 = w[3] - 1 - m if backward else m
        x0 = f[0, i0]
        x1 = f[1, i1]
        x2 = f[2, i2]
        x3 = f[3, i3]
        y0 = z00 + b0 * x0
        y1 = z10 + b0 * x1
        y2 = z20 + b0 * x2
        y3 = z30 + b0 * x3
        z00 = z01 + x0 * b1 - y0 * a1
        z10 = z11 + x1 * b1 - y1 * a1
        z20 = z21 + x2 * b1 - y2 * a1
        z30 = z31 + x3 * b1 - y3 * a1
        z01 = x0 * b2 - y0 * a2
        z11 = x1 * b2 - y1 * a2
        z21 = x2 * b2 - y2 * a2
        z31 = x3 * b2 - y3 * a2
        f[0, i0] = y0
        f[1, i1] = y1
        f[2, i2] = y2
        f[3, i3] = y3
    z[0, 0], z[0, 1], z[1, 0], z[1, 1] = z00, z01, z10, z11
    z[2, 0], z[2, 1], z[3, 0], z[3, 1] = z20, z21, z30, z31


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
def filter_pieces(x, starts, lengths, widths, x0, sl, x1, sr, b, a, zv, zs, G, order, lo, hi,
                  c, xs, vs):
    """Forward-backward filter of the pieces order[lo:hi] (starts, lengths into x), each alone.

    Piece k is the row [x0 - sl (lead - j) for j < lead, the piece, x1 + sr] of width
    widths[k] (lead = width - 1 - length >= 1); the forward pass starts in the state
    row[0] zv + sl zs, the backward pass in x1 G[:, nz] + sr G[:, nz + 1] + sum_c zf_c G[:, c]
    (zf: the forward pass's end state). `b`, `a` are the coefficients already divided by
    a[0] (as lfilter does). Writes x_hat into xs and the central-difference velocity (times
    c = 0.5 / dt) into vs for the piece's samples; at a piece end the neighbour is the pad.
    With order 2 (the pipeline's) four pieces go through the passes side by side (four
    independent chains of dependent operations keep the CPU's units busy; `order` sorted by
    width keeps the four of about one width), the last one to three two or one at a time.
    """
    nz = b.size - 1
    wmax = 1
    for t in range(lo, hi):
        if widths[order[t]] > wmax:
            wmax = widths[order[t]]
    fa = np.empty(wmax)
    fb = np.empty(wmax)
    za = np.empty(nz)
    zb = np.empty(nz)
    tmp = np.empty(nz)
    fq = np.empty((4, wmax))
    zq = np.empty((4, nz))
    wq = np.empty(4, dtype=np.int64)
    t = lo
    while t < hi:
        if nz == 2 and t + 3 < hi:
            for r in range(4):
                k = order[t + r]
                wq[r] = widths[k]
                _layout(x, starts[k], lengths[k], wq[r], x0[k], sl[k], x1[k], sr[k], fq[r])
                _start(fq[r, 0], sl[k], zv, zs, zq[r])
            nmin = min(min(wq[0], wq[1]), min(wq[2], wq[3]))
            _pass2_quad(b, a, zq, fq, wq, nmin, False)
            for r in range(4):
                k = order[t + r]
                _pass(b, a, zq[r], fq[r], nmin, wq[r], 1)
                _tail_start(x1[k], sr[k], G, zq[r], tmp)
            _pass2_quad(b, a, zq, fq, wq, nmin, True)
            for r in range(4):
                k = order[t + r]
                _pass(b, a, zq[r], fq[r], wq[r] - 1 - nmin, -1, -1)
                _write_piece(starts[k], lengths[k], wq[r], fq[r], c, xs, vs)
            t += 4
            continue
        pair = nz == 2 and t + 1 < hi
        ka = order[t]
        wa = widths[ka]
        _layout(x, starts[ka], lengths[ka], wa, x0[ka], sl[ka], x1[ka], sr[ka], fa)
        _start(fa[0], sl[ka], zv, zs, za)
        if pair:
            kb = order[t + 1]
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
            t += 2
        else:
            _pass(b, a, za, fa, 0, wa, 1)
            _tail_start(x1[ka], sr[ka], G, za, tmp)
            _pass(b, a, za, fa, wa - 1, -1, -1)
            _write_piece(starts[ka], lengths[ka], wa, fa, c, xs, vs)
            t += 1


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


BINS = 2048 + 64          # one bin per binary exponent, and room for the carries above them
_BLOCK = 1024             # values added between two carry passes (1024 x 2^53 < 2^63)


@_jit
def _add_bins(bins, bits, m):
    """Add the doubles whose bit patterns are bits[:m] to the exact accumulator `bins`: the
    value d = (-1)^s M 2^(e - 1075) (M the 53-bit significand, e the exponent field; e = 1 and
    no hidden bit for subnormals) adds +-M to bins[e]. False if a value is inf or NaN."""
    for j in range(m):
        w = bits[j]
        e = (w >> 52) & 0x7FF
        if e == 0x7FF:
            return False
        frac = w & 0xFFFFFFFFFFFFF
        if e == 0:
            e = 1
        else:
            frac |= 0x10000000000000
        if w < 0:
            bins[e] -= frac
        else:
            bins[e] += frac
    return True


@_jit
def carry_bins(bins):
    """Carry every bin's excess up (bins[e] = 2 q + r, r in {0, 1}: q goes to bins[e + 1]):
    the same exact value, every bin below the top small again."""
    for e in range(bins.size - 1):
        q = bins[e] >> 1
        bins[e] -= q << 1
        bins[e + 1] += q


@_jit
def sum_bins(values, bins):
    """Add values (float64, contiguous) exactly into bins; False if one is inf or NaN."""
    bits = values.view(np.int64)
    for s in range(0, bits.size, _BLOCK):
        m = min(_BLOCK, bits.size - s)
        if not _add_bins(bins, bits[s:s + m], m):
            return False
        carry_bins(bins)
    return True


@_jit
def still_bins(v, x, xh, a, b, flags, bit, bins_vv, bins_rr):
    """Exact sums of v^2 and (x - xh)^2 over the ranges [a_i, b_i) into the accumulators
    bins_vv, bins_rr (int64, BINS, zero at first); sets `bit` in flags there. Returns
    (samples, all finite)."""
    buf_v = np.empty(_BLOCK)
    buf_r = np.empty(_BLOCK)
    iv = buf_v.view(np.int64)
    ir = buf_r.view(np.int64)
    cnt = 0
    finite = True
    for r in range(a.size):
        i = a[r]
        while i < b[r]:
            m = min(_BLOCK, b[r] - i)
            for j in range(m):
                vv = v[i + j]
                buf_v[j] = vv * vv
                d = x[i + j] - xh[i + j]
                buf_r[j] = d * d
                flags[i + j] |= bit
            if finite:
                finite = _add_bins(bins_vv, iv, m) and _add_bins(bins_rr, ir, m)
                carry_bins(bins_vv)
                carry_bins(bins_rr)
            cnt += m
            i += m
    return cnt, finite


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
