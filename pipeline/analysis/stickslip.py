"""Stick-slip and stalls inside commanded strokes.

Definition (also in docs/kinematics.md; the paper: "stick-slip motion, when the piston velocity
is less than 0.07 m/s, is observed"). Within one stroke (command edge to next edge), with the
position as a fraction f of the stroke in the commanded direction (f = x/stroke_m extending,
1 - x/stroke_m retracting):

1. Only the part of the stroke with band[0] <= f <= band[1] is judged, and only from the first
   sample in the band at which the piston moves faster than threshold + hysteresis in the
   commanded direction: the acceleration after the edge is not stick-slip, nor is the braking
   into the end stop (f > band[1]).
2. A Schmitt trigger on |v|: the piston becomes *slow* when |v| < threshold_m_s and stays
   slow until |v| > threshold_m_s + hysteresis_m_s, so noise around the threshold gives one
   event, not fifty. NaN velocity (dropouts) keeps the state.
3. A slow interval inside the band lasting at least min_duration_s is an event. It ends when
   the piston is fast again or leaves the band.
4. kind = "stick-slip" if it ends before the stroke does (motion resumes); "stall" if the
   piston is still slow and inside the band when the next edge (or the end of the run) comes.

Events carry: stroke, kind, t_start_s, t_end_s, duration_s, v_min_m_s (smallest |v|), x_m and
f (position at the start of the event).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.analysis.strokes import check_band
from pipeline.errors import AnalysisError, ParamsError

# The paper's stick-slip threshold (section 4: "stick-slip motion, when the piston velocity is
# less than 0.07 m/s, is observed"); its one home: the params default and the report's fallback.
PAPER_THRESHOLD_M_S = 0.07

EVENT_COLUMNS = ("run_id", "stroke", "kind", "t_start_s", "t_end_s", "duration_s", "v_min_m_s",
                 "x_m", "fraction")


@dataclass(frozen=True)
class StickSlipParams:
    """params.yaml `kinematics.stick_slip`."""

    threshold_m_s: float = PAPER_THRESHOLD_M_S
    hysteresis_m_s: float = 0.02       # fast again above threshold + hysteresis
    min_duration_s: float = 0.02       # shortest event
    band: tuple[float, float] = (0.05, 0.95)
    reference_speed_m_s: float = 0.34  # the paper's rig's stroke speed, for which threshold_m_s
                                       # is set (paper: cruise 0.34 m/s extend)
    noise_factor: float = 5.0          # a scaled threshold stays >= this x the noise floor

    def check(self, where: str = "kinematics.stick_slip") -> None:
        """Raises ParamsError naming the key if a value is out of range."""
        for name in ("threshold_m_s", "min_duration_s", "reference_speed_m_s", "noise_factor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ParamsError(f"{where}.{name} = {value!r} must be a positive number")
        if not (math.isfinite(self.hysteresis_m_s) and self.hysteresis_m_s >= 0):
            raise ParamsError(f"{where}.hysteresis_m_s = {self.hysteresis_m_s!r} must be >= 0")
        check_band(self.band, f"{where}.band")

    def check_for(self, dt_s: float, duration_s: float,
                  where: str = "kinematics.stick_slip") -> None:
        """min_duration_s must span at least 2 samples and not exceed the run."""
        if self.min_duration_s < 2 * dt_s * (1 - 1e-6):          # tolerate rounding of dt
            raise ParamsError(f"{where}.min_duration_s = {self.min_duration_s:g} s is shorter "
                              f"than 2 samples at {1.0 / dt_s:g} Hz")
        if self.min_duration_s > duration_s:
            raise ParamsError(f"{where}.min_duration_s = {self.min_duration_s:g} s is longer "
                              f"than the run ({duration_s:g} s)")


@dataclass(frozen=True)
class RigThreshold:
    """The motion threshold a run is judged with (`rig_threshold`)."""

    threshold_m_s: float
    hysteresis_m_s: float
    scale: float                 # threshold_m_s / the configured one (1: the paper's)
    basis: str                   # why: "paper ..." or how it was scaled (runs.csv)


def rig_threshold(params: StickSlipParams, stroke_speed_m_s: float,
                  noise_floor_m_s: float = math.nan) -> RigThreshold:
    """The stick-slip threshold for a run of a rig whose strokes run at `stroke_speed_m_s`.

    The paper's threshold_m_s (0.07 m/s) is for its rig (strokes at reference_speed_m_s,
    0.34 m/s) and stays the threshold unless the rig is *slow*: its full strokes' typical peak
    speed (`stroke_speed_m_s`; NaN when the run has no full stroke) does not clear threshold +
    hysteresis, so the fixed threshold could never even arm. A slow rig's threshold is the
    paper's ratio to its stroke speed, threshold_m_s x stroke_speed / reference_speed_m_s, and
    at least noise_factor x its velocity noise floor (NaN: no floor known); the hysteresis
    scales with it.
    """
    high = params.threshold_m_s + params.hysteresis_m_s
    if not (math.isfinite(stroke_speed_m_s) and 0 < stroke_speed_m_s < high):
        return RigThreshold(params.threshold_m_s, params.hysteresis_m_s, 1.0,
                            "paper: kinematics.stick_slip.threshold_m_s")
    by_speed = params.threshold_m_s * stroke_speed_m_s / params.reference_speed_m_s
    by_noise = (params.noise_factor * noise_floor_m_s if math.isfinite(noise_floor_m_s)
                else 0.0)
    thr = max(by_speed, by_noise)
    how = (f"{params.noise_factor:g} x noise floor {noise_floor_m_s * 1e3:.3g} mm/s"
           if by_noise > by_speed else
           f"{params.threshold_m_s:g} m/s x stroke speed {stroke_speed_m_s * 1e3:.3g} mm/s / "
           f"{params.reference_speed_m_s:g} m/s")
    scale = thr / params.threshold_m_s
    return RigThreshold(thr, params.hysteresis_m_s * scale, scale,
                        f"slow rig (stroke speed {stroke_speed_m_s * 1e3:.3g} mm/s < "
                        f"{high:g} m/s): {how}")


def schmitt_slow(speed: np.ndarray, low: float, high: float, initial: bool = False) -> np.ndarray:
    """Hysteresis state of |v|: True ("slow") from a sample below `low` until one above `high`.

    speed: |v| (m/s, NaN keeps the previous state); `initial` is the state before the first
    decisive sample. Vectorized (forward fill of the last decisive sample).
    """
    s = np.asarray(speed, dtype=float)
    lo = s < low
    hi = s > high
    decisive = lo | hi
    last = np.where(decisive, np.arange(s.size), -1)
    np.maximum.accumulate(last, out=last)
    state = np.where(last >= 0, lo[np.maximum(last, 0)], initial)
    return state


def stroke_events(t_s, x_m, v_m_s, i_start: int, i_end: int, direction: int, *,
                  stroke_m: float, params: StickSlipParams, stroke: int = 0,
                  run_id: str = "") -> list[tuple]:
    """Events of one stroke (rows in EVENT_COLUMNS order); direction +1 extend, -1 retract."""
    t = np.asarray(t_s, dtype=float)[i_start:i_end]
    x = np.asarray(x_m, dtype=float)[i_start:i_end]
    v = np.asarray(v_m_s, dtype=float)[i_start:i_end]
    if t.size < 2:
        return []
    frac = x / stroke_m if direction > 0 else 1.0 - x / stroke_m
    in_band = (frac >= params.band[0]) & (frac <= params.band[1])      # NaN -> False
    high = params.threshold_m_s + params.hysteresis_m_s
    armed = np.flatnonzero(in_band & (direction * v > high))
    if armed.size == 0:
        return []
    a0 = int(armed[0])
    slow = schmitt_slow(np.abs(v[a0:]), params.threshold_m_s, high)
    cand = slow & in_band[a0:]
    if not cand.any():
        return []
    change = np.flatnonzero(cand[1:] != cand[:-1]) + 1
    bounds = np.concatenate([[0], change, [cand.size]])
    starts = bounds[:-1][cand[bounds[:-1]]]
    ends = bounds[1:][cand[bounds[:-1]]]
    rows = []
    for s, e in zip((starts + a0).tolist(), (ends + a0).tolist()):
        t0 = float(t[s])
        t1 = float(t[e]) if e < t.size else float(t[-1])
        if t1 - t0 < params.min_duration_s:
            continue
        kind = "stall" if e >= t.size else "stick-slip"
        seg = np.abs(v[s:e])
        vmin = float(np.nanmin(seg)) if np.isfinite(seg).any() else math.nan
        rows.append((run_id, stroke, kind, t0, t1, t1 - t0, vmin, float(x[s]), float(frac[s])))
    return rows


def stick_slip_events(t_s, x_m, v_m_s, strokes: pd.DataFrame, *, stroke_m: float,
                      params: StickSlipParams, run_id: str = "") -> pd.DataFrame:
    """Events of every stroke of a run (columns EVENT_COLUMNS).

    `strokes` is a stroke table (pipeline.analysis.strokes.stroke_table) with its i_start,
    i_end and direction columns; x_m the smoothed position (m), v_m_s velocity (m/s).
    Raises AnalysisError if stroke_m is not positive.
    """
    if not (math.isfinite(stroke_m) and stroke_m > 0):
        raise AnalysisError(f"stick_slip_events: stroke_m = {stroke_m!r} must be positive")
    rows = _all_stroke_events(t_s, x_m, v_m_s, strokes, stroke_m, params, run_id)
    if rows is None:             # strokes not as stroke_table makes them: one at a time
        rows = _each_stroke_events(t_s, x_m, v_m_s, strokes, stroke_m, params, run_id)
    df = pd.DataFrame(rows, columns=list(EVENT_COLUMNS))
    return df.astype({"stroke": "int64"})


def _all_stroke_events(t_s, x_m, v_m_s, strokes: pd.DataFrame, stroke_m: float,
                       params: StickSlipParams, run_id: str) -> list[tuple] | None:
    """The rows of `_each_stroke_events` from one compiled pass over the strokes
    (stickslip_kernels.stroke_runs: each stroke on its own, in table order, like the loop),
    or None where the arrays differ in length or a stroke starts at a negative index (a
    slice from the end: only the per-stroke loop takes that)."""
    t = np.ascontiguousarray(t_s, dtype=float)
    x = np.ascontiguousarray(x_m, dtype=float)
    v = np.ascontiguousarray(v_m_s, dtype=float)
    a = strokes["i_start"].to_numpy(np.int64)
    n = t.size
    if x.shape != t.shape or v.shape != t.shape or t.ndim != 1 or (a < 0).any():
        return None
    b = np.minimum(strokes["i_end"].to_numpy(np.int64), n)   # a slice ends at the run's end
    keep = b - a >= 2                          # stroke_events: no events under 2 samples
    d = np.where(strokes["direction"].to_numpy() == "extend", 1, -1).astype(np.int64)
    from pipeline.analysis.stickslip_kernels import stroke_runs   # numba: imported when used

    args = (x, v, np.ascontiguousarray(a[keep]), np.ascontiguousarray(b[keep]),
            np.ascontiguousarray(d[keep]), float(stroke_m), float(params.band[0]),
            float(params.band[1]), float(params.threshold_m_s),
            float(params.threshold_m_s + params.hysteresis_m_s))
    room = 4 * int(keep.sum()) + 64
    while True:
        r, s, e = (np.empty(room, np.int64) for _ in range(3))
        vmin = np.empty(room)
        found = stroke_runs(*args, r, s, e, vmin)
        if found <= room:
            break
        room = found                       # a run with more intervals: once more, with room
    r, s, e, vmin = r[:found], s[:found], e[:found], vmin[:found]
    end = b[keep][r]
    stall = e >= end
    t0 = t[s]
    t1 = np.where(stall, t[end - 1], t[np.minimum(e, n - 1)])
    ok = ~(t1 - t0 < params.min_duration_s)
    label = strokes["stroke"].to_numpy()[keep][r]
    xs = x[s]
    frac = np.where(d[keep][r] > 0, xs / stroke_m, 1.0 - xs / stroke_m)
    return [(run_id, int(k), "stall" if st else "stick-slip", float(u0), float(u1),
             float(u1 - u0), float(vm), float(xx), float(fr))
            for k, st, u0, u1, vm, xx, fr in zip(label[ok].tolist(), stall[ok].tolist(),
                                                  t0[ok].tolist(), t1[ok].tolist(),
                                                  vmin[ok].tolist(), xs[ok].tolist(),
                                                  frac[ok].tolist())]


def _each_stroke_events(t_s, x_m, v_m_s, strokes: pd.DataFrame, stroke_m: float,
                        params: StickSlipParams, run_id: str) -> list[tuple]:
    """The rows of stroke_events for every stroke of the table, one stroke at a time."""
    rows = []
    for r in strokes.itertuples(index=False):
        d = 1 if r.direction == "extend" else -1
        rows += stroke_events(t_s, x_m, v_m_s, int(r.i_start), int(r.i_end), d,
                              stroke_m=stroke_m, params=params, stroke=int(r.stroke),
                              run_id=run_id)
    return rows


def per_stroke_totals(events: pd.DataFrame, n_strokes: int) -> pd.DataFrame:
    """Per stroke: stick_slip_n, stick_slip_s (events of kind stick-slip) and stall_event."""
    out = pd.DataFrame({"stroke": np.arange(n_strokes, dtype=np.int64)})
    ss = events[events["kind"] == "stick-slip"].groupby("stroke")["duration_s"]
    out["stick_slip_n"] = out["stroke"].map(ss.count()).fillna(0).astype("int64")
    out["stick_slip_s"] = out["stroke"].map(ss.sum()).fillna(0.0).astype(float)
    stalls = set(events.loc[events["kind"] == "stall", "stroke"].tolist())
    out["stall_event"] = out["stroke"].isin(stalls)
    return out
