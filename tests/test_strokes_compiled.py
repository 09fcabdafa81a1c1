"""stroke_table's compiled pass over all strokes (strokes_kernels.stroke_rows) gives the table
of the per-stroke numpy loop it replaced, to the bit: that loop is kept here as the reference, on
quantized data whose values land on band edges, end tolerances and pressure-window edges, with
dropouts, infinities, gaps and windows of odd and even sample counts."""
from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.analysis import strokes_kernels
from pipeline.analysis.strokes import STROKE_COLUMNS, StrokeParams, stroke_bounds, stroke_table

L = 0.5          # stroke (m): positions on a 1/256 m grid put fractions on the band's edges


def _first_finite(a):
    i = np.flatnonzero(np.isfinite(a))
    return float(a[i[0]]) if i.size else math.nan


def _last_finite(a):
    i = np.flatnonzero(np.isfinite(a))
    return float(a[i[-1]]) if i.size else math.nan


def _first_true(mask):
    i = int(mask.argmax()) if mask.size else 0
    return i if mask.size and mask[i] else None


def _window_median(p, t, t_end, window_s):
    lo = int(np.searchsorted(t, t_end - window_s, side="right"))
    hi = int(np.searchsorted(t, t_end, side="right"))
    seg = p[lo:max(hi, lo + 1)]
    seg = seg[np.isfinite(seg)]
    return float(np.median(seg)) if seg.size else math.nan


def _looped(t, x, v, valve, p, *, stroke_m, reservoir_volume_m3, params, run_id, gap_steps):
    """The per-stroke loop of stroke_table before it was compiled (session 11's main)."""
    L = stroke_m
    tol = params.end_tolerance_fraction * L
    rt = params.gas_constant_j_kg_k * params.temperature_k
    steps = np.diff(t)
    gs = np.asarray(gap_steps, dtype=bool)
    rows = []
    for k, (a, b) in enumerate(stroke_bounds(valve, x, L, params.end_tolerance_fraction)):
        d = 1.0 if valve[a] == 1 else -1.0
        target = L if d > 0 else 0.0
        xs, vs, ts = x[a:b], v[a:b], t[a:b]
        x_start, x_end = _first_finite(xs), _last_finite(xs)
        travel = (x_end - x_start) * d
        near = _first_true(d * (xs - target) >= -tol)
        reached = near is not None
        i_reach = near if reached else b - a
        dv = d * vs
        frac = xs / L if d > 0 else 1.0 - xs / L
        inb = (frac >= params.band[0]) & (frac <= params.band[1])
        pk = dv[inb & np.isfinite(dv)]
        if pk.size == 0:
            pk = dv[np.isfinite(dv)]
        peak = float(pk.max()) if pk.size else math.nan
        inb[i_reach:] = False
        inb &= np.isfinite(dv)
        mean_v = float(np.mean(dv[inb])) if inb.any() else math.nan
        way = d * (target - x_start)
        t90 = math.nan
        if way > tol:
            hit = _first_true(d * (xs - x_start) >= 0.9 * way)
            if hit is not None:
                t90 = float(ts[hit] - t[a])
        t_end = float(t[b]) if b < t.size else float(t[-1])
        p0 = _window_median(p, t, float(t[a]), params.pressure_window_s)
        p1 = _window_median(p, t, float(t[b - 1]), params.pressure_window_s)
        rise = p1 - p0
        m_cap = (rise * reservoir_volume_m3 / rt
                 if math.isfinite(reservoir_volume_m3) else math.nan)
        g = gs[a:b]
        n_gap = int(np.count_nonzero(g))
        gap_s = float(steps[a:b][g].sum()) if n_gap else 0.0
        rows.append((run_id, k, "extend" if d > 0 else "retract", float(t[a]), t_end, x_start,
                     x_end, travel, bool(travel >= params.full_fraction * L), bool(reached),
                     not reached, peak, mean_v, t90, p0, p1, rise, m_cap, n_gap, gap_s, a, b))
    df = pd.DataFrame(rows, columns=list(STROKE_COLUMNS))
    return df.astype({"stroke": "int64", "i_start": "int64", "i_end": "int64", "gaps": "int64",
                      "full": "bool", "reached_end": "bool", "stalled": "bool"})


def _run(seed: int, n: int = 30_000):
    """Times on a 1/1024 s grid (some steps double or longer: gaps), positions on 1/256 m
    that sweep past both ends, velocities on 1/512 m/s that change sign, reservoir pressures on
    a 1/8 Pa grid (repeated values: median ties), NaN dropouts, a few infinities; the valve
    switching at random (strokes of 1 to ~1500 samples)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.choice([1.0, 2.0, 9.0], n, p=[0.9, 0.09, 0.01])) / 1024
    x = np.round((L * (0.5 + 0.56 * np.sin(2 * np.pi * t / 3.0))
                  + rng.normal(0, 2e-3, n)) * 256) / 256
    v = np.round((0.09 + 0.3 * np.sin(2 * np.pi * t / 1.5) + rng.normal(0, 0.01, n)) * 512) / 512
    p = np.round((2e5 + 3e4 * np.sin(2 * np.pi * t / 7.0) + rng.normal(0, 2, n)) * 8) / 8
    v[rng.random(n) < 0.02] = np.nan
    x[rng.random(n) < 0.01] = np.nan
    p[rng.random(n) < 0.05] = np.nan
    v[rng.integers(0, n, 5)] = np.inf
    x[rng.integers(0, n, 3)] = -np.inf
    edges = np.sort(rng.choice(np.arange(1, n), 60, replace=False))
    valve = np.zeros(n, dtype=np.int8)
    level = int(rng.integers(0, 2))
    for a, b in zip(np.concatenate([[0], edges]), np.concatenate([edges, [n]])):
        valve[a:b] = level
        level = 1 - level if rng.random() > 0.05 else level
    gap_steps = np.diff(t) > 4.5 / 1024
    return t, x, v, valve, p, gap_steps


PARAMS = [StrokeParams(),
          # band edges, tolerance and window on the data's grids: ties decide
          StrokeParams(end_tolerance_fraction=1 / 64, band=(0.25, 0.75),
                       pressure_window_s=20 / 1024, full_fraction=0.75),
          # a window of many samples, a band off the middle
          StrokeParams(band=(0.125, 0.625), pressure_window_s=0.4, end_tolerance_fraction=0.0),
          # a window shorter than a time's rounding: t_end - window_s == t_end, so the window
          # is the one sample after it (the lo + 1 rule)
          StrokeParams(pressure_window_s=1e-300),
          # the band up to the end: the sample that reaches the end is in it (mean_v stops
          # before it)
          StrokeParams(band=(0.0, 1.0), end_tolerance_fraction=0.125)]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("params", PARAMS)
@pytest.mark.parametrize("v_r", [0.002, math.nan])
def test_the_compiled_pass_gives_the_table_of_the_per_stroke_loop(seed, params, v_r):
    t, x, v, valve, p, gaps = _run(seed)
    kw = dict(stroke_m=L, reservoir_volume_m3=v_r, params=params, run_id="r", gap_steps=gaps)
    want = _looped(t, x, v, valve, p, **kw)
    got = stroke_table(t, x, v, valve, p, **kw)
    assert len(want) > 30 and want["gaps"].gt(0).any() and want["t90_s"].notna().any()
    assert want["reached_end"].any() and not want["reached_end"].all()
    assert want["p_r_start_pa"].notna().any()
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    for c in ("mean_v_m_s", "p_r_start_pa", "p_r_end_pa", "gap_s", "t90_s", "peak_v_m_s"):
        assert np.array_equal(got[c].to_numpy().view(np.int64),
                              want[c].to_numpy().view(np.int64)), c      # the bits, -0.0 too


@pytest.mark.parametrize("n", [1, 2, 7, 8, 9, 127, 128, 129, 255, 1000, 8191, 8192, 20_001])
def test_the_pairwise_sum_is_numpys(n):
    rng = np.random.default_rng(n)
    a = rng.standard_normal(n) * 10.0 ** rng.uniform(-6, 6, n)
    assert strokes_kernels._sum(a, n) == np.add.reduce(a)
    assert strokes_kernels._sum(a, n) / n == np.mean(a)
    assert strokes_kernels._sum(a, 0) == np.add.reduce(a[:0])


def test_no_strokes_is_the_empty_table():
    t = np.arange(5) / 1000.0
    z = np.zeros(5)
    got = stroke_table(t, z, z, np.zeros(5, dtype=np.int8), z, stroke_m=L,
                       reservoir_volume_m3=0.002, params=StrokeParams(), run_id="r")
    want = _looped(t, z, z, np.zeros(5, dtype=np.int8), z, stroke_m=L, reservoir_volume_m3=0.002,
                   params=StrokeParams(), run_id="r", gap_steps=np.zeros(4, dtype=bool))
    pd.testing.assert_frame_equal(got, want, check_exact=True)


def test_a_stroke_that_stops_exactly_at_the_end_tolerance_reached_the_end():
    """Plateaus exactly end_tolerance_fraction x stroke_m short of the end (>=, not >), and
    one a grid step shorter (not reached)."""
    params = StrokeParams(end_tolerance_fraction=1 / 64)     # tol = 1/128 m, exact
    tol = L / 64
    ramp = np.linspace(0.0, 1.0, 200)
    x = np.concatenate([ramp * (L - tol), np.full(100, L - tol),        # extend: reached
                        (1 - ramp) * (L - tol) + ramp * tol, np.full(100, tol),  # retract
                        ramp * (L - tol - 1 / 256) + tol * (1 - ramp),
                        np.full(100, L - tol - 1 / 256)])           # extend: short
    n = x.size
    valve = np.repeat(np.array([1, 0, 1], dtype=np.int8), 300)
    t = np.arange(n) / 1024
    v = np.gradient(x, t)
    p = np.full(n, 1e5)
    kw = dict(stroke_m=L, reservoir_volume_m3=0.002, params=params, run_id="r",
              gap_steps=np.zeros(n - 1, dtype=bool))
    got = stroke_table(t, x, v, valve, p, **kw)
    assert got["reached_end"].tolist() == [True, True, False]
    pd.testing.assert_frame_equal(got, _looped(t, x, v, valve, p, **kw), check_exact=True)


def test_the_cached_pairwise_sum_loads_in_a_new_process(tmp_path):
    """numba's on-disk cache of the kernels is what a night's processes use: a second
    process loading it must get the same sum (a recursive pairwise sum, cached, crashed the
    process that loaded it: SIGSEGV)."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np; from pipeline.analysis import strokes_kernels; "
            "a = np.random.default_rng(3).standard_normal(5000); "
            "assert strokes_kernels._sum(a, a.size) == np.add.reduce(a); print('ok')")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    for _ in range(2):          # the first compiles and writes the cache, the second loads it
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, timeout=300)
        assert out.returncode == 0 and out.stdout.strip() == "ok", (out.returncode, out.stderr)
