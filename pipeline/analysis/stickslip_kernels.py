"""The stick-slip search of every stroke of a run in one compiled loop (numba).

`stroke_runs` is `stickslip.stroke_events` for all strokes at once: the same rules, the same
floating-point operations (no fast-math: IEEE division, no contraction), so the events are the
same to the bit. Why compiled: a one-hour 1 kHz run has ~1200 strokes, and the per-stroke numpy
version made ~20 array passes and as many small arrays per stroke (docs/kinematics.md,
"Throughput").
"""
from __future__ import annotations

import numpy as np

from pipeline.analysis.velocity_kernels import _jit


@_jit
def _in_band(xi, direction, stroke_m, band_lo, band_hi):
    """stroke_events' in_band at one sample: the position as a fraction of the stroke in the
    commanded direction (x / stroke_m extending, 1 - x / stroke_m retracting) within the band
    (NaN: not)."""
    f = xi / stroke_m if direction > 0 else 1.0 - xi / stroke_m
    return f >= band_lo and f <= band_hi


@_jit
def stroke_runs(x, v, starts, ends, dirs, stroke_m, band_lo, band_hi, low, high,
                rows, first, end, vmin):
    """Slow intervals in the band of the strokes [starts[r], ends[r]) (each at least 2
    samples, within the arrays; each stroke on its own, in order), direction dirs[r] (+1 /
    -1), as `stickslip.stroke_events` finds them before its min_duration_s test: written to
    rows (the stroke's r), first (first sample), end (end sample, exclusive) and vmin
    (smallest |v| there, NaN if all are NaN) while they have room; returns how many there
    are (more than their size: call again with room for all).

    Per stroke: armed at the first sample in the band moving faster than `high` in the
    commanded direction; from there a Schmitt trigger on |v| (slow below `low`, fast again
    above `high`, NaN keeps the state, not slow before the first decisive sample); an
    interval is a run of samples that are slow and in the band, cut at the stroke's end.
    """
    cap = rows.size
    k = 0
    for r in range(starts.size):
        a, b, d = starts[r], ends[r], dirs[r]
        a0 = -1
        for i in range(a, b):
            if d * v[i] > high and _in_band(x[i], d, stroke_m, band_lo, band_hi):
                a0 = i
                break
        if a0 < 0:
            continue
        slow = False
        s = -1
        for i in range(a0, b + 1):
            c = False
            if i < b:
                speed = abs(v[i])
                if speed < low:
                    slow = True
                elif speed > high:
                    slow = False
                c = slow and _in_band(x[i], d, stroke_m, band_lo, band_hi)
            if c:
                if s < 0:
                    s = i
            elif s >= 0:
                if k < cap:
                    # np.nanmin of |v| over the run (NaN if all are NaN; an infinite |v| is
                    # fast, never in a run: stroke_events' "if any is finite" is "if any is
                    # not NaN")
                    m = np.nan
                    for j in range(s, i):
                        q = abs(v[j])
                        if q == q and not (q >= m):
                            m = q
                    rows[k], first[k], end[k], vmin[k] = r, s, i, m
                k += 1
                s = -1
    return k
