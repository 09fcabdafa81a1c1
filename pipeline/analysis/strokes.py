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
    from pipeline.analysis.strokes_kernels import stroke_rows   # numba: imported when used
    stroke_rows(t, x, v, p, steps, gs, starts, ends, dirs, L, tol, float(params.band[0]),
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
