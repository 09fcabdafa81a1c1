"""figures.envelope: a trace's line reduced to the smallest and largest sample of each column
of its x range (issue 29.2: "decimated by min/max per pixel column"), not every k-th sample."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.report import figures as F


def _trace(n=200_003, seed=7):
    rng = np.random.default_rng(seed)
    x = np.arange(n) / 1000.0
    y = np.cumsum(rng.normal(0.0, 1.0, n))
    return x, y


def _columns(x, cols):
    """The columns of the spec, computed here on their own: equal widths of the x range."""
    edges = np.linspace(x[0], x[-1], cols + 1)
    return [(edges[k], edges[k + 1]) for k in range(cols)]


@pytest.mark.parametrize("max_points", [200, 2000])
def test_every_column_keeps_its_smallest_and_largest_sample(max_points):
    x, y = _trace()
    xd, yd = F.envelope(x, y, max_points)
    assert xd.size <= max_points + 2 and xd[0] == x[0] and xd[-1] == x[-1]
    assert np.all(np.diff(xd) > 0)                            # in order, no sample twice
    pos = np.searchsorted(x, xd)
    assert np.array_equal(x[pos], xd) and np.array_equal(y[pos], yd)   # samples, unchanged
    cols = _columns(x, max_points // 2)
    for k, (a, b) in enumerate(cols):
        last = k == len(cols) - 1
        m = (x >= a) & ((x <= b) if last else (x < b))
        md = (xd >= a) & ((xd <= b) if last else (xd < b))
        assert y[m].max() == yd[md].max() and y[m].min() == yd[md].min(), k


def test_a_spike_of_one_sample_is_kept_wherever_it_is():
    x, y = _trace(seed=3)
    y = y * 1e-3
    rng = np.random.default_rng(11)
    for k in rng.integers(1, x.size - 1, 25):
        for sign in (1.0, -1.0):
            yy = y.copy()
            yy[k] = sign * 50.0
            xd, yd = F.envelope(x, yy, 2000)
            assert (x[k], sign * 50.0) in set(zip(xd.tolist(), yd.tolist()))
            assert yd.max() == yy.max() and yd.min() == yy.min()


def test_a_gap_stays_a_gap_and_short_traces_are_left_whole():
    x, y = _trace()
    y[5000:7000] = np.nan              # a dropout two columns wide
    y[50_000:50_003] = np.nan          # and one of three samples inside a column
    xd, yd = F.envelope(x, y, 2000)
    gap = np.isnan(yd)
    long_gap = (xd[gap] >= x[5000]) & (xd[gap] <= x[6999])
    short_gap = (xd[gap] >= x[50_000]) & (xd[gap] <= x[50_002])
    assert np.all(long_gap | short_gap) and long_gap.any() and short_gap.any()
    assert np.nanmax(yd) == np.nanmax(y) and np.nanmin(yd) == np.nanmin(y)
    xs, ys = x[:1500], y[:1500]
    xe, ye = F.envelope(xs, ys, 2000)
    assert np.array_equal(xe, xs) and np.array_equal(ye, ys, equal_nan=True)


def test_the_tau_legend_draws_its_censored_arrow_without_mathtext():
    """The censored marker of Figure 1's legend is a path (figures.UP_ARROW): a mathtext
    marker ("$\\uparrow$") started matplotlib's mathtext parser in the worker, about 0.1 s of CPU
    for one glyph."""
    from matplotlib import mathtext

    def parses():
        info = mathtext.MathTextParser._parse_cached.cache_info()
        return info.hits + info.misses
    before = parses()
    fig = F.new_figure(6.5, 3.0, 9)
    fig.subplots()
    F.tau_legend(fig, ["sim", "emulated"], paper_ratio=0.5, censored=True)
    out = F.drawn(fig, "tau", 100)
    assert parses() == before and out.svg.startswith("<svg") and out.png
    assert "censored (τ_c above; lower bound)" in [t.get_text() for t in fig.legends[0].texts]
