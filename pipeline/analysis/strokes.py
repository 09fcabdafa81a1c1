"""Strokes: a run cut at its command edges, one row per stroke.

Definitions (also in docs/kinematics.md). Positions are measured from the retracted end; the
end stops are x = 0 and x = stroke_m. A stroke starts at a command edge (the first sample with
the new valve state) and ends at the next edge or the end of the run. The samples before the
first edge are a stroke only if the piston is not already at the end they command (a run
logged from the first edge: the rig-log contract). Per stroke:

- direction: "extend" (valve 1, towards x = stroke_m) or "retract" (valve 0, towards 0);
- travel_m: displacement in the commanded direction, x_end - x_start (signed by direction);
- full: travel_m >= full_fraction x stroke_m;
- reached_end: x came within end_tolerance_fraction x stroke_m of the commanded end;
  stalled = not reached_end (the piston never reached the end before the next edge);
- peak_v_m_s: largest velocity in the commanded direction while the piston is within the band
  (the whole stroke if it never enters it): the samples at the end-stop impact, where the
  estimate is least certain, do not set it;
- mean_v_m_s: mean velocity in the commanded direction over the samples between
  band[0] and band[1] of the stroke (the part stick-slip is judged on), before the end is reached;
- t90_s: time from the edge until x has covered 90 % of the way from x_start to the commanded
  end (NaN if never, or if the piston started at that end);
- p_r_start_pa / p_r_end_pa: median reservoir pressure (absolute) over pressure_window_s before
  the stroke's start edge / before its end; p_r_rise_pa their difference;
- m_captured_kg: air mass pushed into the reservoir, isothermal: V_r dp_r / (R T);
- gaps, gap_s: sample intervals inside the stroke that are gaps (the shared gap rule) and
  their total length: a stroke that spans a gap is marked by gaps > 0 (its velocity is not
  computed across the gap; its travel and flags come from the samples on both sides).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.analysis.velocity_kernels import _jit
from pipeline.errors import AnalysisError, ParamsError
from pipeline.schema import R_AIR_J_KG_K, T_AIR_K

STROKE_COLUMNS = ("run_id", "stroke", "direction", "t_start_s", "t_end_s", "x_start_m",
                  "x_end_m", "travel_m", "full", "reached_end", "stalled", "peak_v_m_s",
                  "mean_v_m_s", "t90_s", "p_r_start_pa", "p_r_end_pa", "p_r_rise_pa",
                  "m_captured_kg", "gaps", "gap_s", "i_start", "i_end")
_STROKE_DTYPES = {"stroke": "int64", "i_start": "int64", "i_end": "int64", "gaps": "int64",
                  "full": "bool", "reached_end": "bool", "stalled": "bool"}


@dataclass(frozen=True)
class StrokeParams:
    """params.yaml `kinematics.strokes`."""

    full_fraction: float = 0.9             # travel / stroke_m for a full stroke
    end_tolerance_fraction: float = 0.03   # "reached the end": within this x stroke_m of it
    band: tuple[float, float] = (0.05, 0.95)   # mid-stroke band (fractions of the stroke)
    pressure_window_s: float = 0.02        # p_r start/end: median over this window
    gas_constant_j_kg_k: float = R_AIR_J_KG_K   # R of air (paper, Table 1)
    temperature_k: float = T_AIR_K              # T (paper, Table 1)
    max_offset_fraction: float = 0.1       # the retracted end farther than this x stroke_m from
                                           # the log's zero: an implausible offset (reported)

    def check(self, where: str = "kinematics.strokes") -> None:
        """Raises ParamsError naming the key if a value is out of range."""
        if not 0 < self.full_fraction <= 1:
            raise ParamsError(f"{where}.full_fraction = {self.full_fraction!r} must be in (0, 1]")
        if not 0 <= self.end_tolerance_fraction < 0.5:
            raise ParamsError(f"{where}.end_tolerance_fraction = "
                              f"{self.end_tolerance_fraction!r} must be in [0, 0.5)")
        check_band(self.band, f"{where}.band")
        for name in ("pressure_window_s", "gas_constant_j_kg_k", "temperature_k",
                     "max_offset_fraction"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be a positive number")


def check_band(band, where: str) -> None:
    """A band is two fractions 0 <= lo < hi <= 1; raises ParamsError naming `where`."""
    if len(band) != 2 or not 0 <= band[0] < band[1] <= 1:
        raise ParamsError(f"{where} = {list(band)!r} must be [lo, hi] with 0 <= lo < hi <= 1")


def rest_offset(x_hat_m: np.ndarray, stroke_m: float, params: StrokeParams
                ) -> tuple[float, float, str]:
    """The rig's retracted end in the log's coordinates, and what to say about it.

    Positions are judged from the rig's own retracted end stop, not from the sensor's zero: the
    end stop is the lowest smoothed position of the run (a run is logged from rest, retracted;
    the rig-log contract), so a sensor offset cannot move a stroke's end into or out of the end
    tolerance. Returns (x_rest_m, span_m, note): span_m = highest - lowest smoothed position;
    note is empty unless the offset exceeds the end tolerance (it would have flipped flags),
    is implausible (> max_offset_fraction x stroke_m), or the span exceeds the stroke.
    """
    xf = np.asarray(x_hat_m, dtype=float)
    # fmin/fmax skip NaN in one pass each, without a copy; finite results mean no infinity
    # either, so they are the extremes of the finite values (else those are taken apart)
    lo, hi = (float(np.fmin.reduce(xf)), float(np.fmax.reduce(xf))) if xf.size else (0.0, 0.0)
    if not (xf.size and math.isfinite(lo) and math.isfinite(hi)):
        xf = xf[np.isfinite(xf)]
        if xf.size == 0:
            return math.nan, math.nan, "no finite position"
        lo, hi = float(xf.min()), float(xf.max())
    span = hi - lo
    notes = []
    tol = params.end_tolerance_fraction * stroke_m
    if abs(lo) > params.max_offset_fraction * stroke_m:
        notes.append(f"implausible offset: the retracted end is at {lo * 1e3:.3g} mm of the "
                     f"log's zero, more than {params.max_offset_fraction:g} x stroke_m "
                     f"({params.max_offset_fraction * stroke_m * 1e3:.3g} mm)")
    elif abs(lo) > tol:
        notes.append(f"offset: the retracted end is at {lo * 1e3:.3g} mm of the log's zero "
                     f"(more than the end tolerance {tol * 1e3:.3g} mm)")
    if span > stroke_m + tol:
        notes.append(f"the travel {span * 1e3:.4g} mm exceeds stroke_m {stroke_m * 1e3:.4g} mm "
                     f"+ the end tolerance")
    if notes:
        notes.append("positions measured from the retracted end")
    return lo, span, "; ".join(notes)


def stroke_bounds(valve: np.ndarray, x_m: np.ndarray, stroke_m: float,
                  end_tolerance_fraction: float) -> list[tuple[int, int]]:
    """Sample ranges [i_start, i_end) of the strokes of a run (see the module docstring).

    valve: int array of 0/1; x_m: position (m, NaN allowed). Raises AnalysisError if the
    valve column is empty.
    """
    valve = np.asarray(valve)
    if valve.size == 0:
        raise AnalysisError("stroke_bounds: the run has no samples")
    edges = (np.flatnonzero(valve[1:] != valve[:-1]) + 1).tolist()
    bounds = list(zip(edges, edges[1:] + [valve.size]))
    first_end = edges[0] if edges else valve.size
    x0 = _first_finite(np.asarray(x_m, dtype=float)[:first_end])
    target = stroke_m if valve[0] == 1 else 0.0
    if first_end > 1 and math.isfinite(x0) and abs(x0 - target) > end_tolerance_fraction * stroke_m:
        bounds.insert(0, (0, first_end))
    return bounds


def _first_finite(a: np.ndarray) -> float:
    if a.size and math.isfinite(a[0]):        # the usual case, without a pass over the stroke
        return float(a[0])
    i = np.flatnonzero(np.isfinite(a))
    return float(a[i[0]]) if i.size else math.nan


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
def _stroke_rows(t, x, v, p, steps, gs, starts, ends, dirs, stroke_m, tol, band_lo, band_hi,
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


def stroke_table(t_s, x_m, v_m_s, valve, p_r_pa, *, stroke_m: float,
                 reservoir_volume_m3: float, params: StrokeParams,
                 run_id: str = "", gap_steps: np.ndarray | None = None) -> pd.DataFrame:
    """One row per stroke (columns STROKE_COLUMNS; definitions in the module docstring).

    t_s (s), x_m (m, the smoothed position), v_m_s (m/s), valve (0/1), p_r_pa (Pa absolute,
    NaN when no reservoir) are equal-length arrays; reservoir_volume_m3 may be NaN (then
    m_captured_kg is NaN). gap_steps (bool per sample interval, n - 1; the gap rule of
    pipeline/analysis/sampling.py) gives each stroke its `gaps` (intervals inside the stroke,
    up to its end edge, that are gaps) and `gap_s` (their total length, s): a stroke that spans
    a gap has gaps > 0. Raises AnalysisError if stroke_m is not positive or the arrays
    differ in length.
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x_m, dtype=float)
    v = np.asarray(v_m_s, dtype=float)
    valve = np.asarray(valve)
    p = np.asarray(p_r_pa, dtype=float)
    if not (t.shape == x.shape == v.shape == valve.shape == p.shape):
        raise AnalysisError("stroke_table: t_s, x_m, v_m_s, valve and p_r_pa differ in length")
    if not (math.isfinite(stroke_m) and stroke_m > 0):
        raise AnalysisError(f"stroke_table: stroke_m = {stroke_m!r} must be positive")
    L = stroke_m
    tol = params.end_tolerance_fraction * L
    rt = params.gas_constant_j_kg_k * params.temperature_k
    steps = np.diff(t)
    gs = (np.zeros(steps.size, dtype=bool) if gap_steps is None
          else np.asarray(gap_steps, dtype=bool))
    if gs.shape != steps.shape:
        raise AnalysisError(f"stroke_table: gap_steps has {gs.size} intervals, the run "
                            f"{steps.size}")
    bounds = stroke_bounds(valve, x, L, params.end_tolerance_fraction)
    if not bounds:
        return pd.DataFrame([], columns=list(STROKE_COLUMNS)).astype(_STROKE_DTYPES)
    starts = np.array([a for a, _ in bounds], dtype=np.int64)
    ends = np.array([b for _, b in bounds], dtype=np.int64)
    dirs = np.where(valve[starts] == 1, 1.0, -1.0)
    n = starts.size
    x_start, x_end, peak, mean_v, t90, p0, p1, gap_s = (np.empty(n) for _ in range(8))
    reached = np.empty(n, dtype=np.bool_)
    n_gap = np.empty(n, dtype=np.int64)
    # one compiled pass over all strokes (a one-hour 1 kHz run has ~1200: the per-stroke numpy
    # version cost 0.1 s in ~25 small array passes per stroke), the same operations
    _stroke_rows(t, x, v, p, steps, gs, starts, ends, dirs, L, tol, float(params.band[0]),
                 float(params.band[1]), float(params.pressure_window_s), x_start, x_end,
                 reached, peak, mean_v, t90, p0, p1, n_gap, gap_s)
    travel = (x_end - x_start) * dirs
    rise = p1 - p0
    m_cap = (rise * reservoir_volume_m3 / rt if math.isfinite(reservoir_volume_m3)
             else np.full(n, math.nan))
    t_end = np.append(t[ends[:-1]], t[-1])        # the last stroke ends with the run
    df = pd.DataFrame({
        "run_id": np.full(n, run_id, dtype=object), "stroke": np.arange(n, dtype=np.int64),
        "direction": np.where(dirs > 0, "extend", "retract").astype(object),
        "t_start_s": t[starts], "t_end_s": t_end, "x_start_m": x_start, "x_end_m": x_end,
        "travel_m": travel, "full": travel >= params.full_fraction * L,
        "reached_end": reached, "stalled": ~reached, "peak_v_m_s": peak, "mean_v_m_s": mean_v,
        "t90_s": t90, "p_r_start_pa": p0, "p_r_end_pa": p1, "p_r_rise_pa": rise,
        "m_captured_kg": m_cap, "gaps": n_gap, "gap_s": gap_s, "i_start": starts,
        "i_end": ends})
    return df.astype(_STROKE_DTYPES)
