"""The sample-spacing rules shared by ingest and kinematics (one home for the gap rule). Pure.

A *gap* is a sample interval longer than `gap_factor` x the median interval (params.yaml
`ingest.gap_factor`, default GAP_FACTOR). Ingest counts gaps for the inventory (`n_gaps`);
kinematics cuts the run there (no velocity across a gap) and counts the same gaps (`runs.csv:
gaps`), so the two counts agree for the same run. An interval that is not a gap but differs
from the median by more than `jitter_fraction` x the median is *irregular* (kinematics flags
the samples beside it and resamples such segments onto an even grid before filtering).

The median interval is taken over an evenly strided subsample of at most MEDIAN_SUBSAMPLE
intervals (gaps are rare, so this is robust; a one-hour 1 kHz run pays 3 ms instead of 30).
"""
from __future__ import annotations

import numpy as np

GAP_FACTOR = 3.0            # an interval > GAP_FACTOR x the median interval is a gap
JITTER_FRACTION = 0.25      # |interval - median| > this x median (and not a gap): irregular
MEDIAN_SUBSAMPLE = 200_000  # intervals the median is taken over (evenly strided)
GAP_RTOL = 1e-6             # a step equal to gap_factor x median (to 1 ppm) is not a gap: the
                            # same count from int ns (ingest) and float s (kinematics) times


def median_step(steps: np.ndarray) -> float:
    """Median of the sample intervals `steps` (any unit), from an evenly strided subsample."""
    steps = np.asarray(steps)
    if steps.size == 0:
        return float("nan")
    return float(np.median(steps[:: max(1, steps.size // MEDIAN_SUBSAMPLE)]))


def gap_steps(steps: np.ndarray, median: float, gap_factor: float = GAP_FACTOR) -> np.ndarray:
    """Boolean mask of the intervals that are gaps: steps > gap_factor x median (1 + GAP_RTOL).

    Without the tolerance a logger's 15 ms step at a 10 ms median and factor 1.5 would be a gap
    in float seconds (0.015000000000000001 > 0.015) and none in integer nanoseconds.
    """
    return np.asarray(steps) > gap_factor * median * (1.0 + GAP_RTOL)
