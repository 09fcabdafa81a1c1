"""The compiled velocity kernels (pipeline/analysis/velocity_kernels.py) give the bits of the
code they replaced: scipy.signal.lfilter over the same padded rows, numpy.cumsum, math.fsum.

The references here are the libraries themselves (scipy's lfilter, numpy, CPython's fsum), not
our kernels run twice."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from pipeline.analysis import velocity as V
from pipeline.analysis import velocity_kernels as K


def _rows_with_lfilter(x, starts, lengths, x0, sl, x1, sr, b, a, zv, zs, G, dt):
    """The filter as the previous version ran it: pieces of similar length as the rows of one
    2-D scipy lfilter call each way (rows right-aligned, width the longest + 2, the left pad
    ramp in front), then central differences (the version before the compiled kernel)."""
    key = np.floor(np.log(lengths) / math.log(V.GROUP_RATIO)).astype(np.int64)
    xs = np.empty(x.size)
    near = np.empty((starts.size, 4))
    for kv in np.unique(key):
        g = np.flatnonzero(key == kv)
        ln = lengths[g]
        W = int(ln.max()) + 2
        lead = W - 1 - ln
        rows = np.empty((g.size, W))
        ml = int(lead.max())
        jj = np.arange(ml, dtype=float)
        rows[:, :ml] = x0[g][:, None] - sl[g][:, None] * (lead[:, None] - jj[None, :])
        for r, (p, q, n_) in enumerate(zip(lead.tolist(), starts[g].tolist(), ln.tolist())):
            rows[r, p:p + n_] = x[q:q + n_]
        rows[:, W - 1] = x1[g] + sr[g]
        zi = rows[:, :1] * zv[None, :] + sl[g][:, None] * zs[None, :]
        f, zf = signal.lfilter(b, a, rows, axis=1, zi=zi)
        nz = zf.shape[1]
        zb = x1[g][:, None] * G[None, :, nz] + sr[g][:, None] * G[None, :, nz + 1]
        for c in range(nz):
            zb += zf[:, c:c + 1] * G[None, :, c]
        out = signal.lfilter(b, a, f[:, ::-1], axis=1, zi=zb)[0][:, ::-1]
        for r, (p, q, n_) in enumerate(zip(lead.tolist(), starts[g].tolist(), ln.tolist())):
            xs[q:q + n_] = out[r, p:p + n_]
        ar = np.arange(g.size)
        near[g, 0] = out[ar, lead - 1]
        near[g, 1] = out[ar, lead + 1]
        near[g, 2] = out[ar, W - 3]
        near[g, 3] = out[ar, W - 1]
    vs = np.empty(xs.size)
    np.subtract(xs[2:], xs[:-2], out=vs[1:-1])
    vs[starts] = near[:, 1] - near[:, 0]
    vs[starts + lengths - 1] = near[:, 3] - near[:, 2]
    vs *= 0.5 / dt
    return xs, vs


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_compiled_filter_is_scipy_lfilter_to_the_bit(order):
    rng = np.random.default_rng(order)
    # pieces of many lengths (1 sample to 900), some of nearly equal length (one row width)
    lengths = np.concatenate([[1, 2, 3, 5], rng.integers(4, 900, 60), [400, 401, 402, 430]])
    rng.shuffle(lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    x = np.cumsum(rng.normal(0, 1e-3, int(lengths.sum()))) + 0.1
    dt = 1e-3
    b, a = signal.butter(order, 8.0, fs=1.0 / dt)
    x0 = x[starts] + rng.normal(0, 1e-4, starts.size)
    sl = rng.normal(0, 3e-4, starts.size)
    ends = starts + lengths
    x1 = x[ends - 1] + rng.normal(0, 1e-4, starts.size)
    sr = rng.normal(0, 3e-4, starts.size)
    tau = 1.0 / (-math.log(float(np.max(np.abs(np.roots(a))))))
    zv, zs = V._ramp_basis(b, a)
    G = V._tail_map(b, a, tau)
    ref_x, ref_v = _rows_with_lfilter(x, starts, lengths, x0, sl, x1, sr, b, a, zv, zs, G, dt)
    key = np.floor(np.log(lengths) / math.log(V.GROUP_RATIO)).astype(np.int64)
    widths = np.array([lengths[key == k].max() + 2 for k in key], dtype=np.int64)
    for lo_hi in ([(0, starts.size)], [(0, 7), (7, 40), (40, starts.size)]):  # any split
        xs = np.full(x.size, np.nan)
        vs = np.full(x.size, np.nan)
        order = np.argsort(widths, kind="stable")
        for lo, hi in lo_hi:
            K.filter_pieces(x, starts, lengths, widths, x0, sl, x1, sr, b / a[0], a / a[0],
                            zv, zs, G, order, lo, hi, 0.5 / dt, xs, vs)
        np.testing.assert_array_equal(xs, ref_x)
        np.testing.assert_array_equal(vs, ref_v)


def test_segmented_filtfilt_is_the_lfilter_rows_to_the_bit():
    # the whole path (edge fits, row widths, threads) against the lfilter rows
    t = np.arange(250_000) * 1e-3
    x = 0.1 + 0.05 * np.sin(2 * np.pi * 0.3 * t) + np.random.default_rng(5).normal(0, 2e-4,
                                                                                 t.size)
    cuts = np.sort(np.random.default_rng(6).choice(np.arange(50, t.size - 50), 300, False))
    starts = np.unique(np.concatenate([[0], cuts]))
    ends = np.concatenate([starts[1:], [t.size]])
    ba = signal.butter(2, 8.0, fs=1000.0)
    m = 50
    lengths = ends - starts
    x0, sl = V._edge_tangent(x, starts, lengths, m, left=True)
    x1, sr = V._edge_tangent(x, ends, lengths, m, left=False)
    b, a = ba
    tau = 1.0 / (-math.log(float(np.max(np.abs(np.roots(a))))))
    ref = _rows_with_lfilter(x, starts, lengths, x0, sl, x1, sr, b, a, *V._ramp_basis(b, a),
                             V._tail_map(b, a, tau), 1e-3)
    for workers in (1, 2):
        got = V._segmented_filtfilt(x, starts, ends, ba, m, 1e-3, workers=workers)
        np.testing.assert_array_equal(got[0], ref[0])
        np.testing.assert_array_equal(got[1], ref[1])


def test_block_jump_is_numpy_cumsum_differences_to_the_bit():
    x = np.cumsum(np.random.default_rng(2).normal(0, 1e-3, 20_011)) + 0.2
    for h, stride in ((20, 10), (2, 1), (7, 3)):
        s0 = np.concatenate([[0.0], np.cumsum(x)])
        i = np.arange(2 * h, x.size - 2 * h - 1, stride)
        ref = (((s0[i + 1 + 2 * h] - s0[i + 1 + h]) - (s0[i + 1 + h] - s0[i + 1]))
               - ((s0[i] - s0[i - h]) - (s0[i - h] - s0[i - 2 * h]))) / (h * h)
        got_i, got = V._block_jump(x, h, stride)
        np.testing.assert_array_equal(got_i, i)
        np.testing.assert_array_equal(got, ref)


def _exact_sum(values):
    bins = np.zeros(K.BINS, dtype=np.int64)
    assert K.sum_bins(np.ascontiguousarray(values, dtype=float), bins)
    return V.exact_value(bins)


def test_exact_sum_is_math_fsum_to_the_bit():
    rng = np.random.default_rng(11)
    cases = [[1e-16, 1.0, 1e16], [1.0, 1e100, 1.0, -1e100], [0.1] * 10, [], [-0.0],
             [2.0 ** -1074, 1.0, -1.0], [1e308, -1e308, 5e-324], [5e-324] * 3000,
             [2.0 ** 53, 1.0, 2.0 ** -60], [2.0 ** 53, 1.0, -(2.0 ** -60)]]
    cases += [rng.normal(0, 1, 5000) * 10.0 ** rng.integers(-300, 300, 5000) for _ in range(5)]
    cases += [rng.normal(0, 5e-4, 50_000) ** 2, np.full(100_001, 0.1)]
    for c in cases:
        assert _exact_sum(c) == math.fsum(list(map(float, c))), c[:3]
    # split into parts whose accumulators are added: the same bits (what the threads do)
    v = rng.normal(0, 1, 30_000) * 10.0 ** rng.integers(-12, 12, 30_000)
    total = np.zeros(K.BINS, dtype=np.int64)
    for part in np.array_split(v, 7):
        bins = np.zeros(K.BINS, dtype=np.int64)
        assert K.sum_bins(part, bins)
        total += bins
    assert V.exact_value(total) == math.fsum(v.tolist())
    assert not K.sum_bins(np.array([1.0, np.inf]), np.zeros(K.BINS, dtype=np.int64))


def test_noise_floor_sums_are_math_fsum_with_any_thread_count(monkeypatch):
    # threads from 2 000 still samples on (instead of SPLIT_MIN), so that several seeds and
    # widely spread magnitudes are cheap: a part rounded before the merge would show
    monkeypatch.setattr(V, "SPLIT_MIN", 2_000)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        n = 20_000 + seed
        t = np.arange(n) * 1e-3
        v = rng.normal(0, 1, n) * 10.0 ** rng.uniform(-7, -2.5, n)
        v[::700] = 0.5                           # breaks the stillness: many still periods
        x = rng.normal(0, 1, n) * 10.0 ** rng.uniform(-7, -3, n)
        xh = rng.normal(0, 1e-6, n)
        got = []
        for workers in (1, 2, 3):
            flags = np.zeros(n, dtype=np.uint8)
            got.append((V.noise_floor(t, x, xh, v, 0.02, 0.2, flags, dt_s=1e-3,
                                      workers=workers), flags))
        still = (got[0][1] & V.FLAG_STILL) != 0
        r = x[still] - xh[still]
        cnt = int(still.sum())
        assert cnt > 4_000
        ref = (math.sqrt(math.fsum((v[still] * v[still]).tolist()) / cnt), cnt * 1e-3,
               math.sqrt(math.fsum((r * r).tolist()) / cnt))
        for res, flags in got:
            assert res == ref
            np.testing.assert_array_equal(flags, got[0][1])


def test_thread_parts_are_merged_exactly_not_rounded_first(monkeypatch):
    # two ranges, one per thread, whose exact sums round badly if rounded before adding:
    # A = 2^-20 + 102 x 2^-80 (0.40 ulp above 2^-20), B = 2^-20 + 179 x 2^-80 (0.70 ulp):
    # round(A) + round(B) ties to 2^-19 while A + B rounds up
    monkeypatch.setattr(V, "SPLIT_MIN", 100)
    v = np.zeros(600)
    v[0] = v[300] = 2.0 ** -10
    v[1:103] = 2.0 ** -40
    v[301:480] = 2.0 ** -40
    x = np.zeros(600)
    a, b = np.array([0, 300]), np.array([300, 600])
    exact = math.fsum((v * v).tolist())
    for workers in (1, 2):
        ss_v, ss_r, cnt = V._still_sums(v, x, x, a, b, np.zeros(600, np.uint8), workers)
        assert (ss_v, ss_r, cnt) == (exact, 0.0, 600)
    assert exact != math.fsum((v[:300] ** 2).tolist()) + math.fsum((v[300:] ** 2).tolist())
