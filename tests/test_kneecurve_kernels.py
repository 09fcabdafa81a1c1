"""The curve knee's compiled arithmetic (pipeline/analysis/kneecurve_kernels.py) against the
numpy code it replaced, written out here, on random inputs: the same bits where the kernels
say so (the flat level's mean, the isotonic fit, the slopes, the draws' loop), the same root to
the eigenvalue solver's precision where they say the root is found by bisection instead."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator
from scipy.optimize import brentq

from pipeline.analysis import kneecurve as kc
from pipeline.analysis import kneecurve_kernels as kk


# --- the numpy code of kneecurve.py before session 12 (the reference) -----------------------
def ref_isotonic(y, w):
    vals, wts, cnt = [], [], []
    for yi, wi in zip(np.asarray(y, float), np.asarray(w, float)):
        vals.append(yi)
        wts.append(wi)
        cnt.append(1)
        while len(vals) > 1 and vals[-2] > vals[-1]:
            wsum = wts[-2] + wts[-1]
            vals[-2] = (vals[-2] * wts[-2] + vals[-1] * wts[-1]) / wsum
            wts[-2] = wsum
            cnt[-2] += cnt[-1]
            del vals[-1], wts[-1], cnt[-1]
    return np.repeat(vals, cnt)


def ref_pchip_slopes(x, y):
    h = np.diff(x)
    m = np.diff(y) / h
    n = x.size
    d = np.zeros(n)
    if n == 2:
        return np.full(2, m[0])
    w1 = 2 * h[1:] + h[:-1]
    w2 = h[1:] + 2 * h[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        inner = (w1 + w2) / (w1 / m[:-1] + w2 / m[1:])
    same = (np.sign(m[:-1]) * np.sign(m[1:]) > 0)
    d[1:-1] = np.where(same, inner, 0.0)

    def edge(h0, h1, m0, m1):
        e = ((2 * h0 + h1) * m0 - h0 * m1) / (h0 + h1)
        if np.sign(e) != np.sign(m0):
            return 0.0
        if np.sign(m0) != np.sign(m1) and abs(e) > abs(3 * m0):
            return 3 * m0
        return e

    d[0] = edge(h[0], h[1], m[0], m[1])
    d[-1] = edge(h[-1], h[-2], m[-1], m[-2])
    return d


def ref_monotone_curve(p, value, se):
    se = np.asarray(se, float)
    w = 1.0 / np.maximum(se, max(float(np.max(se)) * 1e-3, 1e-9)) ** 2 if np.any(se > 0) \
        else np.ones_like(se)
    y = ref_isotonic(np.asarray(value, float), w)
    return y, ref_pchip_slopes(np.asarray(p, float), y)


def ref_hermite_root(a, b, ya, yb, da, db, thr):
    h = b - a
    c3 = 2 * ya + h * da - 2 * yb + h * db
    c2 = -3 * ya - 2 * h * da + 3 * yb - h * db
    c1 = h * da
    c0 = ya - thr
    roots = np.roots([c3, c2, c1, c0]) if abs(c3) > 1e-15 * max(abs(c2), abs(c1), 1e-30) \
        else np.roots([c2, c1, c0])
    real = [float(r.real) for r in np.atleast_1d(roots) if abs(r.imag) < 1e-9 and
            -1e-9 <= r.real <= 1 + 1e-9]
    t = min(real) if real else (thr - ya) / (yb - ya)
    return a + min(max(t, 0.0), 1.0) * h


def _levels(rng, n):
    p = np.unique(np.sort(rng.uniform(0.0, 6e5, n)))
    knee = rng.uniform(1e5, 5e5)
    v = 0.7 + 0.01 * rng.standard_normal(p.size) + np.where(
        p > knee, (p - knee) / 1e5 * rng.uniform(0.02, 0.6), 0.0)
    se = np.abs(rng.normal(0.01, 0.006, p.size))
    se[rng.random(p.size) < 0.15] = 0.0
    return p, v, se


# --- the same bits ---------------------------------------------------------------------------
def test_masked_mean_is_numpys_mean_to_the_bit_for_every_length():
    """numpy sums pairwise (8 accumulators from 8 elements on, halves above 128): a plain
    running sum differs in the last bits for 8 or more values; the kernel's must not."""
    rng = np.random.default_rng(11)
    for n in list(range(0, 40)) + [64, 127, 128, 129, 130, 136, 255, 256, 257, 300, 1000, 4099]:
        for _ in range(20):
            v = rng.standard_normal(n) * rng.choice([1e-3, 1.0, 1e6]) + rng.choice([0.0, 0.7, 1e3])
            mask = rng.random(n) < rng.uniform(0.3, 1.0)
            got = kk.masked_mean(v, mask)
            if not mask.any():
                assert math.isnan(got)
                continue
            want = float(np.mean(v[mask]))
            assert got == want, (n, int(mask.sum()))


def test_isotonic_slopes_and_monotone_curve_are_the_numpy_codes_bits():
    rng = np.random.default_rng(12)
    for trial in range(3000):
        n = int(rng.integers(2, 16))
        x = np.cumsum(rng.uniform(0.1, 3.0, n)) * rng.choice([1.0, 1e5])
        y = rng.standard_normal(n).cumsum() * rng.choice([0.0, 0.01, 1.0])
        if trial % 7 == 0:
            y[rng.integers(0, n)] = y[0]                     # ties
        w = rng.uniform(0.01, 10.0, n)
        np.testing.assert_array_equal(kk.isotonic(y, w), ref_isotonic(y, w))
        np.testing.assert_array_equal(kk.pchip_slopes(x, y), ref_pchip_slopes(x, y))
        se = np.abs(rng.normal(0.01, 0.01, n)) * (trial % 5 != 0)
        if trial % 11 == 0:
            se[rng.integers(0, n)] = 0.0
        for got, want in zip(kk.monotone_curve(x, y, se), ref_monotone_curve(x, y, se)):
            np.testing.assert_array_equal(got, want)


def test_the_draws_loop_is_the_python_loop_over_the_same_crossings():
    """draw_knees against curve_knee's former loop (stable argsort, the levels' own p where
    two drawn abscissae tie, u times the curve-chord distance, top or the first abscissa),
    with the kernels' crossings per draw: bit for bit, ties included."""
    rng = np.random.default_rng(13)
    for trial in range(200):
        p, v, se = _levels(rng, int(rng.integers(4, 12)))
        n = p.size
        flat = p <= 0.4 * 6e5
        if flat.sum() < 2:
            continue
        draws = 50
        vd = v + rng.standard_normal((draws, n)) * se
        pse = np.abs(rng.normal(3e3, 2e3, n)) * (trial % 4 != 0)
        pd_ = p + rng.standard_normal((draws, n)) * pse
        if trial % 5 == 0:
            pd_[0, 1] = pd_[0, 0]                              # a tie: the levels' own p
        u = rng.uniform(-1.0, 1.0, draws)
        top = float(p[-1])
        s = float(rng.choice([0.02, 0.05, 0.2]))
        want = np.empty(draws)
        for i in range(draws):
            order = np.argsort(pd_[i], kind="stable")
            pi, vi = pd_[i][order], vd[i][order]
            if np.any(np.diff(pi) <= 0):
                pi, vi = p, vd[i]
            ki, kci, ji, _, _ = kc._crossings(pi, vi, se[order], flat[order], s)
            want[i] = (ki + u[i] * abs(ki - kci)) if ji > 0 else (top if ji < 0 else pi[0])
        np.testing.assert_array_equal(kk.draw_knees(p, pd_, vd, se, flat, s, u, top), want)


# --- the root: bisection instead of numpy.roots ----------------------------------------------
def test_the_segments_root_is_numpy_roots_and_brentqs_on_random_monotone_segments():
    rng = np.random.default_rng(14)
    worst = 0.0
    for _ in range(3000):
        n = int(rng.integers(3, 9))
        x = np.cumsum(rng.uniform(0.2, 2.0, n)) * 1e5
        y = np.sort(rng.uniform(0.5, 2.0, n))
        d = ref_pchip_slopes(x, y)
        j = int(rng.integers(1, n))
        if not y[j] > y[j - 1]:
            continue
        thr = y[j - 1] + rng.uniform(1e-6, 1.0) * (y[j] - y[j - 1])
        got = kc._hermite_root(x[j - 1], x[j], y[j - 1], y[j], d[j - 1], d[j], thr)
        seg = PchipInterpolator(x, y)
        want = brentq(lambda q: float(seg(q)) - thr, x[j - 1], x[j], xtol=1e-12, rtol=1e-15)
        assert got == pytest.approx(want, rel=1e-11, abs=1e-6)
        old = ref_hermite_root(x[j - 1], x[j], y[j - 1], y[j], d[j - 1], d[j], thr)
        worst = max(worst, abs(got - old) / (x[j] - x[j - 1]))
    assert worst < 1e-9          # numpy.roots' precision in t, not another root


def test_the_root_at_the_segments_ends():
    # the threshold at the start value: the segment's start; a cubic that falls short of a
    # threshold just below its end value (rounding): the chord's t, clamped to the segment
    assert kc._hermite_root(1.0, 3.0, 0.5, 0.9, 0.1, 0.1, 0.5) == 1.0
    assert kc._hermite_root(1.0, 3.0, 0.5, 0.9, 0.0, 0.0, 0.9) == pytest.approx(3.0)
    r = kc._hermite_root(0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.25)     # the straight line
    assert r == pytest.approx(0.25, rel=1e-15)


# --- numba only when a knee is computed ------------------------------------------------------
def test_importing_the_knee_modules_does_not_import_numba():
    """A stage that takes its knees from the cache (the nightly job's report and trends) does
    not pay numba's ~0.25 s import: kneecurve imports its kernels on the first knee."""
    code = ("import sys; import pipeline.analysis.knee, pipeline.analysis.kneecurve; "
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "False"
